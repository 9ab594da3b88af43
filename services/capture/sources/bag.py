"""Playback of RealSense recordings (``.bag`` rosbag1 and ``.db3`` rosbag2) through pyrealsense2.

Per the measured quirks (docs: shared notes/dependencies.md), the pipeline drops frame 0 with real
time off and stalls in callback mode, and carries one motion sample per frameset, so the sensors
are read directly: ``load_device(path)``, every sensor opened on one ``rs.frame_queue``, playback
with real time off (as fast as read) and paced here on the frame stamps when ``realtime``; the sensors
are started while the playback is paused, else the first frames of the later sensors are lost.
A drain thread copies frames out of librealsense at once and pauses the playback while the
consumer is behind (a small or full frame_queue stalls the playback). Depth is aligned to colour
with :func:`align_depth_to_color` (the frames come one by one, not as a frameset).
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from pathlib import Path

import numpy as np

from services.capture.sources.align import align_depth_to_color
from services.capture.sources.base import Frame, FrameError, Intrinsics, Pacer, Source, StampMapper
from services.capture.sources.imu import ImuPairer
from services.capture.sources.rs_common import (color_to_bgr, depth_to_array, extrinsics_rt, import_rs,
                                                imu_rotation, intrinsics_of)
from wayguide.errors import DeviceError

log = logging.getLogger(__name__)

#: librealsense frame queue: large, because a full queue stalls the playback thread.
RS_QUEUE_FRAMES = 1024
#: Pause the playback when this many video frames wait in Python, resume below RESUME_FRAMES.
PAUSE_FRAMES = 12
RESUME_FRAMES = 4
#: Drain poll period; also how often the end of the playback is checked.
POLL_S = 0.02
#: The playback is over when it says stopped and nothing arrived for this long.
END_GRACE_S = 0.3
#: In real time, a frame later than this is skipped (as a camera would drop it) rather than
#: published ever later; the IMU samples go with the next frame. Three frames at 30 Hz.
MAX_LATE_S = 0.1
#: Pair a colour frame with a depth frame at most this far apart in time (more is "no depth").
MAX_PAIR_DT_MS = 100.0


#: _read_one's answer for a frame skipped as late (distinct from None, the end of the stream).
_SKIPPED = object()


class BagSource(Source):
    name = "bag"
    reopenable = False

    def __init__(self, path: str | Path, realtime: bool = True, loop: bool = False,
                 stop: threading.Event | None = None, speed: float = 1.0):
        self.path = Path(path)
        self.realtime = realtime
        self.loop = loop
        self.stop = stop or threading.Event()
        self.pacer = Pacer(realtime, self.stop, speed)
        self.stamps = StampMapper()
        self.rs = None
        self._device = None
        self._playback = None
        self._sensors: list = []
        self._queue = None
        self._items: collections.deque = collections.deque()
        self._cond = threading.Condition()
        self._video_waiting = 0
        self._paused = False
        self._drain_thread: threading.Thread | None = None
        self._drain_stop = threading.Event()
        self._ended = False
        self._seq = 0
        self._pending_color: tuple[float, np.ndarray] | None = None
        self._last_depth: tuple[float, np.ndarray] | None = None
        self.intrinsics: dict[str, Intrinsics] = {}
        self.depth_intr: Intrinsics | None = None
        self.depth_units_m: float | None = None
        self.depth_to_color: tuple[np.ndarray, np.ndarray] | None = None
        self.has_color = self.has_depth = self.has_imu = False
        self.pairer = ImuPairer()
        self.loops = 0
        self.drain_errors = 0
        self.late_skipped = 0

    # -- open / close ---------------------------------------------------------------------------
    def open(self) -> None:
        rs = self.rs = import_rs()
        if not self.path.is_file():
            raise DeviceError(f"bag source: expected an existing .bag or .db3 file, got {str(self.path)!r}")
        try:
            self._device = rs.context().load_device(str(self.path))
        except RuntimeError as exc:
            raise DeviceError(f"bag source: cannot open {self.path} ({exc})") from None
        self._playback = self._device.as_playback()
        self._playback.set_real_time(False)
        self._sensors = list(self._device.query_sensors())
        profiles = {}
        for s in self._sensors:
            for p in s.get_stream_profiles():
                profiles.setdefault(p.stream_type(), p)
        self.has_color = rs.stream.color in profiles
        self.has_depth = rs.stream.depth in profiles
        self.has_imu = rs.stream.accel in profiles and rs.stream.gyro in profiles
        if not (self.has_color or self.has_depth):
            raise DeviceError(f"bag source: {self.path} has neither a colour nor a depth stream")
        if self.has_color:
            self.intrinsics["front"] = intrinsics_of(profiles[rs.stream.color])
        if self.has_depth:
            self.depth_intr = intrinsics_of(profiles[rs.stream.depth])
            self.depth_units_m = self._depth_units(rs)
            if not self.has_color:
                self.intrinsics["front"] = self.depth_intr
            else:
                self.depth_to_color = extrinsics_rt(profiles[rs.stream.depth], profiles[rs.stream.color])
                if self.depth_to_color is None:
                    log.warning("bag %s: no depth->colour extrinsics; depth is assumed already aligned", self.path)
        if self.has_imu:
            rot, how = imu_rotation(profiles, rs)
            self.pairer = ImuPairer(rot)
            log.info("bag %s: IMU rotation into the camera frame from %s", self.path.name, how)
        elif self.loops == 0:
            missing = [n for n, st in (("accel", rs.stream.accel), ("gyro", rs.stream.gyro)) if st not in profiles]
            log.warning("bag %s has no %s stream: publishing frames without camera/front/imu "
                        "(services that need the IMU will report it missing and degrade)",
                        self.path.name, " or ".join(missing))
        self._queue = rs.frame_queue(RS_QUEUE_FRAMES, True)
        self._ended = False
        self._drain_stop.clear()
        for s in self._sensors:
            s.open(s.get_stream_profiles())
        # The playback starts reading with the first sensor started, and drops what a sensor not yet
        # started would get (frame 0 of the colour, the first motion samples: measured); so all
        # sensors are started while paused.
        self._playback.pause()
        for s in self._sensors:
            s.start(self._queue)
        self._playback.resume()
        self._drain_thread = threading.Thread(target=self._drain, name="bag-drain", daemon=True)
        self._drain_thread.start()
        log.info("bag %s: streams %s, duration %s, %s", self.path.name,
                 sorted(str(k).split(".")[-1] for k in profiles), self._playback.get_duration(),
                 "real time" if self.realtime else "as fast as read")

    def _depth_units(self, rs) -> float:
        for s in self._sensors:
            if s.is_depth_sensor():
                return float(s.as_depth_sensor().get_depth_scale())
        return 0.001  # z16 default of every RealSense (1 mm)

    def close(self) -> None:
        self._drain_stop.set()
        if self._drain_thread is not None:
            self._drain_thread.join(timeout=2.0)
            self._drain_thread = None
        for s in self._sensors:
            for op in (s.stop, s.close):
                try:
                    op()
                except RuntimeError as exc:  # already stopped
                    log.debug("bag sensor %s: %s", op.__name__, exc)
        self._sensors = []
        self._playback = self._device = self._queue = None
        with self._cond:
            self._items.clear()
            self._video_waiting = 0
            self._paused = False

    # -- drain thread: librealsense -> Python ---------------------------------------------------
    def _convert(self, f):
        rs = self.rs
        st = f.profile.stream_type()
        ts = f.get_timestamp()
        if st == rs.stream.color:
            return ("color", ts, color_to_bgr(rs, f))
        if st == rs.stream.depth:
            return ("depth", ts, depth_to_array(f))
        if st in (rs.stream.accel, rs.stream.gyro):
            m = f.as_motion_frame().get_motion_data()
            return ("accel" if st == rs.stream.accel else "gyro", ts, (m.x, m.y, m.z))
        return None

    def _drain(self) -> None:
        rs = self.rs
        idle_since = None
        while not self._drain_stop.is_set():
            ok, f = self._queue.try_wait_for_frame(int(POLL_S * 1000))
            if ok:
                idle_since = None
                try:
                    item = self._convert(f)
                except FrameError as exc:
                    item = ("error", 0.0, str(exc))
                except Exception as exc:  # a librealsense read failure is one bad frame, reported
                    self.drain_errors += 1
                    item = ("error", 0.0, f"{type(exc).__name__}: {exc}")
                del f
                if item is None:
                    continue
                with self._cond:
                    self._items.append(item)
                    if item[0] in ("color", "depth"):
                        self._video_waiting += 1
                        if self._video_waiting > PAUSE_FRAMES and not self._paused:
                            self._playback.pause()
                            self._paused = True
                    self._cond.notify_all()
                continue
            if self._paused:
                continue
            status = self._playback.current_status()
            if status == rs.playback_status.stopped:
                idle_since = idle_since or time.monotonic()
                if time.monotonic() - idle_since > END_GRACE_S:
                    with self._cond:
                        self._ended = True
                        self._cond.notify_all()
                    return

    def _pop(self):
        with self._cond:
            while not self._items and not self._ended and not self.stop.is_set():
                self._cond.wait(0.1)
            if not self._items:
                return None
            item = self._items.popleft()
            if item[0] in ("color", "depth"):
                self._video_waiting -= 1
                if self._paused and self._video_waiting < RESUME_FRAMES:
                    self._playback.resume()
                    self._paused = False
            return item

    # -- read -----------------------------------------------------------------------------------
    def read(self) -> Frame | None:
        while not self.stop.is_set():
            frame = self._read_one()
            if frame is not _SKIPPED:
                return frame
        return None

    def _read_one(self):
        primary = "color" if self.has_color else "depth"
        while not self.stop.is_set():
            item = self._pop()
            if item is None:
                if self._pending_color is not None:
                    return self._flush()
                if self.loop and not self.stop.is_set():
                    self.loops += 1
                    log.info("bag %s: end, looping (%d)", self.path.name, self.loops)
                    self.close()
                    self.stamps.reset()
                    self.pacer.reset()
                    self.open()
                    continue
                return None
            kind, ts, data = item
            if kind == "error":
                raise FrameError(data)
            if kind == "accel":
                self.pairer.add_accel(self.stamps(ts), data)
            elif kind == "gyro":
                self.pairer.add_gyro(self.stamps(ts), data)
            elif kind == "depth":
                self._last_depth = (ts, data)
                if primary == "depth":
                    return self._made(ts, None, data)
                if self._pending_color is not None:
                    cts, color = self._pending_color
                    self._pending_color = None
                    return self._made(cts, color, data)
            elif kind == "color":
                if not self.has_depth:
                    return self._made(ts, data, None)
                if self._last_depth is not None and abs(self._last_depth[0] - ts) <= MAX_PAIR_DT_MS:
                    return self._made(ts, data, self._last_depth[1])
                if self._pending_color is not None:  # the previous colour never got a depth
                    pts, pcolor = self._pending_color
                    self._pending_color = (ts, data)
                    return self._made(pts, pcolor, self._nearest_depth(pts))
                self._pending_color = (ts, data)
        return None

    def _nearest_depth(self, ts: float):
        if self._last_depth is not None and abs(self._last_depth[0] - ts) <= MAX_PAIR_DT_MS * 3:
            return self._last_depth[1]
        return None

    def _flush(self):
        ts, color = self._pending_color
        self._pending_color = None
        return self._made(ts, color, self._nearest_depth(ts))

    def _made(self, ts_ms, color, depth):
        frame = self._make(ts_ms, color, depth)
        return _SKIPPED if frame is None else frame

    def stats(self) -> dict[str, int]:
        return {"late_skipped": self.late_skipped, "drain_errors": self.drain_errors, **self.pairer.stats()}

    def _make(self, ts_ms: float, color: np.ndarray | None, depth: np.ndarray | None) -> Frame | None:
        stamp_ns = self.stamps(ts_ms)
        if self.pacer.wait(stamp_ns) > MAX_LATE_S:
            self.late_skipped += 1
            self._seq += 1  # the gap in seq tells consumers a frame was dropped
            if self.late_skipped == 1 or self.late_skipped % 100 == 0:
                log.warning("bag %s: behind real time, skipped %d late frame(s) (use --no-realtime for every frame)",
                            self.path.name, self.late_skipped)
            return None
        aligned = None
        if depth is not None:
            if color is not None and self.depth_to_color is not None:
                rot, tr = self.depth_to_color
                aligned = align_depth_to_color(depth, self.depth_intr, self.intrinsics["front"], rot, tr,
                                               self.depth_units_m)
            else:
                aligned = depth
        frame = Frame(self._seq, stamp_ns, color, aligned, self.depth_units_m if depth is not None else None,
                      dict(self.intrinsics), self.pairer.take() if self.has_imu else None)
        self._seq += 1
        return frame
