"""Nearest hazard per sector (left / ahead / right), and tracking over a few frames.

Sectors split the floor by the lateral offset from the walking line: "ahead" is the corridor
``|lateral| < corridor_width_m / 2``; "left" / "right" reach ``side_width_m`` beyond it.

Distance is the horizontal distance from the camera's foot point to the hazard, from the
*measured* depth (paper, VIII.A): the nearest point of the nearest cluster of at least
``min_hazard_cells`` cells within CLUSTER_WINDOW_M of each other (one stray cell is noise).
For a drop-off the distance is where the floor ends: the floor-plane crossing of the rays that
see below the floor (the first such ray grazes the edge). ``bearing_deg`` > 0 is to the right.
``height_m``: top of an obstacle or wall; lowest point of an overhang (the clearance under it);
minus the depth of a drop-off.

Tracking: one track per (sector, group), groups "raised" (obstacle, wall, overhang: the same
thing can change kind as it comes closer) and "drop" and "unknown". A track is reported once seen
in ``track_on_frames`` of the last ``track_window`` frames and dropped after ``track_off_frames``
frames in a row without it, so one noisy frame neither raises nor drops a warning.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from schemas.messages import Hazard
from services.obstacles.classify import DROP_OFF, FLOOR, OBSTACLE, OVERHANG, UNKNOWN, WALL, Geometry

SECTORS = ("left", "ahead", "right")
#: Cells of a cluster must lie within this window of horizontal distance (metres).
CLUSTER_WINDOW_M = 0.3
#: The front of an obstacle (for its height and width) is this deep.
FRONT_DEPTH_M = 0.5
#: Unknown ahead is judged on the corridor up to this distance.
UNKNOWN_RANGE_M = 3.0
#: ... and also per band of this depth along the corridor: the near floor has many more cells
#: than the far (at 20 deg pitch the 0-1 m floor is most of the 0-3 m corridor), so a gap of no
#: depth at 2 m (a black or glass obstacle, a hole) is a small share of the whole corridor. Half
#: a metre is a stride's fraction, the depth of a box or a kerb, and still many cells at 3 m.
UNKNOWN_BAND_M = 0.5
#: A band is judged only with at least this many times ``min_hazard_cells`` corridor cells (as
#: the whole corridor): a band of a few cells (the far end, a high pitch) is a noisy share.
UNKNOWN_MIN_CELLS_FACTOR = 10
#: Kinds grouped into one track.
GROUP = {"obstacle": "raised", "wall": "raised", "overhang": "raised", "drop_off": "drop", "unknown": "unknown"}
#: Order of precedence when two kinds are at the same distance (the more dangerous first).
KIND_RANK = {"drop_off": 0, "obstacle": 1, "overhang": 2, "wall": 3, "unknown": 4}


@dataclass
class Candidate:
    """One frame's nearest hazard of one group in one sector (before tracking)."""

    sector: str
    kind: str
    distance_m: float
    bearing_deg: float
    height_m: float
    cells: int
    confidence: float
    #: True for a hazard carried over from earlier frames (:meth:`HazardTracker.held`), not seen now.
    held: bool = False

    @property
    def group(self) -> str:
        return GROUP[self.kind]


def sector_masks(geo: Geometry, cfg) -> dict[str, np.ndarray]:
    inside = geo.horiz_m <= cfg.max_hazard_distance_m
    return {k: inside & m for k, m in _sector_of(geo.lateral_m, cfg).items()}


def _nearest_cluster(dist: np.ndarray, min_cells: int) -> float | None:
    """Nearest distance d such that min_cells values lie in [d, d + CLUSTER_WINDOW_M]."""
    if len(dist) < min_cells:
        return None
    s = np.sort(dist)
    k = min_cells - 1
    ok = (s[k:] - s[: len(s) - k]) <= CLUSTER_WINDOW_M
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        return None
    return float(s[idx[0]])


