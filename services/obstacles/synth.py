"""Analytic synthetic depth for tests: a floor (with an optional step down), boxes, seen from a
camera at a given height, heading, pitch and roll. Exact by construction (no sensor model).

World frame as the simulator: x east, y north, z up, floor z = 0; the camera faces +y at yaw 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.obstacles.floor import Intrinsics

#: D455 colour 640x480 (depth aligned to colour), as librealsense reports it (about).
D455_640 = Intrinsics(640, 480, 386.0, 386.0, 321.2, 238.6)


def camera_pose(x_m: float, y_m: float, z_m: float, yaw_deg: float = 0.0, pitch_deg: float = 0.0,
                roll_deg: float = 0.0) -> np.ndarray:
    """4x4 camera-to-world transform; pitch > 0 looks down, roll > 0 right side down, yaw CCW."""
    base = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # columns: cam x, y, z in world
    p, r, y = math.radians(-pitch_deg), math.radians(roll_deg), math.radians(yaw_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(p), -math.sin(p)], [0, math.sin(p), math.cos(p)]])
    rz = np.array([[math.cos(r), -math.sin(r), 0], [math.sin(r), math.cos(r), 0], [0, 0, 1]])
    yaw = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = yaw @ base @ rx @ rz
    T[:3, 3] = (x_m, y_m, z_m)
    return T


def up_in_camera(T_world_camera: np.ndarray) -> np.ndarray:
    return T_world_camera[:3, :3].T @ np.array([0.0, 0.0, 1.0])


@dataclass
class Scene:
    """Floor at z = 0 for y < step_y_m, at -step_depth_m beyond; axis-aligned boxes (x0,x1,y0,y1,z0,z1)."""

    boxes: list[tuple[float, float, float, float, float, float]] = field(default_factory=list)
    step_y_m: float | None = None
    step_depth_m: float = 0.0
    floor: bool = True


def render_depth(scene: Scene, T_world_camera: np.ndarray, intr: Intrinsics = D455_640) -> np.ndarray:
    """True z-depth (float32, 0 = nothing hit) by ray casting."""
    xs, ys = intr.rays()
    R = T_world_camera[:3, :3]
    o = T_world_camera[:3, 3]
    d = [R[k, 0] * xs + R[k, 1] * ys + R[k, 2] for k in range(3)]  # world dirs with cam z = 1
    best = np.full((intr.height, intr.width), np.inf)
    if scene.floor:
        with np.errstate(divide="ignore", invalid="ignore"):
            t0 = (0.0 - o[2]) / d[2]
            yy = o[1] + t0 * d[1]
            if scene.step_y_m is not None:
                t0 = np.where(yy < scene.step_y_m, t0, np.inf)
                t1 = (-scene.step_depth_m - o[2]) / d[2]
                y1 = o[1] + t1 * d[1]
                t1 = np.where(y1 >= scene.step_y_m, t1, np.inf)
                t0 = np.minimum(np.where(t0 > 0, t0, np.inf), np.where(t1 > 0, t1, np.inf))
                # The riser (vertical face at y = step_y_m, facing +y is hidden; facing -y is seen from beyond).
                tr = (scene.step_y_m - o[1]) / d[1]
                zr = o[2] + tr * d[2]
                riser = (tr > 0) & (zr <= 0) & (zr >= -scene.step_depth_m)
                t0 = np.where(riser & (tr < t0), tr, t0)
        best = np.where(t0 > 0, t0, np.inf)
    for (x0, x1, y0, y1, z0, z1) in scene.boxes:
        tmin = np.full(best.shape, -np.inf)
        tmax = np.full(best.shape, np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            for k, (lo, hi) in enumerate(((x0, x1), (y0, y1), (z0, z1))):
                a = (lo - o[k]) / d[k]
                b = (hi - o[k]) / d[k]
                tmin = np.maximum(tmin, np.minimum(a, b))
                tmax = np.minimum(tmax, np.maximum(a, b))
        hit = (tmax >= tmin) & (tmin > 0.05)
        best = np.where(hit & (tmin < best), tmin, best)
    return np.where(np.isfinite(best), best, 0.0).astype(np.float32)


def accel_at_rest(T_world_camera: np.ndarray) -> np.ndarray:
    """What the accelerometer reads (camera frame) for a camera at rest: +g along world up."""
    return up_in_camera(T_world_camera) * 9.80665
