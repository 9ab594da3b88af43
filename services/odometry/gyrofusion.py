"""Gyro + visual rotation: an online gyro-bias Kalman filter and a gyro check of the visual rotation.

The gyro's bias is not only learnt while the device is still (``AttitudeFilter``): every frame in
which the visual method measured the rotation since the previous frame, the difference between
that rotation and the gyro's (bias-corrected) one is a measurement of the bias error:

    r = Log(R_gyro(b)^T R_visual) ~= -(b_true - b) dt + n_visual + n_gyro

A 3-state Kalman filter (bias random walk as process noise) turns these into a bias estimate that
follows the slow wander of the bias while walking, with no stop needed. Its innovation test is
the check of the visual rotation: a visual step whose rotation is further than ``GATE_SIGMA``
from the bias-corrected gyro's (a dynamic body or a bad match fooled the PnP for one frame) is
replaced by the gyro's, so one bad frame no longer turns the whole rest of the walk. A consistent
visual rotation is kept as it is: mixing in the gyro frame by frame was measured to be worse
(the bias error is the same from frame to frame, the visual noise is not, so a per-frame weight
that trusts the gyro lets its bias error pile up; see the README).

Noise values are the D455's IMU (Bosch BMI055) datasheet's with margin, not fitted to data.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from services.odometry.pose import exp_so3, log_so3

log = logging.getLogger(__name__)

#: BMI055 gyro noise density 0.014 deg/s/sqrt(Hz) -> angle random walk in rad/sqrt(s).
GYRO_ARW_RAD_SQRT_S = math.radians(0.014)
#: Bias random walk (rad/s/sqrt(s)): the BMI055's bias drifts by ~0.01 deg/s over minutes
#: (datasheet bias stability plus temperature); we allow 10x that as margin so the filter keeps
#: following the bias instead of freezing on an old value.
GYRO_BIAS_WALK_RADPS_SQRT_S = 2e-4
#: Turn-on bias after factory calibration (BMI055: +-0.1 deg/s typical ~ 0.002 rad/s; 0.005 is
#: a generous 1-sigma) -- the initial uncertainty of the filter.
GYRO_BIAS_INITIAL_SIGMA_RADPS = 0.005
#: A visual rotation whose innovation is beyond this many sigmas per axis (squared Mahalanobis
#: distance over 3 * GATE_SIGMA^2, a loose gate: only clear failures are replaced) is an outlier.
GATE_SIGMA = 5.0
#: Error of the gyro's rotation in proportion to the rotation itself (1-sigma): BMI055
#: sensitivity tolerance and cross-axis sensitivity (~1% each) plus the IMU-to-camera mounting
#: error nobody calibrated (0.5 deg ~ 0.9%). A fast head turn makes the two disagree for this
#: reason alone: without it the check would throw away good visual rotations during turns.
GYRO_RELATIVE_SIGMA = 0.02
#: Floor of the visual per-frame rotation noise (rad): sub-pixel tracking never beats ~0.02 px
#: systematic error over a 640 px wide image.
VISUAL_SIGMA_FLOOR_RAD = 5e-5


def visual_rotation_sigma_rad(inliers: int, fx_px: float, pixel_sigma_px: float = 1.0) -> float:
    """Per-frame rotation noise of a PnP step: pixel noise over the focal length, averaged over
    the inliers; sqrt(2) because a step is the difference of two keyframe-relative poses."""
    n = max(int(inliers), 1)
    return max(VISUAL_SIGMA_FLOOR_RAD, math.sqrt(2.0) * pixel_sigma_px / (fx_px * math.sqrt(n)))


class GyroBiasFusion:
    """Keeps a gyro-bias estimate (camera frame, rad/s) and checks per-frame visual rotations."""

    def __init__(self, arw: float = GYRO_ARW_RAD_SQRT_S, bias_walk: float = GYRO_BIAS_WALK_RADPS_SQRT_S,
                 initial_sigma: float = GYRO_BIAS_INITIAL_SIGMA_RADPS, gate_sigma: float = GATE_SIGMA):
        self.arw = arw
        self.bias_walk = bias_walk
        self.gate_sigma = gate_sigma
        self.bias = np.zeros(3)  # total bias estimate
        self.P = np.eye(3) * initial_sigma**2
        self.initialised = False
        self.updates = 0
        self.rejected = 0

    def start(self, bias0: np.ndarray) -> None:
        """Seed the estimate (e.g. with what the attitude filter learnt while still)."""
        self.bias = np.asarray(bias0, float).copy()
        self.initialised = True

    def corrected(self, R_gyro: np.ndarray, bias_used: np.ndarray, dt_s: float) -> np.ndarray:
        """The gyro's step re-integrated with our bias instead of ``bias_used`` (constant-rate approx.)."""
        if not self.initialised:
            self.start(bias_used)
        return R_gyro @ exp_so3(-(self.bias - np.asarray(bias_used, float)) * dt_s)

    def predict(self, dt_s: float) -> None:
        self.P = self.P + np.eye(3) * self.bias_walk**2 * dt_s

    def fuse(self, R_gyro_corr: np.ndarray, R_visual: np.ndarray | None, sigma_visual_rad: float,
             dt_s: float) -> tuple[np.ndarray, bool]:
        """One frame: returns (the rotation to use, whether the visual one passed the gyro check).

        ``R_gyro_corr`` must come from :meth:`corrected` this frame; call :meth:`predict` first.
        """
        if R_visual is None:
            return R_gyro_corr, False
        r = log_so3(R_gyro_corr.T @ R_visual)
        var_v = sigma_visual_rad**2
        var_g = self.arw**2 * dt_s + (GYRO_RELATIVE_SIGMA * float(np.linalg.norm(log_so3(R_gyro_corr))))**2
        # the innovation: H = -dt I on the bias error
        S = self.P * dt_s**2 + np.eye(3) * (var_v + var_g)
        m2 = float(r @ np.linalg.solve(S, r))
        if m2 > self.gate_sigma**2 * 3:
            self.rejected += 1
            log.debug("gyro fusion: visual rotation %.3f deg off the gyro's (%.1f sigma): not used",
                      math.degrees(float(np.linalg.norm(r))), math.sqrt(m2 / 3))
            return R_gyro_corr, False
        # bias update
        H = -dt_s * np.eye(3)
        K = self.P @ H.T @ np.linalg.inv(S)
        self.bias = self.bias + K @ r
        self.P = (np.eye(3) - K @ H) @ self.P
        self.P = 0.5 * (self.P + self.P.T)
        self.updates += 1
        return R_visual, True

    def bias_sigma_radps(self) -> float:
        return float(math.sqrt(max(np.trace(self.P) / 3.0, 0.0)))


__all__ = ["GyroBiasFusion", "visual_rotation_sigma_rad"]