def _confidence(cells: int, min_cells: int, plane_source: str) -> float:
    support = min(1.0, cells / (3.0 * min_cells))
    trust = {"imu+depth": 1.0, "depth": 0.8, "imu": 0.7}.get(plane_source, 0.5)
    return round(float(max(0.05, min(1.0, support * trust))), 3)


def find_candidates(geo: Geometry, labels: np.ndarray, cfg, plane_source: str, plane_h: float) -> list[Candidate]:
    """Nearest raised / drop / unknown hazard of every sector; marks walls in ``labels``."""
    out: list[Candidate] = []
    masks = sector_masks(geo, cfg)
    raised_all = (labels == OBSTACLE) | (labels == OVERHANG)
    # A drop-off is where the floor *ends*: floor at the user's level must be seen nearer in the
    # same image column (within one column either side, for roll). Lower ground with no floor
    # before it (a road seen from the kerb looking up, the floor strip under a wall with a few
    # degrees of attitude error) cannot be told from an attitude or height error, and its edge
    # is not in view: it is not reported as a drop-off (the status says the floor is not in view).
    drop_all = (labels == DROP_OFF) & floor_nearer_in_column(labels == FLOOR)
    cross_scale = _crossing_scale(geo, plane_h)
    cross_horiz = geo.horiz_m * cross_scale
    cross_near = cross_horiz <= cfg.max_hazard_distance_m
    cross_sector = {k: m & cross_near for k, m in _sector_of(geo.lateral_m * cross_scale, cfg).items()}
    for sector, m in masks.items():
        # --- raised: obstacle, overhang, wall --------------------------------------------
        sel = m & raised_all
        if sel.sum() >= cfg.min_hazard_cells:
            d = _nearest_cluster(geo.horiz_m[sel], cfg.min_hazard_cells)
            if d is not None:
                front = sel & (geo.horiz_m <= d + FRONT_DEPTH_M)
                n = int(front.sum())
                hts = geo.height_m[front]
                lab = labels[front]
                lowest = float(hts.min())
                if np.count_nonzero(lab == OVERHANG) > np.count_nonzero(lab == OBSTACLE):
                    kind, height = "overhang", float(np.percentile(hts, 5))
                else:
                    # The top of the front (a high percentile: a flying pixel is not the top).
                    kind, height = "obstacle", float(np.percentile(hts, 95))
                    near = front & (labels == OBSTACLE)
                    lat = geo.lateral_m[near]
                    fw = geo.forward_m[near]
                    width = max(float(lat.max() - lat.min()), float(fw.max() - fw.min())) if len(lat) else 0.0
                    sector_w = cfg.corridor_width_m if sector == "ahead" else cfg.side_width_m
                    reaches_top = bool(near[0].any())
                    tall = height >= cfg.wall_min_height_m or (reaches_top and height >= cfg.overhang_min_height_m)
                    if tall and lowest < cfg.overhang_min_height_m and width >= min(cfg.wall_min_width_m, 0.9 * sector_w):
                        kind = "wall"
                        labels[near] = WALL
                nearest = sel & (geo.horiz_m <= d + CLUSTER_WINDOW_M)
                bearing = math.degrees(math.atan2(float(np.median(geo.lateral_m[nearest])),
                                                  float(np.median(geo.forward_m[nearest]))))
                out.append(Candidate(sector, kind, d, bearing, height, n,
                                     _confidence(n, cfg.min_hazard_cells, plane_source)))
        # --- drop-off: where the floor ends ------------------------------------------------
        sel_d = drop_all & cross_sector[sector]
        if sel_d.sum() >= cfg.min_hazard_cells:
            d = _nearest_cluster(cross_horiz[sel_d], cfg.min_hazard_cells)
            if d is not None:
                near = sel_d & (cross_horiz <= d + FRONT_DEPTH_M)
                depth_below = float(np.median(geo.height_m[near]))
                n = int(near.sum())
                bearing = math.degrees(math.atan2(float(np.median(geo.lateral_m[near])),
                                                  float(np.median(geo.forward_m[near]))))
                out.append(Candidate(sector, "drop_off", d, bearing, depth_below, n,
                                     _confidence(n, cfg.min_hazard_cells, plane_source)))
    # --- unknown ahead: the corridor where the floor should be has no depth ---------------------
    unk = _unknown_ahead(geo, labels, cfg, plane_h)
    if unk is not None:
        out.append(unk)
    return out


