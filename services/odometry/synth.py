"""A tiny ray-cast RGB-D scene (textured planes) for unit tests and sanity checks with exact motion.

Not the project's simulator (``services.capture.sim``): this is only enough to check that each
method recovers a known camera motion.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from services.odometry.inputs import Intrinsics

#: Texture cells per metre on the planes (blobs a few pixels wide at a few metres).
TEXTURE_PX_PER_M = 200.0
TEXTURE_SIZE = 1024


@dataclass
class Plane:
    normal: tuple[float, float, float]  # unit normal, world frame
    offset_m: float  # n . X = offset
    texture_seed: int
    speed_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)  # a moving plane (a dynamic body)
    extent: tuple[float, float, float, float] | None = None  # (u0, u1, v0, v1) in-plane bounds, metres


@lru_cache(maxsize=32)
def make_texture(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    tex = np.zeros((TEXTURE_SIZE, TEXTURE_SIZE), np.float32)
    for sigma, amp in ((12, 90.0), (4, 60.0), (1.5, 40.0)):
        n = rng.normal(0, 1, (TEXTURE_SIZE, TEXTURE_SIZE)).astype(np.float32)
        n = cv2.GaussianBlur(n, (0, 0), sigma)
        tex += amp * n / (n.std() + 1e-6)
    return np.clip(128 + tex, 0, 255).astype(np.float32)


def room(seed: int = 0, width_m: float = 4.0, height_m: float = 3.0, front_m: float = 12.0) -> list[Plane]:
    """A corridor: floor 1.6 m below the camera, ceiling, two side walls, an end wall (world y down)."""
    return [
        Plane((0.0, -1.0, 0.0), -1.6, seed + 1),  # floor at y = +1.6
        Plane((0.0, 1.0, 0.0), -(height_m - 1.6), seed + 2),  # ceiling
        Plane((1.0, 0.0, 0.0), -width_m / 2, seed + 3),  # left wall x = -w/2
        Plane((-1.0, 0.0, 0.0), -width_m / 2, seed + 4),  # right wall x = +w/2
        Plane((0.0, 0.0, -1.0), -front_m, seed + 5),  # end wall z = front
    ]


class Scene:
    def __init__(self, planes: list[Plane], intr: Intrinsics):
        self.planes = planes
        self.intr = intr
        self.textures = {p.texture_seed: make_texture(p.texture_seed) for p in planes}  # cached, read-only
        v, u = np.mgrid[0:intr.height, 0:intr.width].astype(np.float64)
        self.rays = np.dstack([(u - intr.cx_px) / intr.fx_px, (v - intr.cy_px) / intr.fy_px, np.ones_like(u)]).reshape(-1, 3)

    def render(self, T_w_c: np.ndarray, t_s: float = 0.0, brightness: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(BGR uint8, depth metres float32) seen from camera pose T_w_c at time t_s."""
        R, c = T_w_c[:3, :3], T_w_c[:3, 3]
        d = self.rays @ R.T  # ray directions (world), z-component in camera = 1
        best = np.full(len(d), np.inf)
        gray = np.zeros(len(d), np.float32)
        for p in self.planes:
            n = np.asarray(p.normal, float)
            off = p.offset_m + float(n @ np.asarray(p.speed_mps)) * t_s
            denom = d @ n
            with np.errstate(divide="ignore", invalid="ignore"):
                s = (off - c @ n) / denom
            X = c + d * s[:, None] - np.asarray(p.speed_mps) * t_s
            # in-plane texture coordinates
            a = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
            a /= np.linalg.norm(a)
            b = np.cross(n, a)
            pu, pv = X @ a, X @ b
            hit = (s > 1e-3) & np.isfinite(s) & (s < best)
            if p.extent is not None:
                u0, u1, v0, v1 = p.extent
                hit &= (pu >= u0) & (pu <= u1) & (pv >= v0) & (pv <= v1)
            tex = self.textures[p.texture_seed]
            tu = np.mod(pu * TEXTURE_PX_PER_M, TEXTURE_SIZE - 1).astype(np.float32)
            tv = np.mod(pv * TEXTURE_PX_PER_M, TEXTURE_SIZE - 1).astype(np.float32)
            h, w = self.intr.height, self.intr.width
            val = cv2.remap(tex, np.nan_to_num(tu).reshape(h, w), np.nan_to_num(tv).reshape(h, w),
                            cv2.INTER_LINEAR).ravel()
            gray = np.where(hit, val, gray)
            best = np.where(hit, s, best)
        depth = np.where(np.isfinite(best), best, 0.0).reshape(h, w).astype(np.float32)
        g = np.clip(gray.reshape(h, w) + brightness, 0, 255).astype(np.uint8)
        return cv2.cvtColor(g, cv2.COLOR_GRAY2BGR), depth


def default_intrinsics(width: int = 640, height: int = 480) -> Intrinsics:
    """A D455-like colour camera (about 87 x 58 degrees is its depth FOV; colour ~90 x 65)."""
    f = 0.6 * width
    return Intrinsics(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)
