"""One frame through the obstacles pipeline (pure: arrays in, results out; no I/O).

depth -> cells (block mean) -> floor plane (IMU attitude + calibrated height, refined by a
robust fit of the depth; RANSAC on depth alone without IMU) -> per-cell classes -> nearest
hazard candidates per sector -> tracker (hysteresis) -> the Obstacles message.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from schemas.messages import Hazard, Header, Obstacles
from services.obstacles import classify as cl
from services.obstacles.attitude import Attitude
from services.obstacles.calibration import CLEAR_VIEW_MIN_CELLS, CLEAR_VIEW_NEAR_M
from services.obstacles.config import ObstaclesConfig
from services.obstacles.floor import (FloorPlane, Intrinsics, PriorFit, fit_floor, fit_floor_prior, floor_tolerance_m,
                                      prior_plane)
from services.obstacles.hazards import Candidate, HazardTracker, find_candidates, sector_masks
from services.obstacles.motion import Travel

log = logging.getLogger(__name__)

#: Less than this share of cells with depth: the camera is blind (covered, too close, glare).
MIN_DEPTH_SHARE = 0.05
#: Floor cells in the corridor needed to say "the floor is in view" (about 0.3 % of the image)...
MIN_FLOOR_CELLS = 60
#: ... and the nearest of them (5th percentile) must be this close: looking at the horizon the
#: first floor in view is 2.5 m ahead at pitch 0 with the D455's 64 deg vertical field of view;
#: floor seen only beyond this is "barely in view" (what lies between is unseen).
FLOOR_NEAR_MAX_M = 3.0
#: Candidate floor cells for the fit lie within this band of the prior floor: the attitude
#: error it may correct (tan ~4 deg per metre; the filter's p99 while walking is ~2.5 deg)
#: plus head bob and noise.
FIT_BAND_BASE_M = 0.06
FIT_BAND_PER_M = 0.07
#: Uncalibrated, the assumed height (user height minus a forehead mount) may be this far off.
UNCALIBRATED_BAND_M = 0.3
#: Cells farther than this (horizontal) are not used for the fit: their noise is large.
FIT_MAX_DISTANCE_M = 3.5
#: At most this many cells enter the fit (evenly strided).
FIT_MAX_POINTS = 2500


#: A drop-off ahead whose edge went below the view (the ground in view lower than the floor) is
#: still reported, at its last measured distance less the distance walked since (motion.py).
#: Without odometry, this long after it was last seen: walking at 1.1 m/s from where the edge
#: leaves the view (1.4-1.7 m) to the edge takes 1.3-1.5 s.
DROP_HOLD_S = 2.0
#: With odometry, for as long as the user has not walked past the edge by this much (a stride:
#: then they stepped down) ...
DROP_PASSED_M = 0.5
#: ... nor turned away from it by this much ...
DROP_TURNED_AWAY_DEG = 60.0
#: ... nor waited this long (a long wait at a kerb, for a light: odometry standing still drifts
#: little, but a made-up distance must not live forever).
DROP_HOLD_MAX_S = 120.0
#: The held sighting's confidence is scaled by this (it is not seen any more).
DROP_HOLD_CONFIDENCE = 0.5
#: Without a floor: what is within this angle of the optical axis and this range is reported.
BLIND_ROWS_DEG = 15.0
BLIND_RANGE_M = 3.0
#: A jump of the floor height between two nearby cells of a column (up to two candidates apart)
#: larger than this is a step (curb, stair): smooth attitude errors change it by ~1 cm per cell
#: at most, noise less.
STEP_JUMP_M = 0.06

# Head height in view. Looking down steeply the top of the view drops below the head within the
# corridor (the D455's 640x480 depth sees 32 deg above its optical axis: at 40 deg of pitch the
# top ray points 8 deg below the horizon), so a branch, a sign or a truck mirror at head height
# cannot be seen, and "no hazard" would be read as "clear". The view must reach the top of the
# head (config ``user_height_m``, and at least ``camera_below_head_top_m`` above the measured
# camera height: a taller user than configured) at ``speak_distance_m`` ahead (hazards are spoken
# from there: an overhang that comes into view only nearer is warned about late, or, as the view's
# top falls towards the camera, never), across the whole corridor. With the D455 and the defaults
# (head 1.75 m, 3 m) that holds up to 29.3 deg of pitch for a camera 12 cm below the head top
# (28.7 deg for a 1.60 m camera, 26.8 deg for 1.50 m); beyond it ``head_in_view`` is False and the
# detail says how high the view reaches (the status is left to what the floor view says).
#: The corridor is judged in this many strips across its width (a branch hangs at its edge as
#: well as in its middle; under roll one edge of the view is lower than the other).
HEAD_VIEW_STRIPS = 3
#: Once flagged, the view must reach this much higher again before head height counts as in
#: view: about 2 deg of pitch at 3 m, the attitude filter's error while walking (1-2.5 deg) plus a
#: few cm of head bob, so the flag does not flicker at the threshold (the voice waits for it to
#: hold before saying "raise your head").
HEAD_VIEW_HYSTERESIS_M = 0.10


def beyond_a_step(height_m: np.ndarray, candidate: np.ndarray) -> np.ndarray:
    """Cells farther up their column than the first step from the bottom of the image.

    The floor the user stands on is the one reached from the bottom of the view without a step;
    fitting the plane across a curb would tilt it between the two levels and hide the curb (or,
    with more road than pavement in view, take the road for the floor). Each candidate cell is
    compared with the previous *and* the one-before-previous candidate below it in its column,
    skipping cells that are not candidates: the block mean spreads a kerb edge over two cells
    (each a half step) and the edge often has no depth at all.
    """
    H, W = height_m.shape
    rev = np.where(candidate, height_m, np.nan)[::-1]  # row 0 = the bottom of the image
    valid = candidate[::-1]
    rows = np.arange(H)[:, None]
    cols = np.arange(W)[None, :]
    last = np.where(valid, rows, -1)
    np.maximum.accumulate(last, axis=0, out=last)  # the last candidate at or below each cell
    p1 = np.full_like(last, -1)
    p1[1:] = last[:-1]  # strictly below
    p2 = np.where(p1 >= 0, p1[np.maximum(p1, 0), cols], -1)
    with np.errstate(invalid="ignore"):
        h1 = np.where(p1 >= 0, rev[np.maximum(p1, 0), cols], np.nan)
        h2 = np.where(p2 >= 0, rev[np.maximum(p2, 0), cols], np.nan)
        jump = valid & ((np.abs(rev - h1) > STEP_JUMP_M) | (np.abs(rev - h2) > STEP_JUMP_M))
    # From the bottom row upwards: once a column has had a step, everything from it up is beyond.
    return np.maximum.accumulate(jump, axis=0)[::-1]


def _bottom_of_view_m(geo: cl.Geometry, cfg, plane_h_m: float) -> float | None:
    """Where the lowest image row meets the floor plane in the corridor (horizontal distance):
    a drop-off edge below the view is nearer than this."""
    d_up, d_fw, d_rt = geo.d_up[-1], geo.d_fw[-1], geo.d_rt[-1]
    ok = d_up < -1e-3
    if not ok.any():
        return None
    z = np.where(ok, plane_h_m / -np.where(ok, d_up, -1.0), np.inf)  # the rays' floor crossings
    lat, fw = z * d_rt, z * d_fw
    inside = ok & (np.abs(lat) <= cfg.corridor_width_m / 2) & (fw > 0)
    if not inside.any():
        return None
    return float(np.min(np.hypot(fw, lat)[inside]))


def head_view_top_m(geo: cl.Geometry, cfg, plane_h_m: float, ahead_m: float) -> float | None:
    """How high above the floor the view reaches ``ahead_m`` ahead (horizontal) in the corridor.

    The rays of every cell, followed to that horizontal distance: in each of HEAD_VIEW_STRIPS
    strips across the corridor the highest of them; the lowest of those strips. None when a
    strip has no ray at all (the corridor there is outside the view).
    """
    horiz = np.hypot(geo.d_fw, geo.d_rt)
    fwd = (geo.d_fw > 0) & (horiz > 1e-6)
    t = np.float32(ahead_m) / np.where(fwd, horiz, np.float32(1.0))  # the depth z at that distance
    lat = t * geo.d_rt
    height = np.float32(plane_h_m) + t * geo.d_up
    half = cfg.corridor_width_m / 2
    edges = np.linspace(-half, half, HEAD_VIEW_STRIPS + 1)
    top = None
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = fwd & (lat >= lo) & (lat <= hi)
        if not m.any():
            return None
        h = float(height[m].max())
        top = h if top is None else min(top, h)
    return top


def head_top_m(cfg, plane_h_m: float) -> float:
    """The top of the user's head above the floor: the configured height, and at least a
    forehead mount's distance above the measured camera height."""
    return max(cfg.user_height_m, plane_h_m + cfg.camera_below_head_top_m)


