"""Live Intel RealSense D455 (pyrealsense2): colour + depth 640x480 @ 30 Hz aligned with ``rs.align``,
accelerometer + gyroscope read from the motion sensor directly and batched per frame.

Colour/depth go through an ``rs.pipeline`` (framesets, hardware-synchronised); the motion sensor
is opened on its own ``rs.frame_queue`` (the pipeline hands over one motion sample per frameset and
drops the rest). Motion data are rotated from the IMU frame into the colour optical frame with the
device extrinsics. A disconnect surfaces as DeviceError and the Reopener reopens with backoff;
a motion sensor that fails to start is logged and the camera goes on without the IMU (colour and
depth are what obstacle detection needs).

``playback_file`` runs the same pipeline code on a recording (how it is tested without a camera);
motion then comes from the framesets.
"""

from __future__ import annotations

import logging
import threading

from services.capture.sources.base import Frame, FrameError, Intrinsics, Source
from services.capture.sources.imu import ImuPairer
from services.capture.sources.rs_common import color_to_bgr, depth_to_array, imu_rotation, import_rs, intrinsics_of
from wayguide.errors import DeviceError

log = logging.getLogger(__name__)

#: A frameset not arriving within this long means the camera is gone (30 Hz: 33 ms per frame).
FRAME_TIMEOUT_MS = 2000
#: Playback (``playback_file``): a wait that times out while the playback has not stopped is a
#: slow machine, not the end of the recording (CI, loaded: the first frameset took over 1 s);
#: waited for up to this long in all before it is an error.
PLAYBACK_STALL_S = 30.0
#: Motion queue: 400 Hz gyro + 250 Hz accel for a second of consumer stall.
MOTION_QUEUE = 1024
#: D455 motion rates, preferred first (accel 63/250 Hz, gyro 200/400 Hz).
ACCEL_HZ = (250, 200, 100, 63)
GYRO_HZ = (200, 400)