def floor_nearer_in_column(floor: np.ndarray) -> np.ndarray:
    """Cells with a floor cell below them (nearer, lower rows) in their column or a neighbour."""
    below = np.zeros(floor.shape, bool)
    below[:-1] = np.maximum.accumulate(floor[::-1], axis=0)[::-1][1:]
    out = below.copy()
    out[:, 1:] |= below[:, :-1]
    out[:, :-1] |= below[:, 1:]
    return out


def _crossing_scale(geo: Geometry, plane_h: float) -> np.ndarray:
    """Factor from the measured point to where its ray crosses the floor plane (h / -(z up.r)).

    A drop-off is sorted by that crossing: the first ray that sees below the floor grazes the edge.
    """
    ok = (geo.d_up < 0) & (geo.depth_m > 0)
    s = np.full(geo.depth_m.shape, np.float32(1e6), np.float32)  # "never crosses": far away
    s[ok] = plane_h / (-geo.d_up[ok] * geo.depth_m[ok])
    return s


def _sector_of(lateral_m: np.ndarray, cfg) -> dict[str, np.ndarray]:
    half = cfg.corridor_width_m / 2
    return {
        "left": (lateral_m < -half) & (lateral_m >= -half - cfg.side_width_m),
        "ahead": np.abs(lateral_m) <= half,
        "right": (lateral_m > half) & (lateral_m <= half + cfg.side_width_m),
    }


def _unknown_ahead(geo: Geometry, labels: np.ndarray, cfg, plane_h: float) -> Candidate | None:
    """The corridor floor within UNKNOWN_RANGE_M has no depth: glass, black, a hole, too close.

    Unknown when more than ``unknown_max_invalid_share`` of the corridor floor cells has no depth,
    or of those within one UNKNOWN_BAND_M band of distance (bands of fewer than
    UNKNOWN_MIN_CELLS_FACTOR x ``min_hazard_cells`` cells skipped); the nearest such band is
    reported, at the 5th percentile of the distance of its and the band before's unknown cells
    (the gap may begin there). Per band because the near floor has many more cells than the far:
    a gap of no depth at 2 m is not "clear" because the floor at the feet was seen.
    """
    below = geo.d_up < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        z_floor = np.where(below, plane_h / -geo.d_up, 0.0)  # depth of each ray's floor crossing
    f = geo.d_fw * z_floor
    la = geo.d_rt * z_floor
    dist = np.hypot(f, la)
    corridor = below & (np.abs(la) <= cfg.corridor_width_m / 2) & (dist <= UNKNOWN_RANGE_M) & (f > 0)
    n = int(corridor.sum())
    min_cells = UNKNOWN_MIN_CELLS_FACTOR * cfg.min_hazard_cells
    if n < min_cells:
        return None
    unknown = corridor & (labels == UNKNOWN)
    share = float(unknown.sum()) / n
    if share > cfg.unknown_max_invalid_share:
        d = float(np.percentile(dist[unknown], 5))
        return Candidate("ahead", "unknown", d, 0.0, 0.0, int(unknown.sum()), round(share, 3))
    for lo in np.arange(0.0, UNKNOWN_RANGE_M, UNKNOWN_BAND_M):
        band = corridor & (dist >= lo) & (dist < lo + UNKNOWN_BAND_M)
        nb = int(band.sum())
        if nb < min_cells:
            continue
        ub = band & unknown
        sb = float(ub.sum()) / nb
        if sb > cfg.unknown_max_invalid_share:
            # Where the gap begins may lie in the band before, its share there under the limit:
            # a 0.5 m wide black box at 2.0 m is 56 % of the 2.0-2.5 m band (its shadow widens
            # behind it), so the distance is taken over the unknown cells from the band before
            # on (said nearer, never past the thing's front).
            gap = unknown & (dist >= lo - UNKNOWN_BAND_M) & (dist < lo + UNKNOWN_BAND_M)
            d = float(np.percentile(dist[gap], 5))
            return Candidate("ahead", "unknown", d, 0.0, 0.0, int(ub.sum()), round(sb, 3))
    return None


