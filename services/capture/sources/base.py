"""What every capture source yields, and the machinery they share (reopen with backoff, pacing).

A source is opened, then ``read()`` is called in a loop: it returns a :class:`Frame`, ``None`` at
the end of the stream, or raises :class:`FrameError` for one bad frame (the caller drops and counts
it and reads on) or :class:`~wayguide.errors.DeviceError` when the device is gone (the
:class:`Reopener` closes and reopens it with backoff).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from wayguide.errors import DeviceError
from wayguide.geometry import Intrinsics

log = logging.getLogger(__name__)

#: Reopen backoff: first retry after this, doubling up to the configured maximum.
FIRST_BACKOFF_S = 0.5


class FrameError(DeviceError):
    """One frame could not be read or is malformed; the stream itself goes on."""


#: One IMU sample in the camera optical frame: (stamp_ns, (ax, ay, az) m/s^2, (gx, gy, gz) rad/s).
ImuSample = tuple[int, tuple[float, float, float], tuple[float, float, float]]


@dataclass
class Frame:
    """One front frame with everything captured since the previous one.

    ``imu`` is ``None`` when the source has no IMU stream at all, ``[]`` when it has one but no
    sample arrived since the last frame. ``depth`` is aligned to ``color_bgr`` (same pixels).
    """

    seq: int
    stamp_ns: int
    color_bgr: np.ndarray | None
    depth: np.ndarray | None = None
    depth_units_m: float | None = None
    intrinsics: dict[str, Intrinsics] = field(default_factory=dict)
    imu: list[ImuSample] | None = None
    side: dict[str, np.ndarray] = field(default_factory=dict)
    truth: dict | None = None


def check_frame(frame: Frame, expected: Intrinsics | None) -> None:
    """Raise FrameError when a frame's images do not have the expected shape/dtype."""
    if frame.color_bgr is not None:
        c = frame.color_bgr
        if c.ndim != 3 or c.shape[2] != 3 or c.dtype != np.uint8:
            raise FrameError(f"colour frame {frame.seq}: expected HxWx3 uint8, got {c.shape} {c.dtype}")
        if expected is not None and c.shape[:2] != (expected.height, expected.width):
            raise FrameError(f"colour frame {frame.seq}: expected {expected.width}x{expected.height}, "
                             f"got {c.shape[1]}x{c.shape[0]}")
    if frame.depth is not None:
        d = frame.depth
        if d.ndim != 2 or d.dtype != np.uint16:
            raise FrameError(f"depth frame {frame.seq}: expected HxW uint16, got {d.shape} {d.dtype}")
        if frame.color_bgr is not None and d.shape != frame.color_bgr.shape[:2]:
            raise FrameError(f"depth frame {frame.seq}: expected {frame.color_bgr.shape[:2]} (aligned to colour), "
                             f"got {d.shape}")
        if frame.depth_units_m is None or not 0 < frame.depth_units_m < 1:
            raise FrameError(f"depth frame {frame.seq}: expected depth units in (0, 1) m, got {frame.depth_units_m}")
    for name, img in frame.side.items():
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise FrameError(f"{name} frame {frame.seq}: expected HxWx3 uint8, got {img.shape} {img.dtype}")


class Source:
    """Base of the front sources."""

    name = "source"
    #: Cameras whose images come inside Frame.side (the simulator's); others come from webcams.
    side_cameras: tuple[str, ...] = ()
    #: True when the stream has an IMU; known after open().
    has_imu = False
    #: A device worth reopening when lost; a file that fails to open fails for good.
    reopenable = True

    def open(self) -> None:
        """Open the device or file (DeviceError when it cannot)."""

    def read(self) -> Frame | None:
        raise NotImplementedError

    def close(self) -> None:
        """Stop the device; never raises."""


class Pacer:
    """Sleeps so that frames go out at their recorded pace (``realtime``) or as fast as possible."""

    def __init__(self, realtime: bool, stop: threading.Event | None = None, speed: float = 1.0):
        self.realtime = realtime and speed > 0
        self.speed = speed if speed > 0 else 1.0
        self.stop = stop or threading.Event()
        self._t0_wall: float | None = None
        self._t0_stamp: int | None = None

    def reset(self) -> None:
        self._t0_wall = self._t0_stamp = None

    def wait(self, stamp_ns: int) -> float:
        """Sleep until the frame is due; returns how late it is (s, 0 when on time)."""
        if not self.realtime:
            return 0.0
        now = time.monotonic()
        if self._t0_wall is None or self._t0_stamp is None or stamp_ns < self._t0_stamp:
            self._t0_wall, self._t0_stamp = now, stamp_ns
            return 0.0
        delay = self._t0_wall + (stamp_ns - self._t0_stamp) / 1e9 / self.speed - now
        if delay > 0:
            self.stop.wait(delay)
            return 0.0
        return -delay


class StampMapper:
    """Device timestamps (ms since the device started) -> wall-clock ns, one offset per stream run.

    Frames and IMU samples of one device share the clock, so one offset keeps them consistent.
    """

    def __init__(self) -> None:
        self._offset_ns: int | None = None

    def reset(self) -> None:
        self._offset_ns = None

    def __call__(self, device_ms: float) -> int:
        device_ns = int(round(device_ms * 1e6))
        if self._offset_ns is None:
            self._offset_ns = time.time_ns() - device_ns
        return max(0, device_ns + self._offset_ns)


class Reopener:
    """Wraps a source whose device may disconnect: reopen with backoff, report the state."""

    def __init__(self, source: Source, max_backoff_s: float, stop: threading.Event,
                 on_state: Callable[[str, str], None] | None = None):
        self.source = source
        self.max_backoff_s = max_backoff_s
        self.stop = stop
        self.on_state = on_state or (lambda state, detail: None)
        self.reopens = 0
        self.is_open = False

    @property
    def name(self) -> str:
        return self.source.name

    def open(self) -> bool:
        backoff = FIRST_BACKOFF_S
        while not self.stop.is_set():
            try:
                self.source.open()
                self.is_open = True
                self.on_state("ok", f"{self.source.name} open")
                return True
            except FrameError:
                raise
            except DeviceError as exc:
                if not getattr(self.source, "reopenable", True):
                    raise
                log.error("%s: cannot open (%s); retrying in %.1f s", self.source.name, exc, backoff)
                self.on_state("error", f"{self.source.name}: {exc}; retrying")
                self.stop.wait(backoff)
                backoff = min(backoff * 2, self.max_backoff_s)
        return False

    def read(self) -> Frame | None:
        """A frame, None at the end of the stream; FrameError passes through; reopen on DeviceError."""
        while not self.stop.is_set():
            if not self.is_open and not self.open():
                return None
            try:
                return self.source.read()
            except FrameError:
                raise
            except DeviceError as exc:
                if not getattr(self.source, "reopenable", True):
                    raise
                log.error("%s: device lost (%s); reopening", self.source.name, exc)
                self.on_state("error", f"{self.source.name} lost: {exc}; reopening")
                self.source.close()
                self.is_open = False
                self.reopens += 1
        return None

    def close(self) -> None:
        self.source.close()
        self.is_open = False
