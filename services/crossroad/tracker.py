"""Vehicle tracking with stable IDs (pure).

Two modes:

* ``nearest_x`` (the paper, IX.A): each new box takes the ID of the old box whose centre x is
  nearest, if the difference is within a range of error; everything else is a new car.
* ``bytetrack`` (default): a constant-velocity Kalman filter per track on (cx, cy, w, h) with
  time-aware prediction, ByteTrack-style two-stage association (confident detections first
  against every track with IoU + motion gating, then the low-score detections against the
  tracks still unmatched), tentative tracks confirmed after :data:`CONFIRM_HITS` hits and kept
  through short misses (:attr:`Tracker.max_age_s`).

Every track keeps a short history of (time, box) for ranging (speed, time to contact).
"""

from __future__ import annotations

import itertools
import logging
import math
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment  # at import time: a lazy import stalls the first frame

log = logging.getLogger(__name__)

#: Detections at or above this score go to the first association stage (ByteTrack's split).
HIGH_SCORE = 0.5
#: Hits before a track is confirmed (three frames: one false positive rarely repeats three times).
CONFIRM_HITS = 3
#: A tentative track dies after this many consecutive misses.
TENTATIVE_MAX_MISSES = 2
#: Stage-one gate: cost below 1 means IoU > 0; motion gate admits small, fast boxes with no overlap.
MIN_IOU_STAGE1 = 0.1
MIN_IOU_STAGE2 = 0.3
#: Centre distance gate in units of the predicted box size (for small far boxes with no overlap).
MAX_CENTER_DIST_BOXES = 1.0
#: Paper's "range of error" for nearest-x association, px.
NEAREST_X_MAX_DX_PX = 60.0
#: History kept per track for ranging.
HISTORY_LEN = 90
#: Kalman noise: process acceleration (px/s^2 as a share of box height) and measurement (px share).
PROCESS_ACCEL_REL = 2.0
MEASURE_NOISE_REL = 0.05
MEASURE_NOISE_MIN_PX = 1.0


@dataclass
class Observation:
    t_s: float
    box: tuple[float, float, float, float]
    score: float
    detected: bool = True


@dataclass
class TrackState:
    track_id: int
    class_votes: Counter
    x: np.ndarray          # [cx, cy, w, h, vcx, vcy, vw, vh]
    P: np.ndarray
    last_t_s: float
    first_t_s: float
    hits: int = 1
    misses: int = 0
    age_frames: int = 1
    last_seen_t_s: float = 0.0
    history: deque = field(default_factory=lambda: deque(maxlen=HISTORY_LEN))
    lost: bool = False

    @property
    def class_name(self) -> str:
        return self.class_votes.most_common(1)[0][0]

    @property
    def confirmed(self) -> bool:
        return self.hits >= CONFIRM_HITS

    @property
    def box(self) -> tuple[float, float, float, float]:
        cx, cy, w, h = self.x[:4]
        return (float(cx - w / 2), float(cy - h / 2), float(cx + w / 2), float(cy + h / 2))

    @property
    def velocity_px_s(self) -> tuple[float, float]:
        return float(self.x[4]), float(self.x[5])


def _xywh(box) -> np.ndarray:
    x1, y1, x2, y2 = box
    return np.array([(x1 + x2) / 2, (y1 + y2) / 2, max(1.0, x2 - x1), max(1.0, y2 - y1)], float)


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU between xyxy boxes a (N,4) and b (M,4)."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-9)


def _assign(cost: np.ndarray, max_cost: float) -> list[tuple[int, int]]:
    if cost.size == 0:
        return []
    rows, cols = linear_sum_assignment(np.where(cost < max_cost, cost, 1e6))
    return [(int(r), int(c)) for r, c in zip(rows, cols) if cost[r, c] < max_cost]