# ------------------------------------------------------------------------------------------
# Tracking
# ------------------------------------------------------------------------------------------


@dataclass
class _Track:
    sector: str
    group: str
    seen: deque = field(default_factory=deque)  # bools, newest last
    last: Candidate | None = None
    frames_seen: int = 0
    misses: int = 0
    active: bool = False
    distances: deque = field(default_factory=lambda: deque(maxlen=3))
    last_seen_ns: int | None = None  # stamp of the last frame that really saw it (not a hold)
    hold: Candidate | None = None  # this frame's carried-over sighting, if any


class HazardTracker:
    """Hysteresis over frames; ``update`` returns the reported hazards (nearest per sector)."""

    def __init__(self, on_frames: int = 2, window: int = 3, off_frames: int = 3) -> None:
        self.on_frames, self.window, self.off_frames = on_frames, window, off_frames
        self.tracks: dict[tuple[str, str], _Track] = {}

    def reset(self) -> None:
        self.tracks.clear()

    def sighting(self, sector: str, group: str) -> tuple[Candidate, int] | None:
        """The last real sighting of an active track and its stamp (to carry it over while it
        cannot be seen: a drop-off whose edge went below the view, detector.py)."""
        tr = self.tracks.get((sector, group))
        if tr is None or not tr.active or tr.last is None or tr.last_seen_ns is None:
            return None
        return tr.last, tr.last_seen_ns

    def update(self, candidates: list[Candidate], stamp_ns: int | None = None) -> list[Hazard]:
        now = {(c.sector, c.group): c for c in candidates}
        for key in set(now) | set(self.tracks):
            tr = self.tracks.get(key)
            if tr is None:
                tr = self.tracks[key] = _Track(key[0], key[1], deque(maxlen=self.window))
            cand = now.get(key)
            tr.seen.append(cand is not None)
            tr.hold = None
            if cand is not None:
                if cand.held:
                    tr.hold = cand
                else:
                    tr.last = cand
                    tr.last_seen_ns = stamp_ns
                tr.frames_seen += 1
                tr.misses = 0
                tr.distances.append(cand.distance_m)
                if not tr.active and sum(tr.seen) >= self.on_frames:
                    tr.active = True
            else:
                tr.misses += 1
                if tr.active and tr.misses >= self.off_frames:
                    tr.active = False
                if not tr.active and not any(tr.seen):
                    del self.tracks[key]
                    continue
        best: dict[str, Hazard] = {}
        for tr in self.tracks.values():
            if not tr.active or tr.last is None:
                continue
            c = tr.hold if tr.hold is not None else tr.last
            # Still reported while briefly missed; the confidence decays with the misses.
            conf = c.confidence * (1.0 - tr.misses / (self.off_frames + 1))
            # A fresh measurement wins; if this frame missed, keep the last one.
            dist = c.distance_m if tr.misses else float(min(c.distance_m, np.median(tr.distances)))
            hz = Hazard(tr.sector, c.kind, round(dist, 3), round(c.bearing_deg, 1), round(c.height_m, 3),
                        round(max(0.0, min(1.0, conf)), 3), tr.frames_seen)
            cur = best.get(tr.sector)
            if cur is None or (hz.distance_m, KIND_RANK[hz.kind]) < (cur.distance_m, KIND_RANK[cur.kind]):
                best[tr.sector] = hz
        return [best[s] for s in SECTORS if s in best]