@dataclass
class FrameResult:
    stamp_ns: int
    status: str
    detail: str
    floor_visible: bool
    plane: FloorPlane | None
    labels: np.ndarray  # grid labels (uint8)
    candidates: list[Candidate]
    hazards: list[Hazard] = field(default_factory=list)
    clear_ahead_m: float | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    fitted_height_m: float | None = None  # a good depth fit's height (for the calibration refresh)
    #: What the depth says the camera height is, even where that fit was rejected for disagreeing
    #: with the calibration (a stale or another user's calibration), and how near the floor
    #: supporting it is (horizontal, m; the 5th percentile of the corridor floor cells).
    measured_height_m: float | None = None
    fit_near_m: float | None = None
    fit_cells: int = 0
    #: Whether the view reaches the top of the head ``speak_distance_m`` ahead (overhangs there
    #: can be seen); False looking down steeply; None without a floor plane (not judged).
    head_in_view: bool | None = None
    #: How high the view reaches there (m above the floor), None where not judged.
    head_view_top_m: float | None = None

    def angles_deg(self) -> tuple[float | None, float | None]:
        if self.plane is None:
            return None, None
        p, r = self.plane.angles_deg()
        return round(p, 2), round(r, 2)


class ObstacleDetector:
    def __init__(self, cfg: ObstaclesConfig, intrinsics: Intrinsics, camera_height_m: float | None = None,
                 calibrated: bool = False, travel: Travel | None = None) -> None:
        self.cfg = cfg
        self.intr = intrinsics
        self.grid = intrinsics.grid(cfg.grid_step_px)
        self.camera_height_m = camera_height_m or cfg.default_camera_height_m()
        self.calibrated = calibrated or cfg.camera_height_m > 0
        self.tracker = HazardTracker(cfg.track_on_frames, cfg.track_window, cfg.track_off_frames)
        self.frames = 0
        self.fits_rejected = 0
        self.height_overrides = 0
        self.last_fit: PriorFit | None = None
        #: Head height was out of view last frame (HEAD_VIEW_HYSTERESIS_M applies).
        self.head_out = False
        #: Walked distance since a moment (odometry/pose, fed by the node; else a safe bound).
        self.travel = travel if travel is not None else Travel()

    def set_height(self, height_m: float, calibrated: bool = True) -> None:
        self.camera_height_m = float(height_m)
        self.calibrated = calibrated

    def _tol(self, d):
        c = self.cfg
        return floor_tolerance_m(d, c.floor_tol_base_m, c.floor_tol_per_m, c.floor_tol_per_m2)

    def _floor(self, cells: np.ndarray, attitude: Attitude | None) -> FloorPlane | None:
        cfg = self.cfg
        h0 = self.camera_height_m
        xs, ys = self.grid.rays()
        valid = (cells >= cfg.min_range_m) & (cells <= cfg.max_range_m)
        if attitude is not None and attitude.valid:
            up0 = attitude.up
            fwd, right = cl.floor_axes(up0)
            # Per-cell ray coefficients are affine in (x_n, y_n): no N x 3 point cloud needed here.
            height = np.float32(h0) + cells * (np.float32(up0[0]) * xs + np.float32(up0[1]) * ys + np.float32(up0[2]))
            f = cells * (np.float32(fwd[0]) * xs + np.float32(fwd[1]) * ys + np.float32(fwd[2]))
            r = cells * (np.float32(right[0]) * xs + np.float32(right[1]) * ys + np.float32(right[2]))
            horiz = np.sqrt(f * f + r * r)
            band = FIT_BAND_BASE_M + FIT_BAND_PER_M * horiz + self._tol(horiz)
            if not self.calibrated:
                band = band + np.float32(UNCALIBRATED_BAND_M)
            sel = valid & (np.abs(height) < band) & (horiz < FIT_MAX_DISTANCE_M)
            sel &= ~beyond_a_step(height, sel)
            rows, cols = np.nonzero(sel)
            step = max(1, len(rows) // FIT_MAX_POINTS)  # the fit's cost; plenty for 3 parameters
            rows, cols = rows[::step], cols[::step]
            z = cells[rows, cols].astype(np.float64)
            pts = np.stack([xs[0, cols] * z, ys[rows, 0] * z, z], axis=1)
            fit, self.last_fit = fit_floor_prior(pts, horiz[rows, cols], up0, h0, self._tol,
                                                 cfg.max_attitude_correction_deg, cfg.max_height_correction_m,
                                                 self.calibrated, band[rows, cols])
            if fit is not None:
                return fit
            lf = self.last_fit
            if lf.height_disagrees and lf.plane.inliers >= CLEAR_VIEW_MIN_CELLS and lf.near_m is not None \
                    and lf.near_m <= CLEAR_VIEW_NEAR_M:
                # The floor right under the feet is clearly seen at another height than the
                # calibration says: the calibration is stale (another user, a changed mount), not
                # the floor. Classify on the measured floor (a stored height 12 cm too high made
                # the whole floor a 12 cm "obstacle"); the online calibration says and replaces it.
                self.height_overrides += 1
                return lf.plane
            self.fits_rejected += 1
            return prior_plane(up0, h0, self.calibrated)
        # No usable IMU: the floor from depth alone.
        self.last_fit = None
        pts = cl.cell_points(self.grid, cells)
        sel = valid & (cells < FIT_MAX_DISTANCE_M + 1.0)
        p = pts[sel].astype(np.float64)
        step = max(1, len(p) // FIT_MAX_POINTS)  # RANSAC scoring cost: a few thousand points are plenty
        return fit_floor(p[::step], np.linalg.norm(p[::step], axis=1), None, h0, self._tol,
                         cfg.max_attitude_correction_deg, cfg.max_height_correction_m, self.calibrated)

    def _blind_candidates(self, cells: np.ndarray) -> list[Candidate]:
        """No floor to compare with: whatever the depth shows near the optical axis, as "unknown".

        Sectors by the lateral offset in the camera frame; only rows within BLIND_ROWS_DEG of the
        optical axis (what is in front, not the floor or ceiling) and up to BLIND_RANGE_M.
        """
        cfg = self.cfg
        xs, ys = self.grid.rays()
        rows = np.abs(ys[:, 0]) <= np.tan(np.radians(BLIND_ROWS_DEG))
        z = cells[rows]
        lat = z * xs
        ok = (z >= cfg.min_range_m) & (z <= BLIND_RANGE_M)
        half = cfg.corridor_width_m / 2
        out = []
        for sector, m in (("left", (lat < -half) & (lat >= -half - cfg.side_width_m)), ("ahead", np.abs(lat) <= half),
                          ("right", (lat > half) & (lat <= half + cfg.side_width_m))):
            sel = ok & m
            if sel.sum() < cfg.min_hazard_cells * 4:
                continue
            d = float(np.percentile(z[sel], 5))
            bearing = float(np.degrees(np.arctan2(np.median(lat[sel]), np.median(z[sel]))))
            out.append(Candidate(sector, "unknown", d, bearing, 0.0, int(sel.sum()), 0.3))
        return out

    def process(self, depth_m: np.ndarray, stamp_ns: int, attitude: Attitude | None) -> FrameResult:
        t0 = time.perf_counter()
        cfg = self.cfg
        self.frames += 1
        if depth_m.shape != (self.intr.height, self.intr.width):
            raise ValueError(f"depth: expected {self.intr.height}x{self.intr.width}, got {depth_m.shape}")
        cells = cl.remove_flying(cl.downsample_depth(depth_m, cfg.grid_step_px))
        t1 = time.perf_counter()
        flags = []
        imu_state = "ok"
        if attitude is None or attitude.up is None:
            imu_state = "no_imu"
            flags.append("no IMU: floor from depth alone")
        elif attitude.stale:
            imu_state = "imu_stale"
            flags.append(f"IMU stale ({attitude.age_s:.2f} s): floor from depth alone")
        if not self.calibrated:
            flags.append(f"uncalibrated: camera height {self.camera_height_m:.2f} m assumed")
        depth_share = float((cells > 0).mean())
        if depth_share < MIN_DEPTH_SHARE:
            labels = np.full(cells.shape, cl.UNKNOWN, np.uint8)
            hazards = self.tracker.update([], stamp_ns)
            return FrameResult(stamp_ns, "no_depth", "; ".join([f"only {depth_share:.0%} of the view has depth"] + flags),
                               False, None, labels, [], hazards, None, {"total": (time.perf_counter() - t0) * 1e3})
        plane = self._floor(cells, attitude)
        t2 = time.perf_counter()
        if plane is None:
            labels = np.where(cells > 0, cl.OTHER, cl.UNKNOWN).astype(np.uint8)
            cands = self._blind_candidates(cells)
            hazards = self.tracker.update(cands, stamp_ns)
            status = imu_state if imu_state != "ok" else "floor_not_in_view"
            return FrameResult(stamp_ns, status, "; ".join(["no floor found in the depth"] + flags), False, None,
                               labels, cands, hazards, None, {"total": (time.perf_counter() - t0) * 1e3})
        if self.last_fit is not None and plane is self.last_fit.plane and self.last_fit.reason:
            flags.append(f"{self.last_fit.reason}: using the measured floor")
        geo = cl.geometry(self.grid, cells, plane, cfg)
        head_in_view, view_top = self._head_view(geo, plane, flags)
        labels = cl.classify(geo, cfg)
        t3 = time.perf_counter()
        cands = find_candidates(geo, labels, cfg, plane.source, plane.height_m)
        t4 = time.perf_counter()
        ahead = sector_masks(geo, cfg)["ahead"]
        floor_ahead = ahead & (labels == cl.FLOOR)
        n_floor = int(floor_ahead.sum())
        near = float(np.percentile(geo.horiz_m[floor_ahead], 5)) if n_floor else None
        confirmed = plane.source in ("imu+depth", "depth")  # the depth saw this floor, not the prior alone
        floor_visible = confirmed and n_floor >= MIN_FLOOR_CELLS and near is not None and near <= FLOOR_NEAR_MAX_M
        clear = None
        if floor_visible:
            clear = float(np.percentile(geo.horiz_m[floor_ahead], 95))
        else:
            flags.insert(0, "floor not in view ahead" if confirmed or self.last_fit is None or not self.last_fit.reason
                         else f"floor not in view ahead ({self.last_fit.reason})")
        if not confirmed:
            # The floor the user stands on is not seen: where it ends cannot be judged, so no
            # drop-off is reported from the prior plane alone (a pitch error of 2 deg puts the
            # floor 7 cm low at 2 m). Raised things still are (their tolerance is widened by the
            # prior's uncertainty, classify.geometry).
            cands = [c for c in cands if c.kind != "drop_off"]
            lf = self.last_fit
            lower = lf is not None and lf.plane is not None and lf.height_disagrees \
                and lf.plane.height_m > self.camera_height_m
            if lf is not None and (lf.plane is None or lower):
                # The ground in view is lower than the floor: a drop-off seen ahead a moment ago
                # has gone below the view as the user walked up to it (looking 10-16 deg down the
                # lowest image row meets the ground 1.4-1.7 m ahead). Keep warning for a while.
                # Also when the fit found no floor-like ground at all (lf.plane None): the lower
                # ground of a deep step (1 m, a platform edge) lies outside the fit's band around
                # the prior, so it is not "lower ground seen" but no ground seen, and the edge
                # walked up to is no less there.
                held = self._held_drop(stamp_ns, _bottom_of_view_m(geo, cfg, plane.height_m))
                if held is not None:
                    cands.append(held)
                    flags.append("step down ahead, its edge below the view")
        hazards = self.tracker.update(cands, stamp_ns)
        if floor_visible:
            # Not past a hazard ahead, nor past a gap of no depth in the corridor seen this frame
            # (an "unknown" candidate, before its track is raised): the floor beyond it is seen,
            # the gap itself is not.
            stops = [h.distance_m for h in hazards if h.sector == "ahead"]
            stops += [c.distance_m for c in cands if c.sector == "ahead" and c.kind == "unknown"]
            clear = round(min([clear] + stops), 3)
        if imu_state != "ok":
            status = imu_state
        elif not floor_visible:
            status = "floor_not_in_view"
        elif not self.calibrated:
            status = "uncalibrated"
        else:
            status = "ok"
        fitted = plane.height_m if confirmed and floor_visible else None
        measured, fit_near, fit_cells = None, None, 0
        lf = self.last_fit
        if lf is not None and lf.plane is not None and lf.plane.inliers >= MIN_FLOOR_CELLS:
            measured, fit_near, fit_cells = lf.plane.height_m, lf.near_m, lf.plane.inliers
        timings = {"downsample": (t1 - t0) * 1e3, "floor": (t2 - t1) * 1e3, "classify": (t3 - t2) * 1e3,
                   "hazards": (t4 - t3) * 1e3, "total": (time.perf_counter() - t0) * 1e3}
        return FrameResult(stamp_ns, status, "; ".join(flags), floor_visible, plane, labels, cands, hazards, clear,
                           timings, fitted, measured, fit_near, fit_cells, head_in_view, view_top)

    def _head_view(self, geo: cl.Geometry, plane: FloorPlane, flags: list[str]) -> tuple[bool, float | None]:
        """Is head height in view ``speak_distance_m`` ahead? Not: says so in ``flags``."""
        ahead_m = self.cfg.speak_distance_m
        head = head_top_m(self.cfg, plane.height_m)
        top = head_view_top_m(geo, self.cfg, plane.height_m, ahead_m)
        need = head + (HEAD_VIEW_HYSTERESIS_M if self.head_out else 0.0)
        in_view = top is not None and top >= need
        self.head_out = not in_view
        if not in_view:
            pitch, _ = plane.angles_deg()
            if top is None:
                reach = f"the view does not reach {ahead_m:g} m ahead"
            elif top <= 0.0:
                reach = f"the view ends on the floor before {ahead_m:g} m ahead"
            else:
                reach = f"{ahead_m:g} m ahead the view reaches {top:.2f} m high"
            flags.append(f"head height not in view: {reach}, the head {head:.2f} m (looking {pitch:.0f} deg "
                         f"down): overhangs cannot be seen")
        return in_view, None if top is None else round(top, 3)

    def _held_drop(self, stamp_ns: int, bottom_m: float | None) -> Candidate | None:
        """The drop-off ahead last seen before its edge went below the view, carried over at its
        distance less the distance walked since (never more than where the view now starts)."""
        sight = self.tracker.sighting("ahead", "drop")
        if sight is None:
            return None
        c, seen_ns = sight
        age_s = (stamp_ns - seen_ns) * 1e-9
        moved = self.travel.since(seen_ns, stamp_ns)
        if moved.source == "odometry":
            keep = (age_s <= DROP_HOLD_MAX_S and moved.walked_m <= c.distance_m + DROP_PASSED_M
                    and abs(moved.turned_deg or 0.0) <= DROP_TURNED_AWAY_DEG)
        else:
            keep = age_s <= DROP_HOLD_S
        if not keep:
            return None
        d = max(0.0, c.distance_m - moved.walked_m)
        if bottom_m is not None:
            d = min(d, bottom_m)
        return Candidate(c.sector, c.kind, d, c.bearing_deg, c.height_m, c.cells,
                         round(c.confidence * DROP_HOLD_CONFIDENCE, 3), held=True)

    def message(self, res: FrameResult, header: Header) -> Obstacles:
        pitch, roll = res.angles_deg()
        h = res.plane.height_m if res.plane is not None else self.camera_height_m
        return Obstacles(header, list(res.hazards), res.status, bool(res.floor_visible), round(float(h), 3),
                         pitch, roll, self.cfg.corridor_width_m, res.clear_ahead_m if res.floor_visible else None,
                         res.detail, res.head_in_view)


def no_frame_message(cfg: ObstaclesConfig, header: Header, status: str, detail: str, height_m: float) -> Obstacles:
    """What to publish when a frame could not be used at all (never "clear")."""
    return Obstacles(header, [], status, False, round(float(height_m), 3), None, None, cfg.corridor_width_m, None, detail)

