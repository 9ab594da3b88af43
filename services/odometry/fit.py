"""Method 3 (paper VII): fit the new frame onto the old one by zoom (forward) and shift (yaw/pitch).

The paper resizes/crops the new frame over every zoom and shift and keeps the least difference,
after rotating the new frame by the IMU's roll; that brute force is far too slow. Here the same
model is fitted by Gauss-Newton, coarse to fine on small images:

* the old frame's pixels with depth are warped by the motion (forward ``d`` metres, yaw and pitch,
  roll fixed to the gyro's): the zoom of each pixel is ``d / Z`` from its depth, which is what makes
  the fit metric (no hand calibration factor), and the shift is ``f * angle``;
* a brightness offset is fitted too (auto exposure);
* the pixels that still differ after the best fit are the dynamic objects (the mask).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from services.odometry import pose as se3
from services.odometry.config import OdometryConfig
from services.odometry.inputs import Intrinsics

log = logging.getLogger(__name__)

#: Pixels used per level: the strongest gradients among those with depth (enough for 4 unknowns).
MAX_FIT_PIXELS = 3000
#: Pixels with a gradient under this (grey levels per pixel) carry no alignment information.
MIN_GRADIENT = 4.0
#: Huber threshold in grey levels.
HUBER_GRAY = 10.0
#: A fit needs this many textured pixels with depth, else it says "no texture" (darkness, blank wall).
MIN_FIT_PIXELS = 150
#: Residual below which a pixel counts as explained by the fit (for the confidence).
GOOD_RESIDUAL_GRAY = 12.0


@dataclass
class FitResult:
    ok: bool
    T_prev_cur: np.ndarray | None
    forward_m: float
    yaw_rad: float
    pitch_rad: float
    confidence: float
    reason: str
    mask: np.ndarray | None = None  # uint8, 255 = does not fit (dynamic), full resolution


def _rot(pitch: float, yaw: float, roll: float) -> np.ndarray:
    return se3.exp_so3([pitch, yaw, roll])


class FrameFit:
    def __init__(self, intr: Intrinsics, cfg: OdometryConfig | None = None):
        self.intr = intr
        self.cfg = cfg or OdometryConfig()
        self.scale0 = self.cfg.fit_width_px / float(intr.width)
        self.prev: list[tuple[np.ndarray, np.ndarray]] | None = None  # per level (gray float32, depth)
        self.levels = [intr.resized(self.scale0 / (2 ** k)) for k in range(self.cfg.fit_levels)]

    def reset(self) -> None:
        self.prev = None

    def _pyramid(self, gray: np.ndarray, depth_m: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        out = []
        for k, li in enumerate(self.levels):
            size = (li.width, li.height)
            g = cv2.resize(gray, size, interpolation=cv2.INTER_AREA).astype(np.float32)
            d = cv2.resize(depth_m, size, interpolation=cv2.INTER_NEAREST)
            out.append((g, d))
        return out

    def remember(self, gray: np.ndarray, depth_m: np.ndarray) -> None:
        """Keep this frame as the reference without fitting (the automatic choice skips the fit)."""
        if gray.ndim == 3:
            gray = cv2.cvtColor(gray, cv2.COLOR_BGR2GRAY)
        self.prev = self._pyramid(gray, depth_m)

    def step(self, gray: np.ndarray, depth_m: np.ndarray, roll_rad: float = 0.0,
             prior_pitch_yaw: tuple[float, float] = (0.0, 0.0), want_mask: bool = False) -> FitResult:
        if gray.ndim == 3:
            gray = cv2.cvtColor(gray, cv2.COLOR_BGR2GRAY)
        pyr = self._pyramid(gray, depth_m)
        prev, self.prev = self.prev, pyr
        if prev is None:
            return FitResult(True, np.eye(4), 0.0, 0.0, 0.0, 0.0, "first frame")
        theta = np.array([0.0, prior_pitch_yaw[1], prior_pitch_yaw[0], 0.0])  # d, yaw, pitch, brightness
        used = 0
        for k in reversed(range(len(self.levels))):
            li = self.levels[k]
            g0, d0 = prev[k]
            g1, _ = pyr[k]
            res = self._solve(li, g0, d0, g1, theta, roll_rad)
            if res is None:
                return FitResult(False, None, 0.0, 0.0, 0.0, 0.0, "no texture with depth to fit (dark or blank)")
            theta, used, good_frac = res
        d, yaw, pitch = float(theta[0]), float(theta[1]), float(theta[2])
        R = _rot(pitch, yaw, roll_rad)
        T = se3.make(R, [0.0, 0.0, d])
        conf = float(min(1.0, used / (4 * MIN_FIT_PIXELS)) * good_frac)
        mask = self.dynamic_mask(prev[0], pyr[0], theta, roll_rad) if want_mask else None
        ok = conf >= self.cfg.fit_min_confidence
        return FitResult(ok, T, d, yaw, pitch, conf, "ok" if ok else f"poor fit (confidence {conf:.2f})", mask)

    def _points(self, li: Intrinsics, g0: np.ndarray, d0: np.ndarray):
        gx = cv2.Sobel(g0, cv2.CV_32F, 1, 0, ksize=3) / 8.0
        gy = cv2.Sobel(g0, cv2.CV_32F, 0, 1, ksize=3) / 8.0
        mag = np.hypot(gx, gy)
        valid = (d0 >= self.cfg.min_depth_m) & (d0 <= self.cfg.max_depth_m) & (mag > MIN_GRADIENT)
        valid[:2], valid[-2:], valid[:, :2], valid[:, -2:] = False, False, False, False
        idx = np.flatnonzero(valid)
        if len(idx) < MIN_FIT_PIXELS:
            return None
        if len(idx) > MAX_FIT_PIXELS:
            idx = idx[np.argpartition(-mag.ravel()[idx], MAX_FIT_PIXELS)[:MAX_FIT_PIXELS]]
        v, u = np.divmod(idx, g0.shape[1])
        return u.astype(np.float64), v.astype(np.float64), d0.ravel()[idx].astype(np.float64), \
            gx.ravel()[idx].astype(np.float64), gy.ravel()[idx].astype(np.float64), g0.ravel()[idx].astype(np.float64)

    @staticmethod
    def _warp(li: Intrinsics, u, v, z, theta, roll):
        x, y = (u - li.cx_px) / li.fx_px, (v - li.cy_px) / li.fy_px
        X = np.column_stack([x * z, y * z, z])
        R = _rot(theta[2], theta[1], roll)
        Xc = (X - np.array([0.0, 0.0, theta[0]])) @ R  # R^T (X - t), row form
        zc = np.maximum(Xc[:, 2], 1e-3)
        return li.fx_px * Xc[:, 0] / zc + li.cx_px, li.fy_px * Xc[:, 1] / zc + li.cy_px

    def _solve(self, li, g0, d0, g1, theta, roll):
        pts = self._points(li, g0, d0)
        if pts is None:
            return None
        u, v, z, gx, gy, i0 = pts
        x, y = (u - li.cx_px) / li.fx_px, (v - li.cy_px) / li.fy_px
        # constant (inverse-compositional style) Jacobian of the warp at small motion
        du_dd, dv_dd = (u - li.cx_px) / z, (v - li.cy_px) / z
        du_dyaw, dv_dyaw = -li.fx_px * (1 + x * x), -li.fy_px * x * y
        du_dpitch, dv_dpitch = li.fx_px * x * y, li.fy_px * (1 + y * y)
        J = np.column_stack([gx * du_dd + gy * dv_dd, gx * du_dyaw + gy * dv_dyaw, gx * du_dpitch + gy * dv_dpitch,
                             np.ones_like(u)])
        theta = theta.copy()
        h, w = g1.shape
        r = np.zeros_like(u)
        inside = np.ones_like(u, bool)
        for _ in range(self.cfg.fit_iterations):
            uw, vw = self._warp(li, u, v, z, theta, roll)
            inside = (uw >= 0) & (uw <= w - 1) & (vw >= 0) & (vw <= h - 1)
            i1 = cv2.remap(g1, uw.astype(np.float32).reshape(-1, 1), vw.astype(np.float32).reshape(-1, 1),
                           cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).ravel().astype(np.float64)
            r = i1 + theta[3] - i0
            a = np.abs(r)
            wgt = np.where(a <= HUBER_GRAY, 1.0, HUBER_GRAY / np.maximum(a, 1e-9)) * inside
            H = J.T @ (J * wgt[:, None])
            g = J.T @ (wgt * r)
            try:
                dth = -np.linalg.solve(H + 1e-6 * np.eye(4), g)
            except np.linalg.LinAlgError:
                return None
            # forward-additive Gauss-Newton with the old image's gradient standing in for the new one's
            theta += dth
            if abs(dth[0]) < 1e-4 and abs(dth[1]) < 1e-5 and abs(dth[2]) < 1e-5:
                break
        good = float(np.mean((np.abs(r) < GOOD_RESIDUAL_GRAY) & inside))
        return theta, int(inside.sum()), good

    def dynamic_mask(self, prev0, cur0, theta, roll) -> np.ndarray:
        """255 where the old frame, warped by the fitted motion, still differs from the new one."""
        li = self.levels[0]
        g0, d0 = prev0
        g1, _ = cur0
        h, w = g0.shape
        v, u = np.mgrid[0:h, 0:w]
        z = d0.astype(np.float64)
        have = (z >= self.cfg.min_depth_m) & (z <= self.cfg.max_depth_m)
        zf = np.where(have, z, np.median(z[have]) if have.any() else 3.0)
        uw, vw = self._warp(li, u.ravel().astype(float), v.ravel().astype(float), zf.ravel(), theta, roll)
        i1 = cv2.remap(g1, uw.astype(np.float32).reshape(h, w), vw.astype(np.float32).reshape(h, w),
                       cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=-1)
        diff = np.abs(i1 + theta[3] - g0)
        bad = (diff > self.cfg.fit_residual_gray) & (i1 >= 0)
        bad = cv2.morphologyEx(bad.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        full = cv2.resize(bad * 255, (self.intr.width, self.intr.height), interpolation=cv2.INTER_NEAREST)
        return full.astype(np.uint8)


def roll_from_rotation(R_prev_cur: np.ndarray) -> float:
    """The roll (about the optical axis) part of a small rotation."""
    return float(se3.log_so3(R_prev_cur)[2])


def pitch_yaw_from_rotation(R_prev_cur: np.ndarray) -> tuple[float, float]:
    w = se3.log_so3(R_prev_cur)
    return float(w[0]), float(w[1])


__all__ = ["FrameFit", "FitResult", "roll_from_rotation", "pitch_yaw_from_rotation"]
