"""Attitude from the IMU: gyro integration, tilt from the accelerometer, a complementary filter.

Frames: the IMU samples are in the camera optical frame (x right, y down, z forward); at rest the
accelerometer reads the specific force, about (0, -9.81, 0) for a level camera, so the measured
vector points *up*. The world frame is gravity aligned with y down and, at start, the camera's
forward direction as z (zero yaw): ``R_w_c`` maps camera vectors into it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from services.odometry.pose import exp_so3

GRAVITY_MPS2 = 9.81
#: The accelerometer is trusted for tilt only while |a| is within this of g (not during a jolt).
ACCEL_TRUST_MPS2 = 1.5
#: "Still" for learning the gyro bias: the raw rate under this (a factory-calibrated bias is
#: ~0.005 rad/s) while the accelerometer is steady; a head held still slowly turns back and forth
#: around zero, so what is learnt then averages out.
STILL_GYRO_RADPS = 0.03
#: Standing: the accelerometer magnitude varies less than this (RMS, m/s^2) over the window
#: (walking: ~1-3 m/s^2; a standing person swaying: a few hundredths).
STANDING_ACCEL_STD_MPS2 = 0.25
#: A gyro sample further apart than this from the previous one is a gap: not integrated across.
MAX_GYRO_GAP_S = 0.1


def tilt_from_accel(accel: Sequence[float]) -> np.ndarray:
    """R_w_c with zero yaw whose world y axis is along gravity, from one accelerometer reading."""
    a = np.asarray(accel, float)
    n = np.linalg.norm(a)
    if n < 1e-6:
        return np.eye(3)
    down_c = -a / n  # gravity direction in the camera frame
    # Build R_w_c: world y = down. Choose world z as camera z projected onto the horizontal plane.
    z_c = np.array([0.0, 0.0, 1.0])
    fwd = z_c - down_c * float(down_c @ z_c)
    if np.linalg.norm(fwd) < 1e-6:  # looking straight down/up: use camera x for the yaw reference
        fwd = np.cross(np.array([1.0, 0.0, 0.0]), down_c)
    fwd /= np.linalg.norm(fwd)
    right = np.cross(down_c, fwd)
    # Rows are the world axes expressed in camera coordinates: R_w_c = [x_w; y_w; z_w] (as rows).
    return np.vstack([right, down_c, fwd])


def integrate_gyro(samples: Iterable[tuple[int, Sequence[float]]], t0_ns: int | None = None,
                   t1_ns: int | None = None, bias: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """R_prev_cur from gyro samples (stamp_ns, rad/s), each held constant until the next one.

    ``t0_ns``/``t1_ns`` bound the interval (the previous and current frame stamps) where known.
    """
    b = np.asarray(bias, float)
    pts = [(int(s), np.asarray(g, float) - b) for s, g in samples if g is not None]
    R = np.eye(3)
    if not pts:
        return R
    pts.sort(key=lambda p: p[0])
    start = t0_ns if t0_ns is not None else pts[0][0]
    for i, (s, g) in enumerate(pts):
        t_a = max(s, start) if i > 0 else start
        t_b = pts[i + 1][0] if i + 1 < len(pts) else (t1_ns if t1_ns is not None else s)
        dt = (t_b - t_a) * 1e-9
        if dt <= 0 or dt > MAX_GYRO_GAP_S:
            continue
        R = R @ exp_so3(g * dt)
    return R


@dataclass
class ImuState:
    R_w_c: np.ndarray
    still: bool
    gyro_rate_radps: float
    samples: int


class AttitudeFilter:
    """Complementary filter: gyro for fast rotation, accelerometer to pull roll/pitch back.

    ``gain`` is the fraction of the tilt error corrected per second (yaw is never touched by the
    accelerometer). A gyro bias is learnt while the device is still.
    """

    def __init__(self, gain_per_s: float = 0.5, still_gyro_radps: float = STILL_GYRO_RADPS, still_accel_mps2: float = 0.1,
                 bias_rate: float = 0.02):
        self.gain_per_s = gain_per_s
        self.still_gyro_radps = still_gyro_radps
        self.still_accel_mps2 = still_accel_mps2
        self.bias_rate = bias_rate
        self.R_w_c: np.ndarray | None = None
        self.bias = np.zeros(3)
        self.last_ns: int | None = None
        self.last_gyro: np.ndarray | None = None
        self.still = False
        self.rate = 0.0
        self.count = 0

    def update(self, samples: Iterable[tuple[int, Sequence[float] | None, Sequence[float] | None]]) -> np.ndarray:
        """Feed (stamp_ns, accel or None, gyro or None) in time order; returns R_prev_cur of the batch."""
        R_batch = np.eye(3)
        for stamp, acc, gyr in samples:
            stamp = int(stamp)
            self.count += 1
            if self.R_w_c is None:
                if acc is None:
                    continue
                self.R_w_c = tilt_from_accel(acc)
                self.last_ns = stamp
                self.last_gyro = None if gyr is None else np.asarray(gyr, float)
                continue
            if gyr is not None:
                g = np.asarray(gyr, float)
                if self.last_ns is not None and self.last_gyro is not None:
                    dt = (stamp - self.last_ns) * 1e-9
                    if 0 < dt <= MAX_GYRO_GAP_S:
                        dR = exp_so3((self.last_gyro - self.bias) * dt)
                        self.R_w_c = self.R_w_c @ dR
                        R_batch = R_batch @ dR
                self.last_gyro = g
                self.last_ns = stamp
                self.rate = float(np.linalg.norm(g - self.bias))
            if acc is not None:
                self._correct_tilt(np.asarray(acc, float), gyr)
        if self.R_w_c is not None:
            u, _, vt = np.linalg.svd(self.R_w_c)  # keep it a rotation
            self.R_w_c = u @ vt
        return R_batch

    def _correct_tilt(self, a: np.ndarray, gyr) -> None:
        n = float(np.linalg.norm(a))
        if abs(n - GRAVITY_MPS2) > ACCEL_TRUST_MPS2:
            return
        down_meas_w = self.R_w_c @ (-a / n)
        target = np.array([0.0, 1.0, 0.0])
        axis = np.cross(down_meas_w, target)
        s = float(np.linalg.norm(axis))
        if s < 1e-9:
            return
        angle = math.atan2(s, float(down_meas_w @ target))
        # samples arrive at ~200-400 Hz; scale the per-second gain per sample with the nominal rate
        step = min(1.0, self.gain_per_s / NOMINAL_IMU_HZ)
        self.R_w_c = exp_so3(axis / s * angle * step) @ self.R_w_c
        raw_rate = float(np.linalg.norm(gyr)) if gyr is not None else self.rate
        still = abs(n - GRAVITY_MPS2) < self.still_accel_mps2 and raw_rate < self.still_gyro_radps
        self.still = still
        if still and gyr is not None:
            self.bias = (1 - self.bias_rate * BIAS_RATE_SCALE) * self.bias + self.bias_rate * BIAS_RATE_SCALE * np.asarray(gyr, float)

    def state(self) -> ImuState | None:
        if self.R_w_c is None:
            return None
        return ImuState(self.R_w_c.copy(), self.still, self.rate, self.count)


#: Bias learning per still sample is slow (0.02 * 0.1: a time constant of ~2.5 s at 200 Hz).
BIAS_RATE_SCALE = 0.1
#: The nominal IMU sample rate the per-sample tilt gain is derived from (D455 gyro 200 or 400 Hz).
NOMINAL_IMU_HZ = 200.0


def tilt_error_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle between the gravity directions (world y) seen by two attitudes."""
    ya, yb = R_a.T[:, 1], R_b.T[:, 1]
    return math.degrees(math.acos(max(-1.0, min(1.0, float(ya @ yb)))))


