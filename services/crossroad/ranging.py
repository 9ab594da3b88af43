"""Distance, speed and time to reach the safety margin of a tracked vehicle, with uncertainty.

Modes of distance:

* ``pinhole`` (default): distance = fy * H / h with a per-class height prior H (height does not
  depend on whether the vehicle is seen side-on or head-on). The prior's spread is part of the
  reported sigma. Where the D455 depth covers the box (front camera, within
  :attr:`RangingConfig.depth_max_m`), the median depth of the box centre replaces it.
* ``paper_area``: the paper's calibration (IX.A), distance = 160000 / (2 * area_px). Kept for
  comparison; area falls with the square of distance, so this inverse-linear law only holds
  near its calibration point (we report its sigma as 50%).

Speed is the slope of a least-squares line through the distances of the last
:attr:`RangingConfig.window_s` seconds (its standard error is the speed sigma, plus the prior's
scale error). Time to contact from the rate of change of box scale, tau = s / (-ds/dt) with
s = 1/h, needs no size prior at all; the time to reach the margin is the more conservative
(lower bound) of the two estimates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Literal

import numpy as np

from services.crossroad.tracker import TrackState
from wayguide.geometry import Intrinsics

#: Per-class height prior (m, 1 sigma). Cars 1.4-1.7 m, SUVs and pickups up to 1.9 m; trucks and
#: buses vary most. A bicycle or motorcycle with its rider.
HEIGHT_PRIOR_M: dict[str, tuple[float, float]] = {
    "car": (1.55, 0.15),
    "truck": (3.0, 0.6),
    "bus": (3.1, 0.3),
    "motorcycle": (1.45, 0.15),
    "bicycle": (1.7, 0.15),
}
#: The paper's area calibration constant (px^2 * m) and our sigma for it.
PAPER_AREA_CONSTANT = 160000.0
PAPER_AREA_REL_SIGMA = 0.5
#: Below this approach speed a vehicle is treated as stopped (m/s; ~2 km/h).
MIN_APPROACH_MPS = 0.5
#: Box-height measurement noise, relative (the measured jitter is ~3-6%) with a 1 px floor.
HEIGHT_NOISE_REL = 0.05
#: Minimum observations and time span for a speed.
MIN_OBS_FOR_SPEED = 4
MIN_SPAN_FOR_SPEED_S = 0.3
#: Lower bounds are taken at this many sigma (conservative side, ~98%).
K_SIGMA = 2.0
#: A box whose top or bottom is this close to (or beyond) the image edge is cut: its height is
#: only a lower bound of the vehicle's, so its pinhole distance is only an upper bound (a car
#: filling a narrow tele side view is ~10 m away and looks much farther). Such boxes are left
#: out of the distance and scale fits; the distance now comes from the fit of the uncut ones,
#: and is never more than the cut box's (upper bound) distance.
CUT_EDGE_PX = 2.0
#: ... plus this share of the box height: detector boxes jitter by ~3-6 % of their height
#: (measured, detector_profile.json), so a cut box can end a little inside the image.
CUT_EDGE_REL = 0.1

Direction = Literal["left_to_right", "right_to_left", "towards", "away", "unknown"]


@dataclass
class RangingConfig:
    mode: str = "pinhole"  # pinhole | paper_area
    margin_m: float = 2.0
    window_s: float = 3.0
    depth_max_m: float = 8.0
    depth_min_m: float = 0.4
    #: Lateral image speed (px/s, as a share of box width per s) that counts as moving across.
    across_rel_per_s: float = 0.3


@dataclass
class RangeEstimate:
    distance_m: float | None
    distance_sigma_m: float | None
    speed_mps: float | None          # approach speed along the road (> 0 approaching)
    speed_sigma_mps: float | None
    time_to_margin_s: float | None   # central estimate; inf when not approaching
    time_to_margin_sigma_s: float | None
    time_to_margin_low_s: float | None  # lower bound used by the decision
    ttc_scale_s: float | None
    approaching: bool
    direction: Direction
    source: str


def _linfit(t: np.ndarray, y: np.ndarray, w: np.ndarray | None = None) -> tuple[float, float, float, float]:
    """y = a + b t; returns a, b, sigma_a, sigma_b (residual-based standard errors)."""
    w = np.ones_like(t) if w is None else w
    W = np.sum(w)
    tm, ym = np.sum(w * t) / W, np.sum(w * y) / W
    stt = np.sum(w * (t - tm) ** 2)
    b = float(np.sum(w * (t - tm) * (y - ym)) / max(stt, 1e-12))
    a = float(ym - b * tm)
    n = len(t)
    res = y - (a + b * t)
    s2 = float(np.sum(w * res ** 2) / max(W, 1e-12) * n / max(n - 2, 1))
    sb = math.sqrt(s2 / max(stt / W * n, 1e-12) * 1.0)
    sa = math.sqrt(s2 * (1.0 / n + tm ** 2 / max(stt / W * n, 1e-12)))
    return a, b, sa, sb


def distance_from_box(box, class_name: str, intr: Intrinsics, mode: str = "pinhole") -> tuple[float, float, str]:
    """Distance (m), its sigma and the source name, from one box."""
    x1, y1, x2, y2 = box
    h = max(1.0, y2 - y1)
    if mode == "paper_area":
        area = max(1.0, (x2 - x1) * h)
        d = PAPER_AREA_CONSTANT / (2.0 * area)
        return d, PAPER_AREA_REL_SIGMA * d, "paper_area"
    H, sH = HEIGHT_PRIOR_M.get(class_name, HEIGHT_PRIOR_M["car"])
    d = intr.fy_px * H / h
    rel = math.hypot(sH / H, max(HEIGHT_NOISE_REL, 1.0 / h))
    return d, rel * d, "pinhole"


def box_cut(box, intr: Intrinsics) -> bool:
    """The box touches the top or bottom image edge (its height is cut, see CUT_EDGE_PX)."""
    edge = CUT_EDGE_PX + CUT_EDGE_REL * max(0.0, box[3] - box[1])
    return box[1] <= edge or box[3] >= intr.height - 1 - edge


def estimate(track: TrackState, intr: Intrinsics, cfg: RangingConfig, now_s: float, camera: str,
             depth_at: Callable[[tuple], float | None] | None = None) -> RangeEstimate:
    """Range, speed and time to margin of ``track`` at ``now_s`` seen by ``camera``."""
    recent = [o for o in track.history if o.detected and now_s - o.t_s <= cfg.window_s]
    cls = track.class_name
    box = track.box
    d_now, sd_now, source = distance_from_box(box, cls, intr, cfg.mode)
    cut_now = False
    if depth_at is not None:
        dz = depth_at(box)
        if dz is not None and cfg.depth_min_m <= dz <= cfg.depth_max_m:
            # D455 RMS error ~2% at 4 m, growing with distance squared.
            d_now, sd_now, source = dz, max(0.02, 0.005 * dz * dz), "depth"
    if source != "depth" and cfg.mode == "pinhole":
        cut_now = box_cut(box, intr)
        # Only uncut boxes measure distance (and scale); a cut one bounds it from above.
        obs = [o for o in recent if not box_cut(o.box, intr)]
    else:
        obs = recent
    d_cap = d_now if cut_now else math.inf
    direction: Direction = "unknown"
    if len(recent) >= 2:
        dt_x = recent[-1].t_s - recent[0].t_s
        if dt_x > 0:
            cx0 = (recent[0].box[0] + recent[0].box[2]) / 2
            cx1 = (recent[-1].box[0] + recent[-1].box[2]) / 2
            width = max(1.0, box[2] - box[0])
            vx_rel = (cx1 - cx0) / dt_x / width
            if vx_rel > cfg.across_rel_per_s:
                direction = "left_to_right"
            elif vx_rel < -cfg.across_rel_per_s:
                direction = "right_to_left"
    span = obs[-1].t_s - obs[0].t_s if obs else 0.0
    if len(obs) < MIN_OBS_FOR_SPEED or span < MIN_SPAN_FOR_SPEED_S:
        # No speed yet: we can not rule out that it is approaching (conservative).
        return RangeEstimate(d_now, sd_now, None, None, None, None, None, None, True, direction, source)
    t = np.array([o.t_s - now_s for o in obs])
    dists = np.array([distance_from_box(o.box, cls, intr, cfg.mode)[0] for o in obs])
    a, b, sa, sb = _linfit(t, dists)
    prior_rel = sd_now / max(d_now, 1e-6) if source != "depth" else 0.0
    if source == "depth":
        a = d_now
    # a is the fit's distance now (extrapolated from the uncut boxes when the box is cut now).
    a = min(a, d_cap)
    v = -b
    sv = math.hypot(sb, prior_rel * abs(v))
    sd = math.hypot(sa, prior_rel * a) if source != "depth" else sd_now
    # Time to contact from the scale rate (no size prior): s = 1/h linear in time.
    s = np.array([1.0 / max(1.0, o.box[3] - o.box[1]) for o in obs])
    sa_, sb_, ssa, ssb = _linfit(t, s)
    ttc = None
    if sb_ < 0:
        ttc = float(sa_ / -sb_)
    margin = cfg.margin_m
    if v <= MIN_APPROACH_MPS:
        approaching = v + K_SIGMA * sv > MIN_APPROACH_MPS  # can not rule out approaching
        if not approaching:
            if direction == "unknown":
                direction = "away" if v < -MIN_APPROACH_MPS else "unknown"
            return RangeEstimate(a, sd, v, sv, math.inf, None, math.inf, ttc, False, direction, source)
        # Slow or uncertain: bound the time with the fastest plausible speed.
        v_hi = v + K_SIGMA * sv
        t_low = max(0.0, (a - K_SIGMA * sd - margin) / v_hi)
        return RangeEstimate(a, sd, v, sv, None, None, t_low, ttc, True,
                             "towards" if direction == "unknown" else direction, source)
    # The size prior scales distance and speed alike, so it cancels in (d - margin) / v except
    # in the margin term: the time bounds use the fit's own errors, the prior only on the margin.
    tm = max(0.0, (a - margin) / v)
    stm = math.sqrt((sa / v) ** 2 + ((a - margin) * sb / v ** 2) ** 2 + (prior_rel * margin / v) ** 2)
    low_pin = max(0.0, (a - K_SIGMA * sa - margin * (1 + K_SIGMA * prior_rel)) / (v + K_SIGMA * sb))
    low = low_pin
    if ttc is not None and source == "depth":
        # With depth, distance and scale are independent measurements: take the worse bound.
        sttc = math.hypot(ssa / -sb_, sa_ * ssb / sb_ ** 2)
        low = min(low, max(0.0, (ttc - K_SIGMA * sttc) * (1 - margin / max(margin + 1e-3, a))))
    elif ttc is not None:
        # With the pinhole, tau = d / v carries the same information as the fit (noisier for far
        # boxes), so it is a cross-check: when the scale says "much sooner" than the pinhole's own
        # lower bound, believe the scale.
        t_scale = ttc * (1 - margin / max(margin + 1e-3, a))
        if t_scale < low:
            low = max(0.0, t_scale)
    return RangeEstimate(a, sd, v, sv, tm, stm, low, ttc, True,
                         "towards" if direction == "unknown" else direction, source)


def depth_lookup(depth_m: np.ndarray, scale_x: float = 1.0, scale_y: float = 1.0) -> Callable[[tuple], float | None]:
    """Median valid depth in the central half of a box (depth aligned to colour)."""

    def at(box) -> float | None:
        x1, y1, x2, y2 = box
        cx, cy, w, h = (x1 + x2) / 2, (y1 + y2) / 2, (x2 - x1) / 4, (y2 - y1) / 4
        xa, xb = int(max(0, (cx - w) * scale_x)), int(min(depth_m.shape[1], (cx + w) * scale_x))
        ya, yb = int(max(0, (cy - h) * scale_y)), int(min(depth_m.shape[0], (cy + h) * scale_y))
        if xb <= xa or yb <= ya:
            return None
        patch = depth_m[ya:yb, xa:xb]
        valid = patch[patch > 0]
        if valid.size < max(4, 0.3 * patch.size):
            return None
        return float(np.median(valid))

    return at
