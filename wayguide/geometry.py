"""Geometry shared by the services (numpy only)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of one camera image, in pixels; integer pixel coordinates are pixel
    centres. ``model`` / ``coeffs``: the lens distortion where known (Brown-Conrady k1 k2 p1 p2
    k3, as librealsense reports it); "none" for the simulator's and an uncalibrated webcam's."""

    width: int
    height: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    model: str = "none"
    coeffs: tuple[float, ...] = ()

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> "Intrinsics":
        """Nominal intrinsics of an uncalibrated camera from its horizontal field of view:
        square pixels, principal point at the image centre."""
        f = width / 2.0 / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(int(width), int(height), f, f, (width - 1) / 2.0, (height - 1) / 2.0)

    @classmethod
    def from_rs(cls, intr) -> "Intrinsics":
        """From a ``pyrealsense2.intrinsics``."""
        model = str(intr.model).split(".")[-1]
        return cls(intr.width, intr.height, float(intr.fx), float(intr.fy), float(intr.ppx), float(intr.ppy),
                   model, tuple(float(c) for c in intr.coeffs))

    @classmethod
    def coerce(cls, obj) -> "Intrinsics":
        """From anything with width/height/fx_px/fy_px/cx_px/cy_px attributes (a CameraInfo
        message, the simulator's); its distortion where it has one."""
        if isinstance(obj, cls):
            return obj
        return cls(int(obj.width), int(obj.height), float(obj.fx_px), float(obj.fy_px), float(obj.cx_px),
                   float(obj.cy_px), str(getattr(obj, "distortion_model", None) or getattr(obj, "model", None)
                                         or "none"),
                   tuple(float(c) for c in (getattr(obj, "coeffs", None) or ())))

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2 * math.atan(self.width / 2 / self.fx_px))

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2 * math.atan(self.height / 2 / self.fy_px))

    def K(self) -> np.ndarray:
        """The 3x3 camera matrix."""
        return np.array([[self.fx_px, 0, self.cx_px], [0, self.fy_px, self.cy_px], [0, 0, 1.0]])

    def resized(self, factor: float) -> "Intrinsics":
        """Of the image resized by ``factor`` (pixel centres kept: (u + 0.5) * f - 0.5)."""
        return Intrinsics(int(round(self.width * factor)), int(round(self.height * factor)), self.fx_px * factor,
                          self.fy_px * factor, (self.cx_px + 0.5) * factor - 0.5, (self.cy_px + 0.5) * factor - 0.5)

    def grid(self, step: int) -> "Intrinsics":
        """Of the image block-averaged by ``step`` (cell centres)."""
        return Intrinsics(self.width // step, self.height // step, self.fx_px / step, self.fy_px / step,
                          (self.cx_px + 0.5) / step - 0.5, (self.cy_px + 0.5) / step - 0.5)

    def perturbed(self, fx_scale: float = 1.0, fy_scale: float = 1.0, dcx_px: float = 0.0,
                  dcy_px: float = 0.0) -> "Intrinsics":
        """The same image with the focal lengths scaled and the principal point moved (a
        calibration error)."""
        return Intrinsics(self.width, self.height, self.fx_px * fx_scale, self.fy_px * fy_scale,
                          self.cx_px + dcx_px, self.cy_px + dcy_px, self.model, self.coeffs)

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Normalised ray coordinates x_n (1 x W) and y_n (H x 1): r = (x_n, y_n, 1)."""
        xs = ((np.arange(self.width, dtype=np.float32) - self.cx_px) / self.fx_px)[None, :]
        ys = ((np.arange(self.height, dtype=np.float32) - self.cy_px) / self.fy_px)[:, None]
        return xs, ys


def quat_from_R(R: np.ndarray) -> list[float]:
    """Rotation matrix -> unit quaternion [x, y, z, w] with w >= 0."""
    m = R
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    return [float(v) for v in q]
