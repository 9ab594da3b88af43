"""IMU helpers (pure): pair accel and gyro streams into samples, rotate into the camera frame.

The D455's accelerometer and gyroscope run at different rates (accel 63/250 Hz, gyro 200/400 Hz),
so samples are made at the gyro stamps with the accelerometer linearly interpolated (held at the
ends, up to ACCEL_GAP_TOLERANCE_NS: a gyro sample further from every accel sample is dropped and
counted, never paired with a frozen gravity). The motion data are in the IMU frame; ``rotate``
applies the IMU->camera rotation from the device extrinsics so ImuBatch is in the camera optical
frame.
"""

from __future__ import annotations

import logging

import numpy as np

from services.capture.sources.base import ImuSample

log = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]

#: Keep this many accelerometer samples for interpolation across batch boundaries.
ACCEL_HISTORY = 4
#: Gyro samples newer than the newest accel wait for the next one (to interpolate, not hold); more
#: than this many waiting (~40 ms at 200 Hz) means the accelerometer stalled.
MAX_GYRO_WAITING = 8
#: A gyro sample is paired only with accel this close in time (3 periods of the slowest D455 accel
#: rate, 63 Hz: a late sample or two, not a stopped accelerometer); further, the held or
#: interpolated gravity would pull the attitude filter to a stale tilt (phantom obstacles).
ACCEL_GAP_TOLERANCE_NS = 50_000_000
#: Dropped gyro samples are logged at the first, then once per this many (400 Hz: every 2.5 s).
ACCEL_GAP_LOG_EVERY = 1000


def rs_rotation(extrinsics) -> np.ndarray:
    """3x3 rotation of a ``pyrealsense2.extrinsics`` (stored column-major) as a row-major array."""
    return np.asarray(extrinsics.rotation, np.float64).reshape(3, 3).T


class ImuPairer:
    """Collects accel and gyro samples; ``take()`` returns the paired samples so far."""

    def __init__(self, rotation: np.ndarray | None = None):
        self.rotation = np.eye(3) if rotation is None else np.asarray(rotation, np.float64).reshape(3, 3)
        self._accel: list[tuple[int, Vec3]] = []
        self._gyro: list[tuple[int, Vec3]] = []
        self.samples_in = 0
        #: Gyro samples dropped for want of an accel sample within ACCEL_GAP_TOLERANCE_NS.
        self.accel_gaps = 0

    def add_accel(self, stamp_ns: int, xyz: Vec3) -> None:
        self._accel.append((int(stamp_ns), tuple(float(v) for v in xyz)))
        self.samples_in += 1

    def add_gyro(self, stamp_ns: int, xyz: Vec3) -> None:
        self._gyro.append((int(stamp_ns), tuple(float(v) for v in xyz)))
        self.samples_in += 1

    def _accel_at(self, t: int, acc_t: np.ndarray, acc_v: np.ndarray) -> np.ndarray:
        if len(acc_t) == 1 or t <= acc_t[0]:
            return acc_v[0]
        if t >= acc_t[-1]:
            return acc_v[-1]
        return np.array([np.interp(t, acc_t, acc_v[:, i]) for i in range(3)])

    def stats(self) -> dict[str, int]:
        return {"accel_gaps": self.accel_gaps}

    def _drop_gyro(self, n: int) -> None:
        if n <= 0:
            return
        before, self.accel_gaps = self.accel_gaps, self.accel_gaps + n
        if before == 0 or before // ACCEL_GAP_LOG_EVERY != self.accel_gaps // ACCEL_GAP_LOG_EVERY:
            log.warning("IMU: %d gyro samples without an accel sample within %.0f ms dropped (%d so far)", n,
                        ACCEL_GAP_TOLERANCE_NS / 1e6, self.accel_gaps)

    def take(self) -> list[ImuSample]:
        """Samples at the gyro stamps whose accel is known; gyro samples wait for their first accel."""
        if not self._accel or not self._gyro:  # one stream is silent: keep only what may still pair
            self._accel = sorted(self._accel)[-ACCEL_HISTORY:]
            self._gyro.sort()
            self._drop_gyro(len(self._gyro) - MAX_GYRO_WAITING)
            self._gyro = self._gyro[-MAX_GYRO_WAITING:]
            return []
        self._accel.sort()
        self._gyro.sort()
        acc_t = np.array([a[0] for a in self._accel], np.float64)
        acc_v = np.array([a[1] for a in self._accel], np.float64)
        latest_accel = acc_t[-1]
        out: list[ImuSample] = []
        waiting = [(t, g) for t, g in self._gyro if t > latest_accel]
        if len(waiting) > MAX_GYRO_WAITING:  # the accelerometer stalled: hold its last value (within the tolerance)
            waiting = []
        ready = self._gyro[:len(self._gyro) - len(waiting)]
        gaps = 0
        for t, g in ready:
            if np.min(np.abs(acc_t - t)) > ACCEL_GAP_TOLERANCE_NS:
                gaps += 1
                continue
            a = self.rotation @ self._accel_at(t, acc_t, acc_v)
            gr = self.rotation @ np.asarray(g)
            out.append((t, tuple(float(v) for v in a), tuple(float(v) for v in gr)))
        self._drop_gyro(gaps)
        self._gyro = waiting
        self._accel = self._accel[-ACCEL_HISTORY:]
        return out