def align_tilt(R_w_c: np.ndarray, R_imu_w_c: np.ndarray, fraction: float) -> np.ndarray:
    """Move ``R_w_c``'s roll/pitch a ``fraction`` of the way to the IMU's, keeping its yaw."""
    down_c = R_imu_w_c.T @ np.array([0.0, 1.0, 0.0])  # gravity in camera per the IMU
    down_w = R_w_c @ down_c  # ... seen through the visual attitude
    target = np.array([0.0, 1.0, 0.0])
    axis = np.cross(down_w, target)
    s = float(np.linalg.norm(axis))
    if s < 1e-12:
        return R_w_c
    angle = math.atan2(s, float(down_w @ target))
    return exp_so3(axis / s * angle * fraction) @ R_w_c


def rotation_toward(v_from: np.ndarray, v_to: np.ndarray, fraction: float = 1.0) -> np.ndarray:
    """The rotation turning direction ``v_from`` a ``fraction`` of the way onto ``v_to`` (shortest arc)."""
    a = np.asarray(v_from, float) / max(float(np.linalg.norm(v_from)), 1e-12)
    b = np.asarray(v_to, float) / max(float(np.linalg.norm(v_to)), 1e-12)
    axis = np.cross(a, b)
    s = float(np.linalg.norm(axis))
    if s < 1e-12:
        return np.eye(3)
    angle = math.atan2(s, float(a @ b))
    return exp_so3(axis / s * angle * fraction)