class Tracker:
    """``update(t_s, detections)`` with detections as (class_name, score, box_xyxy)."""

    def __init__(self, mode: str = "bytetrack", max_age_s: float = 1.0, id_start: int = 1) -> None:
        if mode not in ("bytetrack", "nearest_x"):
            raise ValueError(f"tracker mode: expected 'bytetrack' or 'nearest_x', got {mode!r}")
        self.mode = mode
        self.max_age_s = max_age_s
        self.tracks: list[TrackState] = []
        self._ids = itertools.count(id_start)
        self.births = deque(maxlen=256)   # birth times, for the instability check
        self.lost_tracks: list[TrackState] = []  # tracks removed at the last update

    # -- Kalman ------------------------------------------------------------------------------
    def _new(self, t_s: float, cls: str, score: float, box) -> TrackState:
        z = _xywh(box)
        x = np.concatenate([z, np.zeros(4)])
        s = max(z[3], 4.0)
        P = np.diag([(0.1 * s) ** 2] * 4 + [(2.0 * s) ** 2] * 4)
        tr = TrackState(next(self._ids), Counter({cls: 1}), x, P, t_s, t_s, last_seen_t_s=t_s)
        tr.history.append(Observation(t_s, tuple(map(float, box)), score))
        self.births.append(t_s)
        return tr

    @staticmethod
    def _predict(tr: TrackState, t_s: float) -> None:
        dt = max(0.0, t_s - tr.last_t_s)
        if dt == 0:
            return
        F = np.eye(8)
        F[:4, 4:] = np.eye(4) * dt
        q = (PROCESS_ACCEL_REL * max(tr.x[3], 4.0)) ** 2
        G = np.vstack([np.eye(4) * 0.5 * dt * dt, np.eye(4) * dt])
        tr.x = F @ tr.x
        tr.x[2:4] = np.maximum(tr.x[2:4], 1.0)
        tr.P = F @ tr.P @ F.T + G @ G.T * q
        tr.last_t_s = t_s

    @staticmethod
    def _correct(tr: TrackState, box) -> None:
        z = _xywh(box)
        H = np.hstack([np.eye(4), np.zeros((4, 4))])
        r = np.maximum(MEASURE_NOISE_REL * z[[3, 3, 2, 3]], MEASURE_NOISE_MIN_PX) ** 2
        S = H @ tr.P @ H.T + np.diag(r)
        K = tr.P @ H.T @ np.linalg.inv(S)
        tr.x = tr.x + K @ (z - H @ tr.x)
        tr.P = (np.eye(8) - K @ H) @ tr.P

    def _hit(self, tr: TrackState, t_s: float, cls: str, score: float, box) -> None:
        if self.mode == "bytetrack":
            self._correct(tr, box)
        else:
            z = _xywh(box)
            dt = t_s - tr.last_seen_t_s
            if dt > 0:
                tr.x[4:] = (z - tr.x[:4]) / dt
            tr.x[:4] = z
            tr.last_t_s = t_s
        tr.class_votes[cls] += 1
        tr.hits += 1
        tr.misses = 0
        tr.last_seen_t_s = t_s
        tr.history.append(Observation(t_s, tuple(map(float, box)), score))

    # -- association ---------------------------------------------------------------------------
    def _cost(self, tracks: list[TrackState], dets: list, min_iou: float) -> np.ndarray:
        tb = np.array([t.box for t in tracks], float).reshape(-1, 4)
        db = np.array([d[2] for d in dets], float).reshape(-1, 4)
        iou = iou_matrix(tb, db)
        cost = 1.0 - iou
        cost[iou < min_iou] = 1e6
        # Motion gate: a small far box can jump more than its size; admit by centre distance.
        for i, t in enumerate(tracks):
            size = max(t.x[2], t.x[3])
            for j, d in enumerate(dets):
                if iou[i, j] >= min_iou:
                    continue
                dz = _xywh(d[2])
                dist = math.hypot(dz[0] - t.x[0], dz[1] - t.x[1]) / size
                ratio = max(dz[3] / t.x[3], t.x[3] / dz[3])
                if dist < MAX_CENTER_DIST_BOXES and ratio < 1.5:
                    cost[i, j] = 1.0 + dist  # worse than any overlap
        return cost

    def update(self, t_s: float, detections: list[tuple[str, float, tuple]]) -> list[TrackState]:
        """Associate ``detections`` at time ``t_s``; returns the live tracks."""
        for tr in self.tracks:
            tr.age_frames += 1
        if self.mode == "nearest_x":
            unmatched = self._update_nearest_x(t_s, detections)
        else:
            unmatched = self._update_bytetrack(t_s, detections)
        for j in unmatched:
            cls, score, box = detections[j]
            self.tracks.append(self._new(t_s, cls, score, box))
        alive, self.lost_tracks = [], []
        for tr in self.tracks:
            if t_s - tr.last_seen_t_s > self.max_age_s or (not tr.confirmed and tr.misses > TENTATIVE_MAX_MISSES):
                tr.lost = True
                self.lost_tracks.append(tr)
            else:
                alive.append(tr)
        self.tracks = alive
        return self.tracks

    def _update_bytetrack(self, t_s: float, dets: list) -> list[int]:
        for tr in self.tracks:
            self._predict(tr, t_s)
        high = [j for j, d in enumerate(dets) if d[1] >= HIGH_SCORE]
        low = [j for j, d in enumerate(dets) if d[1] < HIGH_SCORE]
        pending = list(range(len(self.tracks)))
        # Stage 1: confident detections against every track (confirmed first by cost order).
        cost = self._cost([self.tracks[i] for i in pending], [dets[j] for j in high], MIN_IOU_STAGE1)
        matched_t, matched_d = set(), set()
        for r, c in _assign(cost, 1e5):
            self._hit(self.tracks[pending[r]], t_s, *dets[high[c]])
            matched_t.add(pending[r])
            matched_d.add(high[c])
        # Stage 2: low-score detections continue the tracks still unmatched (stricter IoU gate).
        rest = [i for i in pending if i not in matched_t]
        cost2 = self._cost([self.tracks[i] for i in rest], [dets[j] for j in low], MIN_IOU_STAGE2)
        for r, c in _assign(cost2, 1.0 - MIN_IOU_STAGE2 + 1e-9):
            self._hit(self.tracks[rest[r]], t_s, *dets[low[c]])
            matched_t.add(rest[r])
            matched_d.add(low[c])
        for i, tr in enumerate(self.tracks):
            if i not in matched_t:
                tr.misses += 1
        # Unlike ByteTrack, a low-score detection left over may start a tentative track: the
        # detector profile (and so the reliable range) is measured at the low threshold, and far
        # vehicles score low. Confirmation still needs CONFIRM_HITS hits.
        return [j for j in range(len(dets)) if j not in matched_d]

    def _update_nearest_x(self, t_s: float, dets: list) -> list[int]:
        pairs = []
        for i, tr in enumerate(self.tracks):
            for j, d in enumerate(dets):
                dx = abs((d[2][0] + d[2][2]) / 2 - tr.x[0])
                if dx <= NEAREST_X_MAX_DX_PX:
                    pairs.append((dx, i, j))
        used_t, used_d = set(), set()
        for _, i, j in sorted(pairs):
            if i in used_t or j in used_d:
                continue
            used_t.add(i)
            used_d.add(j)
            self._hit(self.tracks[i], t_s, *dets[j])
        for i, tr in enumerate(self.tracks):
            if i not in used_t:
                tr.misses += 1
        return [j for j in range(len(dets)) if j not in used_d]

    def births_since(self, t_s: float) -> int:
        return sum(1 for b in self.births if b >= t_s)
