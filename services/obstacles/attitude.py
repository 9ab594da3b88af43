"""Camera attitude (pitch, roll) from the IMU, with staleness.

Frames: camera optical frame (x right, y down, z forward). The accelerometer measures specific
force, so at rest it points *up*: a level camera reads about (0, -9.81, 0). ``up`` below is the
unit vector of world-up expressed in the camera frame.

Conventions (used everywhere in this service):
- pitch_deg > 0: the camera looks down (90 = straight at the floor);
- roll_deg > 0: the camera's right side is down (head tilted to the right).
``up = (-sin(roll) cos(pitch), -cos(roll) cos(pitch), -sin(pitch))``.

While walking the accelerometer also measures the head's own acceleration (1-3 m/s^2 of gait),
which tilts a naive gravity estimate by several degrees. A complementary filter integrates the
gyro for fast head motion and pulls towards the accelerometer over ``time_constant_s``, trusting
it less when its magnitude is far from g. The depth floor fit (floor.py) corrects what is left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Standard gravity, m/s^2.
GRAVITY_MPS2 = 9.80665
#: Accelerometer samples whose magnitude differs from g by more than this are mostly head
#: acceleration, not gravity: they are not used to correct the attitude.
ACCEL_GATE_MPS2 = 3.0
#: Samples with a larger time step than this (a gap in the stream) restart the filter.
MAX_DT_S = 0.5
#: Below this magnitude an accelerometer sample is garbage (free fall or a zeroed sample).
MIN_ACCEL_MPS2 = 2.0


def up_from_angles(pitch_deg: float, roll_deg: float) -> np.ndarray:
    p, r = math.radians(pitch_deg), math.radians(roll_deg)
    return np.array([-math.sin(r) * math.cos(p), -math.cos(r) * math.cos(p), -math.sin(p)])


def angles_from_up(up: np.ndarray) -> tuple[float, float]:
    """(pitch_deg, roll_deg) of a world-up vector in the camera frame."""
    u = np.asarray(up, dtype=float)
    u = u / np.linalg.norm(u)
    pitch = math.degrees(math.asin(float(np.clip(-u[2], -1.0, 1.0))))
    roll = math.degrees(math.atan2(-u[0], -u[1]))
    return pitch, roll


@dataclass
class Attitude:
    """What the IMU says at one instant."""

    up: np.ndarray | None  # world-up in the camera frame, unit; None = no IMU at all
    stale: bool
    age_s: float | None  # how old the newest sample is against the asked-for time

    @property
    def valid(self) -> bool:
        return self.up is not None and not self.stale

    def angles_deg(self) -> tuple[float | None, float | None]:
        if self.up is None:
            return None, None
        return angles_from_up(self.up)


class AttitudeEstimator:
    """Complementary filter over ImuBatch samples (stamps ns, accel m/s^2, gyro rad/s)."""

    def __init__(self, time_constant_s: float = 2.5, stale_after_s: float = 0.3,
                 imu_to_camera: np.ndarray | None = None) -> None:
        self.time_constant_s = time_constant_s
        self.stale_after_s = stale_after_s
        self.rotation = np.eye(3) if imu_to_camera is None else np.asarray(imu_to_camera, float).reshape(3, 3)
        self.up: np.ndarray | None = None
        self.last_stamp_ns: int | None = None
        self.samples = 0
        self.rejected = 0

    def reset(self) -> None:
        self.up = None
        self.last_stamp_ns = None

    def update(self, stamps_ns, accel_mps2, gyro_radps) -> None:
        acc = np.asarray(accel_mps2, dtype=float).reshape(-1, 3) @ self.rotation.T
        gyr = np.asarray(gyro_radps, dtype=float).reshape(-1, 3) @ self.rotation.T
        for stamp, a, w in zip(stamps_ns, acc, gyr):
            self._step(int(stamp), a, w)

    def _step(self, stamp_ns: int, accel: np.ndarray, gyro: np.ndarray) -> None:
        if not (np.all(np.isfinite(accel)) and np.all(np.isfinite(gyro))):
            self.rejected += 1
            return
        norm = float(np.linalg.norm(accel))
        if norm < MIN_ACCEL_MPS2:
            self.rejected += 1
            return
        if self.last_stamp_ns is not None and stamp_ns <= self.last_stamp_ns:
            self.rejected += 1  # out of order or duplicate
            return
        a_hat = accel / norm
        if self.up is None or self.last_stamp_ns is None or (stamp_ns - self.last_stamp_ns) * 1e-9 > MAX_DT_S:
            self.up = a_hat
            self.last_stamp_ns = stamp_ns
            self.samples += 1
            return
        dt = (stamp_ns - self.last_stamp_ns) * 1e-9
        # A world-fixed vector seen from a frame rotating at w: dv/dt = -w x v.
        up = self.up - np.cross(gyro, self.up) * dt
        if abs(norm - GRAVITY_MPS2) < ACCEL_GATE_MPS2:
            gain = min(1.0, dt / self.time_constant_s)
            up = up + gain * (a_hat - up)
        self.up = up / np.linalg.norm(up)
        self.last_stamp_ns = stamp_ns
        self.samples += 1

    def at(self, stamp_ns: int) -> Attitude:
        """The attitude for a frame taken at ``stamp_ns`` (stale if the IMU is too old)."""
        if self.up is None or self.last_stamp_ns is None:
            return Attitude(None, True, None)
        age_s = (stamp_ns - self.last_stamp_ns) * 1e-9
        stale = abs(age_s) > self.stale_after_s
        return Attitude(self.up.copy(), stale, age_s)