class RealSenseSource(Source):
    name = "realsense"

    def __init__(self, width: int = 640, height: int = 480, fps: int = 30, serial: str = "",
                 imu: bool = True, playback_file: str = "", stop: threading.Event | None = None):
        self.width, self.height, self.fps = width, height, fps
        self.serial = serial
        self.want_imu = imu
        self.playback_file = playback_file
        self.stop = stop or threading.Event()
        self.rs = None
        self._pipe = None
        self._align = None
        self._motion_sensor = None
        self._motion_queue = None
        self.pairer = ImuPairer()
        self.intrinsics: dict[str, Intrinsics] = {}
        self.depth_units_m = 0.001
        self.has_imu = False
        self._seq = 0
        self._imu_from_frameset = False

    def open(self) -> None:
        rs = self.rs = import_rs()
        cfg = rs.config()
        if self.playback_file:
            cfg.enable_device_from_file(self.playback_file, repeat_playback=False)
        else:
            devices = rs.context().query_devices()
            if len(devices) == 0:
                raise DeviceError("realsense: no RealSense camera connected")
            if self.serial:
                cfg.enable_device(self.serial)
            cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.bgr8, self.fps)
            cfg.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        self._pipe = rs.pipeline()
        try:
            profile = self._pipe.start(cfg)
        except RuntimeError as exc:
            self._pipe = None
            raise DeviceError(f"realsense: cannot start colour+depth {self.width}x{self.height}@{self.fps} ({exc})") from None
        # the pipeline runs from here: a failure setting it up must stop it (a running pipeline
        # holds the camera, and every reopen would then find it busy)
        try:
            self._set_up(rs, profile)
        except DeviceError:
            self.close()
            raise
        except RuntimeError as exc:  # what librealsense raises for a device failure
            self.close()
            raise DeviceError(f"realsense: colour+depth started but setting it up failed ({exc})") from None

    def _set_up(self, rs, profile) -> None:
        """Streams, intrinsics, depth units and the IMU of a started pipeline."""
        device = profile.get_device()
        self._align = rs.align(rs.stream.color)
        streams = {s.stream_type(): s for s in profile.get_streams()}
        color = streams.get(rs.stream.color)
        if color is None or rs.stream.depth not in streams:
            raise DeviceError(f"realsense: expected colour and depth streams, got {sorted(map(str, streams))}")
        self.intrinsics = {"front": intrinsics_of(color)}
        depth_sensor = device.first_depth_sensor()
        self.depth_units_m = float(depth_sensor.get_depth_scale())
        self.has_imu = False
        if self.want_imu and not self.playback_file:
            self._open_motion(rs, device, color)
        elif self.playback_file:
            self._imu_from_frameset = rs.stream.accel in streams and rs.stream.gyro in streams
            self.has_imu = self._imu_from_frameset
            if self.has_imu:
                rot, _ = imu_rotation(streams, rs)
                self.pairer = ImuPairer(rot)
        if not self.has_imu:
            log.warning("realsense: no IMU stream: publishing frames without camera/front/imu")
        log.info("realsense: %s open, %dx%d@%d, depth units %.5f m, IMU %s",
                 device.get_info(rs.camera_info.name), self.width, self.height, self.fps,
                 self.depth_units_m, "on" if self.has_imu else "off")

    def _open_motion(self, rs, device, color_profile) -> None:
        """Start the motion sensor; one that fails leaves no IMU, and colour and depth go on."""
        try:
            self._start_motion(rs, device, color_profile)
        except RuntimeError as exc:  # what librealsense raises (e.g. a motion module failure)
            log.error("realsense: the motion sensor failed to start (%s): going on without the IMU", exc)
            self._close_motion()
            self.has_imu = False
            self.pairer = ImuPairer()

    def _start_motion(self, rs, device, color_profile) -> None:
        sensors = [s for s in device.query_sensors() if s.is_motion_sensor()]
        if not sensors:
            log.warning("realsense: this camera has no motion sensor (a D455 has one)")
            return
        sensor = sensors[0]
        chosen = {}
        for st, rates in ((rs.stream.accel, ACCEL_HZ), (rs.stream.gyro, GYRO_HZ)):
            candidates = [p for p in sensor.get_stream_profiles() if p.stream_type() == st]
            for hz in rates:
                match = [p for p in candidates if p.fps() == hz]
                if match:
                    chosen[st] = match[0]
                    break
            else:
                if candidates:
                    chosen[st] = candidates[0]
        if len(chosen) != 2:
            log.warning("realsense: motion sensor lacks accel or gyro profiles")
            return
        rot, how = imu_rotation({**chosen, rs.stream.color: color_profile}, rs)
        self.pairer = ImuPairer(rot)
        self._motion_queue = rs.frame_queue(MOTION_QUEUE, True)
        self._motion_sensor = sensor  # before open/start: a failure in either is closed by _close_motion
        sensor.open(list(chosen.values()))
        sensor.start(self._motion_queue)
        self.has_imu = True
        log.info("realsense: accel %d Hz, gyro %d Hz, rotation from %s", chosen[rs.stream.accel].fps(),
                 chosen[rs.stream.gyro].fps(), how)

    def stats(self) -> dict[str, int]:
        """Counters for the heartbeat (gyro samples dropped for want of accel, since the last open)."""
        return self.pairer.stats()

    def _add_motion(self, f) -> None:
        rs = self.rs
        m = f.as_motion_frame().get_motion_data()
        stamp_ns = int(f.get_timestamp() * 1e6)
        if f.profile.stream_type() == rs.stream.accel:
            self.pairer.add_accel(stamp_ns, (m.x, m.y, m.z))
        else:
            self.pairer.add_gyro(stamp_ns, (m.x, m.y, m.z))

    def _playback_stopped(self) -> bool:
        try:
            playback = self._pipe.get_active_profile().get_device().as_playback()
            return playback.current_status() == self.rs.playback_status.stopped
        except RuntimeError as exc:  # the pipeline has already let the device go: it ended
            log.debug("realsense: playback status unavailable (%s): taken as ended", exc)
            return True

    def read(self) -> Frame | None:
        if self._pipe is None:
            raise DeviceError("realsense: not open")
        waited_s = 0.0
        while True:
            try:
                ok, frames = self._pipe.try_wait_for_frames(FRAME_TIMEOUT_MS)
            except RuntimeError as exc:
                raise DeviceError(f"realsense: read failed ({exc})") from None
            if ok:
                break
            if not self.playback_file:
                raise DeviceError(f"realsense: no frame for {FRAME_TIMEOUT_MS} ms (disconnected?)")
            if self._playback_stopped():
                return None  # end of the recording
            if self.stop.is_set():
                return None  # asked to stop while waiting: no frame, no error
            waited_s += FRAME_TIMEOUT_MS / 1000.0
            if waited_s >= PLAYBACK_STALL_S:
                raise DeviceError(f"realsense: playback of {self.playback_file} gave no frame for {waited_s:.0f} s "
                                  "and has not stopped")
            log.info("realsense: playback slow to give a frame (%.0f s), still waiting", waited_s)
        if self._motion_queue is not None:
            while True:
                got, mf = self._motion_queue.try_wait_for_frame(0)
                if not got:
                    break
                self._add_motion(mf)
        if self._imu_from_frameset:
            for f in frames:
                if f.is_motion_frame():
                    self._add_motion(f)
        try:
            aligned = self._align.process(frames)
            color = aligned.get_color_frame()
            depth = aligned.get_depth_frame()
        except RuntimeError as exc:
            raise FrameError(f"realsense: align failed ({exc})") from None
        if not color or not depth:
            raise FrameError("realsense: frameset without colour or depth")
        bgr = color_to_bgr(self.rs, color)
        d = depth_to_array(depth)
        # Global-time stamps are host ms; ns for the bus (IMU samples share the clock).
        frame = Frame(self._seq, int(color.get_timestamp() * 1e6), bgr, d, self.depth_units_m,
                      dict(self.intrinsics), self.pairer.take() if self.has_imu else None)
        self._seq += 1
        return frame

    def _close_motion(self) -> None:
        """Stop and close the motion sensor only (one never started or opened raises: logged)."""
        if self._motion_sensor is not None:
            for op in (self._motion_sensor.stop, self._motion_sensor.close):
                try:
                    op()
                except RuntimeError as exc:
                    log.debug("realsense motion %s: %s", op.__name__, exc)
        self._motion_sensor = None
        self._motion_queue = None

    def close(self) -> None:
        self._close_motion()
        if self._pipe is not None:
            try:
                self._pipe.stop()
            except RuntimeError as exc:
                log.debug("realsense stop: %s", exc)
            self._pipe = None