class StandingDetector:
    """Is the wearer standing (not walking)? Walking shakes the head by +-2-3 m/s^2 at the step
    rate; standing leaves the specific force within a few tenths of g's magnitude. The head may
    still turn (that is not walking)."""

    def __init__(self, window_s: float = 0.5, max_accel_std_mps2: float = STANDING_ACCEL_STD_MPS2):
        self.window_ns = int(window_s * 1e9)
        self.max_std = max_accel_std_mps2
        self.samples: list[tuple[int, float]] = []

    def update(self, samples) -> bool:
        for stamp, acc, _ in samples:
            if acc is not None:
                self.samples.append((int(stamp), float(np.linalg.norm(acc))))
        if not self.samples:
            return False
        newest = self.samples[-1][0]
        self.samples = [s for s in self.samples if s[0] >= newest - self.window_ns]
        if self.samples[-1][0] - self.samples[0][0] < 0.8 * self.window_ns:
            return False
        return float(np.std([m for _, m in self.samples])) < self.max_std


class GravityAligner:
    """Keeps the visual world level: the mean specific force, minus the mean linear acceleration
    of the visual trajectory, is gravity; the world is turned a little every frame so that it is
    vertical.

    The accelerometer alone cannot tell tilt from acceleration (starting to walk tilts it by
    several degrees, the gait by more); the visual trajectory knows the acceleration, so the
    difference of the two averages is gravity without that bias. Both averages are exponential
    over ``window_s``; the correction moves with time constant ``correct_s``.
    """

    def __init__(self, window_s: float = 2.0, correct_s: float = 1.0):
        self.window_s = window_s
        self.correct_s = correct_s
        self.f_w: np.ndarray | None = None  # mean specific force, world frame
        self.a_w = np.zeros(3)  # mean linear acceleration of the visual trajectory, world frame
        self.prev_p: np.ndarray | None = None
        self.prev_v: np.ndarray | None = None

    def reset_motion(self) -> None:
        self.prev_p, self.prev_v = None, None

    def update(self, R_w_c: np.ndarray, p_w: np.ndarray | None, accel_c: list, dt_s: float) -> np.ndarray:
        """Feed this frame; returns the world correction rotation (apply as ``Rc @ T_w_c``)."""
        if not accel_c or dt_s <= 0:
            return np.eye(3)
        f = R_w_c @ np.mean(np.asarray(accel_c, float), axis=0)
        a = np.zeros(3)
        if p_w is not None and self.prev_p is not None:
            v = (p_w - self.prev_p) / dt_s
            if self.prev_v is not None:
                a = (v - self.prev_v) / dt_s
            self.prev_v = v
        else:
            self.prev_v = None
        self.prev_p = None if p_w is None else np.asarray(p_w, float).copy()
        alpha = 1.0 - math.exp(-dt_s / self.window_s)
        if self.f_w is None:
            self.f_w = f
        else:
            self.f_w = (1 - alpha) * self.f_w + alpha * f
            self.a_w = (1 - alpha) * self.a_w + alpha * a
        up = self.f_w - self.a_w  # specific force = a - g: its mean without a is "up" (world -y)
        Rc = rotation_toward(up, np.array([0.0, -1.0, 0.0]), 1.0 - math.exp(-dt_s / self.correct_s))
        self.f_w = Rc @ self.f_w
        self.a_w = Rc @ self.a_w
        if self.prev_p is not None:
            self.prev_p = Rc @ self.prev_p
        if self.prev_v is not None:
            self.prev_v = Rc @ self.prev_v
        return Rc


__all__ = ["GravityAligner", "StandingDetector", "rotation_toward", "AttitudeFilter", "integrate_gyro", "tilt_from_accel",
           "align_tilt", "tilt_error_deg"]
