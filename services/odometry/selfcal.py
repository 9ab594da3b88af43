"""Online self-calibration of the colour camera's intrinsics (fx, fy, cx, cy) from the flow's
keyframe pairs (option ``[odometry].self_calibrate``).

Why: a principal point off by ``dcx`` makes the 3-D points from depth a sheared copy of the scene
and a focal length off by a fraction makes rotations and translations disagree; chained over a
walk, that is the largest single source of the heading's random walk in the simulator's ablation
(services/odometry/README.md). Pure forward motion cannot reveal it (the sheared motion is still
rigid), but the head turns and nods all the time, and a rotated sheared cloud no longer projects
where the tracks are. Each keyframe pair measures that.

How, per pair (the keyframe and the frame that ends it, the longest baseline of the keyframe):
the residuals the flow's refinement minimises (reprojection of each keyframe point, in pixels,
and the depth measured now at its track) are taken as a function of the pose (6) and the four
intrinsics; each point's keyframe depth error is marginalised out as in
``flow.refine_with_depth`` (a rank-one covariance). Gauss-Newton normal equations in the 10
parameters, the pose eliminated by its Schur complement, give a Gaussian on the intrinsics. The
pairs' Gaussians are summed with a forgetting factor (the calibration may drift with
temperature; an old pair's linearisation goes stale) on top of a prior: the calibration the
camera reports, trusted to ``PRIOR_SIGMA_FRAC``. The estimate is moved only within
``MAX_OFFSET_FRAC`` of the reported values (a factory calibration is not wrong by more).

The information of one pair is divided by ``INFO_DEFLATION``: the residuals of one pair are not
independent (the depth camera's noise is correlated over a few pixels, a track's flow error is
shared by its neighbours), so the normal equations overstate what a pair knows.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from services.odometry import pose as se3
from services.odometry.flow import PIXEL_SIGMA_PX, backproject, project, whiten_rank_one
from wayguide.geometry import Intrinsics

log = logging.getLogger(__name__)

#: Sigma of the reported calibration, as a fraction of the focal length (fx, fy) and of the focal
#: length for the principal point (cx, cy): a factory calibration of a RealSense is good to about
#: 0.5 % (Intel's self-calibration white paper gives <1 % focal error after calibration).
PRIOR_SIGMA_FRAC = 0.01
#: The estimate stays within this fraction (of the focal length) of the reported values.
MAX_OFFSET_FRAC = 0.02
#: Each pair's information is divided by this (correlated residuals, see the module text).
INFO_DEFLATION = 5.0
#: Forgetting per pair: the sum is a memory of ~1 / (1 - FORGET) pairs (~11 frames each: 300 pairs
#: are ~2 minutes of walking).
FORGET = 1.0 - 1.0 / 300.0
#: Central-difference steps of the numerical Jacobian: pose (rad / m) and intrinsics (px).
STEP_POSE = 1e-6
STEP_K_PX = 1e-3
#: ... and of a point's keyframe depth (m, at least; relative beyond 1 m).
STEP_DEPTH_M = 1e-4
#: Added to the pose block before it is eliminated: keeps the solve defined for a degenerate
#: pair (information ~1e3-1e6 per unit of pose), far below what any real pair holds.
POSE_DAMPING = 1e-9
#: Pairs with fewer points than this are not used.
MIN_POINTS = 40
#: Residuals beyond this many sigmas (after the pose fit) are outliers and left out.
OUTLIER_SIGMAS = 3.0


def _residuals(xi: np.ndarray, k: np.ndarray, T0: np.ndarray, uv_kf: np.ndarray, z_kf: np.ndarray,
               p_now: np.ndarray, z_now: np.ndarray, sig_now: np.ndarray) -> np.ndarray:
    """Per point [du, dv, dz] (px, px, sigmas of the new depth) for the pose exp(xi) T0 and the
    intrinsics k = (fx, fy, cx, cy); n x 3."""
    intr = Intrinsics(0, 0, *(float(v) for v in k))
    T = se3.exp_se3(xi) @ T0
    X = backproject(uv_kf, z_kf, intr) @ T[:3, :3].T + T[:3, 3]
    r = np.empty((len(X), 3))
    r[:, :2] = (project(X, intr) - p_now) / PIXEL_SIGMA_PX
    r[:, 2] = np.where(z_now > 0, (X[:, 2] - z_now) / sig_now, 0.0)
    return r


class IntrinsicsCalibrator:
    """Sum of the keyframe pairs' Gaussians on (fx, fy, cx, cy); :meth:`intrinsics` is the estimate."""

    def __init__(self, reported: Intrinsics):
        self.reported = reported
        self.k0 = np.array([reported.fx_px, reported.fy_px, reported.cx_px, reported.cy_px], float)
        f = 0.5 * (reported.fx_px + reported.fy_px)
        self.prior_info = np.eye(4) / (PRIOR_SIGMA_FRAC * f) ** 2
        self.max_offset_px = MAX_OFFSET_FRAC * f
        self.info = np.zeros((4, 4))  # summed information of the pairs
        self.eta = np.zeros(4)  # summed information times the pairs' estimates
        self.k = self.k0.copy()
        self.pairs = 0

    def intrinsics(self) -> Intrinsics:
        fx, fy, cx, cy = (float(v) for v in self.k)
        r = self.reported
        return Intrinsics(r.width, r.height, fx, fy, cx, cy, r.model, r.coeffs)

    def offset_px(self) -> np.ndarray:
        """The estimate minus the reported calibration (fx, fy, cx, cy) in px."""
        return self.k - self.k0

    def add_pair(self, T_cur_kf: np.ndarray, uv_kf: np.ndarray, z_kf: np.ndarray, sig_kf: np.ndarray,
                 p_now: np.ndarray, z_now: np.ndarray, sig_now: np.ndarray) -> bool:
        """One keyframe pair (the points' keyframe pixels and depths, their noise, their tracks
        now and the depth measured there, 0 = none; the pose solved with the current
        intrinsics). Returns whether it was used."""
        n = len(uv_kf)
        if n < MIN_POINTS:
            return False
        k = self.k
        args = (T_cur_kf, uv_kf, z_kf, p_now, z_now, np.where(z_now > 0, sig_now, 1.0))
        r0 = _residuals(np.zeros(6), k, *args)
        # Jacobians: 6 pose + 4 intrinsics + the keyframe depth of each point (its own column)
        J = np.empty((n, 3, 10))
        for i in range(6):
            d = np.zeros(6)
            d[i] = STEP_POSE
            J[:, :, i] = (_residuals(d, k, *args) - _residuals(-d, k, *args)) / (2 * STEP_POSE)
        for i in range(4):
            d = np.zeros(4)
            d[i] = STEP_K_PX
            J[:, :, 6 + i] = (_residuals(np.zeros(6), k + d, *args) - _residuals(np.zeros(6), k - d, *args)) / (2 * STEP_K_PX)
        dz = np.maximum(STEP_DEPTH_M, STEP_DEPTH_M * z_kf)
        a = (_residuals(np.zeros(6), k, T_cur_kf, uv_kf, z_kf + dz, *args[3:])
             - _residuals(np.zeros(6), k, T_cur_kf, uv_kf, z_kf - dz, *args[3:])) / (2 * dz)[:, None]
        a *= sig_kf[:, None]
        # whiten each point's residuals with its keyframe depth error marginalised (I + a a^T)
        r_w, J_w = whiten_rank_one(r0, J, a)
        has_z = z_now > 0
        r_w[~has_z, 2] = 0.0
        J_w[~has_z, 2, :] = 0.0
        keep = np.all(np.abs(r_w) < OUTLIER_SIGMAS, axis=1)
        if keep.sum() < MIN_POINTS:
            return False
        r_w, J_w = r_w[keep].reshape(-1), J_w[keep].reshape(-1, 10)
        H = J_w.T @ J_w
        g = J_w.T @ r_w
        Hpp, Hpk, Hkk = H[:6, :6], H[:6, 6:], H[6:, 6:]
        try:  # one solve for both right-hand sides (the pose-intrinsics block and the gradient)
            sol = np.linalg.solve(Hpp + POSE_DAMPING * np.eye(6), np.column_stack([Hpk, g[:6]]))
        except np.linalg.LinAlgError:
            return False
        Hpp_inv_Hpk, Hpp_inv_gp = sol[:, :4], sol[:, 4]
        H_red = (Hkk - Hpk.T @ Hpp_inv_Hpk) / INFO_DEFLATION
        g_red = (g[6:] - Hpk.T @ Hpp_inv_gp) / INFO_DEFLATION
        if not (np.all(np.isfinite(H_red)) and np.all(np.isfinite(g_red))):
            return False
        # this pair's Gaussian: information H_red about k, centred at k - H_red^-1 g_red
        self.info = FORGET * self.info + H_red
        self.eta = FORGET * self.eta + (H_red @ k - g_red)
        A = self.prior_info + self.info
        b = self.prior_info @ self.k0 + self.eta
        k_new = np.linalg.solve(A, b)
        off = np.clip(k_new - self.k0, -self.max_offset_px, self.max_offset_px)
        self.k = self.k0 + off
        self.pairs += 1
        if self.pairs % 50 == 0:
            log.debug("self-calibration after %d pairs: offset fx %+.2f fy %+.2f cx %+.2f cy %+.2f px "
                      "(sigma %.2f %.2f %.2f %.2f)", self.pairs, *off, *self.sigma_px())
        return True

    def sigma_px(self) -> np.ndarray:
        """1-sigma of the estimate (fx, fy, cx, cy) in px: the prior and the pairs' information."""
        return np.sqrt(np.diag(np.linalg.inv(self.prior_info + self.info)))

    def summary(self) -> dict:
        return {"pairs": self.pairs, "offset_px": [round(float(v), 3) for v in self.offset_px()],
                "sigma_px": [round(float(v), 3) for v in self.sigma_px()]}


__all__ = ["IntrinsicsCalibrator"]
