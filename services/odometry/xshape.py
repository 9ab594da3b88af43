"""Method 1 (paper V): a smooth static surface in front (a wall) tracked through an X of depth samples.

The X is centred on the middle row of the depth image. Its samples decide whether a wall is in
range (enough valid depth, nearer than ``xshape_max_range_m``), whether it is smooth (each sample's
deviation from the surface through the centre is under a critical threshold: a plane fitted to
the X, deviations under ``xshape_flatness_m`` plus 1% of the depth), and its deflection (the
plane's normal). The distance walked is the change of the wall's distance, projected on the
forward axis; the heading comes from the gyro when there is one, else from the change of the
deflection. A surface that approaches faster than a walker could is a dynamic body: rejected
until a new surface meets every condition.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.odometry import pose as se3
from services.odometry.config import OdometryConfig
from services.odometry.inputs import Intrinsics

#: The wall must face the camera: its normal within this of the optical axis (else the forward
#: motion it implies divides by a small cosine).
MAX_WALL_OBLIQUITY_DEG = 60.0
#: Depth relative deviation accepted on top of the absolute flatness (noise grows with depth).
FLATNESS_REL = 0.01


@dataclass
class Wall:
    normal: np.ndarray  # unit, camera frame, pointing away from the camera
    distance_m: float  # distance of the camera to the plane along the normal
    mean_depth_m: float
    valid_frac: float
    max_dev_m: float


@dataclass
class XShapeResult:
    ok: bool
    T_prev_cur: np.ndarray | None
    forward_m: float
    confidence: float
    reason: str
    wall: Wall | None = None


def x_pattern(intr: Intrinsics, n: int, half_width_frac: float) -> np.ndarray:
    """Pixel coordinates (n*2, 2) of the X: two diagonals through the image centre (middle row)."""
    hw = half_width_frac * intr.width
    hh = min(hw * intr.height / intr.width, intr.height / 2 - 1)
    s = np.linspace(-1.0, 1.0, n)
    cx, cy = (intr.width - 1) / 2.0, (intr.height - 1) / 2.0
    d1 = np.column_stack([cx + s * hw, cy + s * hh])
    d2 = np.column_stack([cx + s * hw, cy - s * hh])
    return np.vstack([d1, d2])


def detect_wall(depth_m: np.ndarray, intr: Intrinsics, cfg: OdometryConfig, pattern: np.ndarray) -> tuple[Wall | None, str]:
    u = np.round(pattern[:, 0]).astype(int)
    v = np.round(pattern[:, 1]).astype(int)
    z = depth_m[v, u].astype(np.float64)
    valid = (z >= cfg.min_depth_m) & (z <= cfg.xshape_max_range_m)
    frac = float(valid.mean())
    if frac < cfg.xshape_min_valid:
        return None, f"no surface in range ({frac:.0%} of the X has depth under {cfg.xshape_max_range_m} m)"
    X = np.column_stack([(pattern[valid, 0] - intr.cx_px) * z[valid] / intr.fx_px,
                         (pattern[valid, 1] - intr.cy_px) * z[valid] / intr.fy_px, z[valid]])
    c = X.mean(axis=0)
    _, _, vt = np.linalg.svd(X - c)
    n = vt[2]
    if n[2] < 0:
        n = -n
    dev = np.abs((X - c) @ n)
    limit = cfg.xshape_flatness_m + FLATNESS_REL * z[valid]
    if np.any(dev > limit):
        return None, f"surface not smooth (deviation {dev.max():.2f} m over the critical {float(limit.max()):.2f} m)"
    if n[2] < math.cos(math.radians(MAX_WALL_OBLIQUITY_DEG)):
        return None, "surface too oblique to measure forward motion"
    return Wall(n, float(n @ c), float(z[valid].mean()), frac, float(dev.max())), "ok"


class XShapeOdometry:
    def __init__(self, intr: Intrinsics, cfg: OdometryConfig | None = None):
        self.intr = intr
        self.cfg = cfg or OdometryConfig()
        self.pattern = x_pattern(intr, self.cfg.xshape_points, self.cfg.xshape_half_width_frac)
        self.prev: Wall | None = None
        self.prev_stamp_ns: int | None = None

    def reset(self) -> None:
        self.prev = None

    def step(self, depth_m: np.ndarray, stamp_ns: int, R_prev_cur_gyro: np.ndarray | None = None) -> XShapeResult:
        wall, why = detect_wall(depth_m, self.intr, self.cfg, self.pattern)
        prev, prev_ns = self.prev, self.prev_stamp_ns
        self.prev, self.prev_stamp_ns = wall, stamp_ns
        if wall is None:
            return XShapeResult(False, None, 0.0, 0.0, why)
        if prev is None or prev_ns is None:
            return XShapeResult(False, None, 0.0, 0.0, "new surface: waiting for a second frame", wall)
        dt_s = max((stamp_ns - prev_ns) * 1e-9, 1e-3)
        forward_m = (prev.distance_m - wall.distance_m) / float(prev.normal[2])
        speed = abs(forward_m) / dt_s
        if speed > self.cfg.max_walk_speed_mps:
            self.prev = None  # the paper: neglect this body until a new one meets all requirements
            return XShapeResult(False, None, 0.0, 0.0, f"surface moves at {speed:.1f} m/s: dynamic, ignored", wall)
        if R_prev_cur_gyro is not None:
            R = R_prev_cur_gyro
        else:
            # rotation from the deflection of the X: the normal turned by R^T
            axis = np.cross(wall.normal, prev.normal)
            s = float(np.linalg.norm(axis))
            R = np.eye(3) if s < 1e-9 else se3.exp_so3(axis / s * math.asin(min(1.0, s)))
        T = se3.make(R, [0.0, 0.0, forward_m])
        flat = 1.0 - wall.max_dev_m / (self.cfg.xshape_flatness_m + FLATNESS_REL * wall.mean_depth_m)
        conf = float(np.clip(wall.valid_frac * (0.5 + 0.5 * flat) * float(prev.normal[2]), 0.0, 1.0))
        return XShapeResult(True, T, float(forward_m), conf, "ok", wall)
