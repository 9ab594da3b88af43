"""The capture service: sources -> bus.

``wayguide capture --source realsense|bag|webcam|sim|replay ...`` publishes front colour, depth
(aligned to colour), intrinsics (at start, then every ``info_period_s``) and IMU batches; side
cameras only while enabled by ``camera/control`` (they start disabled); ``camera/state`` per
camera; a heartbeat with counters; the liveliness token ``capture``. A corrupt frame is dropped,
counted and reported (log + ``camera/state.last_error``), never fatal; a malformed control message
is logged and counted. SIGTERM/SIGINT stop the devices and flush.

    wayguide capture --source realsense [--serial N] [--left 0 --right 2]     # the headset
    wayguide capture --source bag --file walk.db3 [--no-realtime] [--loop]    # RealSense recording
    wayguide capture --source sim --scenario crossing --seed 3 [--no-realtime]
    wayguide capture --source replay --file walk.mcap [--speed 2] [--loop]     # our MCAP, byte for byte
    wayguide capture --source webcam --file 0                                  # colour-only front

A file source ends the process at the end of the file (exit 0) unless ``--loop`` or ``--hold``;
a file that cannot be opened is one error line and exit 1; a live device is reopened with backoff.
A truncated or damaged recording is replayed up to the damage, then the heartbeat says "error"
(so a ``--hold`` on it fails the healthcheck) and the process ends with one error line and exit 1
(with ``--hold``: once stopped; a ``--loop`` stopped by a signal was stopped, not failed: exit 0).

:class:`CaptureService` holds the logic and is driven with a FakeBus in unit tests; :func:`main`
only parses flags and wires the real bus.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from schemas.images import color_msg, depth_msg
from schemas.messages import CameraControl, CameraInfo, CameraState, ImuBatch, SimTruth
from services.capture.config import CaptureConfig
from services.capture.sources.base import Frame, FrameError, Intrinsics, Reopener, Source, check_frame
from wayguide.errors import DeviceError, RecordingError, SchemaError
from wayguide.node import Heartbeat, Inbox, header

log = logging.getLogger(__name__)

SERVICE = "capture"
CAMERAS = ("front", "left", "right")
SIDES = ("left", "right")
#: The same frame ids as the simulator's recordings (services.capture.sim.cli).
FRAME_IDS = {"front": "front_color_optical", "left": "left_optical", "right": "right_optical"}
#: Control messages waiting for the capture loop (a burst larger than this is a bug upstream).
CONTROL_INBOX = 64
#: Log the first error of a kind, then one in this many (a broken camera must not flood the log).
ERROR_LOG_EVERY = 100
#: Identity: ImuBatch samples are published already rotated into the camera optical frame.
IDENTITY_3X3 = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
#: A source failing this many reads in a row is closed and reopened (a stuck device), and the
#: heartbeat says so until a good read (about 5 s of failures with the backoff below).
REOPEN_AFTER_FAILURES = 30
#: Wait after the n-th consecutive failure: n times this, at most MAX_FAILURE_WAIT_S (no busy loop).
FAILURE_BACKOFF_S = 0.01
MAX_FAILURE_WAIT_S = 0.5
#: Idle loop period while a side camera or a finished source waits.
IDLE_S = 0.05


@dataclass
class CameraStatus:
    enabled: bool
    source: str
    sent: int = 0
    dropped: int = 0
    last_error: str = ""
    intrinsics: Intrinsics | None = None
    depth_units_m: float | None = None
    info_due: float = 0.0
    seq: int = 0


def camera_info_msg(seq: int, stamp_ns: int, camera: str, k: Intrinsics, depth_units_m: float | None) -> CameraInfo:
    model = k.model if any(k.coeffs) else "none"
    return CameraInfo(header(seq, FRAME_IDS[camera], stamp_ns), camera, k.width, k.height, k.fx_px, k.fy_px,
                      k.cx_px, k.cy_px, model, list(k.coeffs) if any(k.coeffs) else [], depth_units_m,
                      list(IDENTITY_3X3))


def _plain(v):
    """Truth maps -> msgpack-friendly values (tuples -> lists, numpy scalars/arrays -> Python)."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if hasattr(v, "tolist"):
        return v.tolist()
    return v


class CaptureService:
    """Publishes frames of a source; owns the camera states and the side-camera switches."""

    def __init__(self, bus, cfg: CaptureConfig, stop: threading.Event | None = None, source_label: str = ""):
        self.bus = bus
        self.cfg = cfg
        self.stop = stop or threading.Event()
        self.compress = bool(getattr(bus, "compress_images", False))
        label = source_label or cfg.source
        self.cameras: dict[str, CameraStatus] = {
            "front": CameraStatus(True, label),
            "left": CameraStatus(False, ""),
            "right": CameraStatus(False, ""),
        }
        self.counters: dict[str, int] = {
            "frames_sent": 0, "frames_dropped": 0, "frames_corrupt": 0, "imu_batches": 0, "imu_samples": 0,
            "imu_corrupt": 0,
            "side_frames_sent": 0, "control_applied": 0, "control_rejected": 0, "control_malformed": 0,
            "device_errors": 0, "replayed": 0, "replay_skipped": 0,
        }
        self.side_available: dict[str, str] = {}  # camera -> source label
        self.side_webcams: dict[str, SideWebcam] = {}
        self._controls: Inbox[CameraControl] = Inbox(CONTROL_INBOX)
        self._lock = threading.RLock()
        self._state_due = 0.0
        self._state_seq = 0
        self._imu_missing_logged = False
        #: Bad front reads in a row that put the heartbeat in error (0: none); cleared by a good read.
        self._bad_reads = 0
        self._error_counts: dict[str, int] = {}
        self._replay_errors_seen = 0
        #: The source's own counters (late frames skipped...), merged into the heartbeat.
        self.source_stats: Callable[[], dict[str, int]] | None = None
        self.heartbeat = Heartbeat(bus, SERVICE, self.counter_snapshot)
        self._handles: list = []

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> "CaptureService":
        self._handles.append(self.bus.declare_alive(SERVICE))
        self._handles.append(self.bus.subscribe_raw(self.bus.key("camera/control"), self._on_control_raw))
        self.heartbeat.start()
        self.publish_states(force=True)
        return self

    def close(self) -> None:
        for cam in list(self.side_webcams.values()):
            cam.disable()
        self.heartbeat.stop()
        for h in self._handles:
            try:
                h.undeclare()
            except Exception as exc:  # the session may be closing already
                log.debug("undeclare: %s", exc)
        self._handles.clear()

    def counter_snapshot(self) -> dict[str, int]:
        with self._lock:
            out = dict(self.counters)
            for name, cam in self.cameras.items():
                out[f"{name}_sent"] = cam.sent
                out[f"{name}_dropped"] = cam.dropped
        if self.source_stats is not None:
            out.update({f"source_{k}": int(v) for k, v in self.source_stats().items()})
        return out

    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.counters[name] = self.counters.get(name, 0) + n

    def report_error(self, camera: str, kind: str, text: str, dropped: bool = True) -> None:
        """Log (rate-limited), count and show in camera/state."""
        with self._lock:
            n = self._error_counts.get(kind, 0) + 1
            self._error_counts[kind] = n
            cam = self.cameras[camera]
            cam.last_error = text
            if dropped:
                cam.dropped += 1
        if n == 1 or n % ERROR_LOG_EVERY == 0:
            log.error("%s camera: %s (%s #%d)", camera, text, kind, n)
        self.publish_states(force=True)

    # -- camera/control -------------------------------------------------------------------------
    def _on_control_raw(self, key: str, payload: bytes) -> None:
        try:
            msg = CameraControl.decode(payload)
        except SchemaError as exc:
            self.count("control_malformed")
            n = self.counters["control_malformed"]
            if n == 1 or n % ERROR_LOG_EVERY == 0:
                log.error("camera/control: dropped a malformed message (%d so far): %s", n, exc)
            return
        self._controls.put(msg)

    def side_enabled(self, camera: str) -> bool:
        return self.cameras[camera].enabled

    def apply_controls(self) -> None:
        for msg in self._controls.drain():
            self.apply_control(msg)

    def apply_control(self, msg: CameraControl) -> None:
        cam = msg.camera
        who = msg.requested_by or "?"
        if cam == "front":
            self.count("control_rejected")
            log.warning("camera/control from %s: the front camera is always on; ignored", who)
            return
        if msg.enable and cam not in self.side_available:
            self.count("control_rejected")
            self.report_error(cam, "no_camera", f"enable requested by {who} but no {cam} camera is configured",
                              dropped=False)
            return
        status = self.cameras[cam]
        if status.enabled == msg.enable:
            webcam = self.side_webcams.get(cam)
            if msg.enable and webcam is not None and not webcam.alive:
                log.warning("%s camera: enabled but its thread has ended (see the log); restarting it for %s",
                            cam, who)
                webcam.enable()
            self.count("control_applied")
            return
        if msg.enable:
            webcam = self.side_webcams.get(cam)
            if webcam is not None:
                webcam.enable()
            status.enabled = True
            status.info_due = 0.0  # intrinsics go out with the first frame
        else:
            webcam = self.side_webcams.get(cam)
            if webcam is not None:
                webcam.disable()
            status.enabled = False
        self.count("control_applied")
        log.info("%s camera %s by %s%s", cam, "enabled" if msg.enable else "disabled", who,
                 f" ({msg.reason})" if msg.reason else "")
        self.publish_states(force=True)

    # -- state, info ----------------------------------------------------------------------------
    def publish_states(self, force: bool = False) -> None:
        now = time.monotonic()
        with self._lock:
            if not force and now < self._state_due:
                return
            self._state_due = now + self.cfg.state_period_s
            msgs = []
            for name, cam in self.cameras.items():
                if name != "front" and name not in self.side_available and not cam.enabled and not cam.last_error:
                    continue
                msgs.append(CameraState(header(self._state_seq, FRAME_IDS[name]), name, cam.enabled,
                                        cam.source or self.side_available.get(name, ""), cam.sent, cam.dropped,
                                        cam.last_error))
            self._state_seq += 1
        for m in msgs:
            self.bus.publish("camera/state", m)

    def _maybe_info(self, camera: str, stamp_ns: int) -> None:
        cam = self.cameras[camera]
        now = time.monotonic()
        if cam.intrinsics is None or now < cam.info_due:
            return
        cam.info_due = now + self.cfg.info_period_s
        self.bus.publish(f"camera/{camera}/info",
                         camera_info_msg(cam.seq, stamp_ns, camera, cam.intrinsics, cam.depth_units_m))

    # -- frames ---------------------------------------------------------------------------------
    def publish_frame(self, frame: Frame) -> bool:
        """Publish one front frame (and the enabled sides in it). False if it was dropped."""
        front = self.cameras["front"]
        # the IMU samples first: they are good whatever the images are (a corrupt image must not
        # lose them), and a subscriber woken by this frame's images then finds the samples that
        # end at it already there (odometry pairs the gyro's rotation with the frame's interval)
        self._publish_imu(frame)
        try:
            check_frame(frame, frame.intrinsics.get("front"))
        except FrameError as exc:
            self.count("frames_corrupt")
            self.count("frames_dropped")
            self.report_error("front", "corrupt", str(exc))
            return False
        intr = frame.intrinsics.get("front")
        if intr is not None:
            if front.intrinsics != intr:
                front.info_due = 0.0
            front.intrinsics = intr
        front.depth_units_m = frame.depth_units_m
        front.seq = frame.seq
        stamp = frame.stamp_ns
        try:
            if frame.color_bgr is not None:
                self.bus.publish("camera/front/color",
                                 color_msg(header(frame.seq, FRAME_IDS["front"], stamp), frame.color_bgr, self.compress))
            if frame.depth is not None:
                self.bus.publish("camera/front/depth",
                                 depth_msg(header(frame.seq, FRAME_IDS["front"], stamp), frame.depth,
                                           frame.depth_units_m, self.compress))
        except SchemaError as exc:  # encoding failed: one bad frame
            self.count("frames_corrupt")
            self.count("frames_dropped")
            self.report_error("front", "encode", str(exc))
            return False
        self._maybe_info("front", stamp)
        with self._lock:
            front.sent += 1
            self.counters["frames_sent"] += 1
        for name, img in frame.side.items():
            if name in SIDES and self.cameras[name].enabled:
                self.publish_side(name, img, stamp, frame.intrinsics.get(name))
        if frame.truth is not None:
            self._publish_truth(frame)
        self.publish_states()
        return True

    def _publish_imu(self, frame: Frame) -> None:
        if frame.imu is None:
            if not self._imu_missing_logged:
                self._imu_missing_logged = True
                log.warning("no IMU stream from %s: camera/front/imu is not published; services needing the "
                            "IMU must report it missing and degrade", self.cameras["front"].source)
                self.heartbeat.set("degraded", "no IMU stream")
            return
        if not frame.imu:
            return
        stamps = [s[0] for s in frame.imu]
        accel = [list(s[1]) for s in frame.imu]
        gyro = [list(s[2]) for s in frame.imu]
        try:
            self.bus.publish("camera/front/imu",
                             ImuBatch(header(frame.seq, FRAME_IDS["front"], frame.stamp_ns), stamps, accel, gyro))
        except SchemaError as exc:  # a malformed batch (NaN, mismatched lengths): the frame still goes
            self.count("imu_corrupt")
            self.report_error("front", "imu", str(exc), dropped=False)
            return
        with self._lock:
            self.counters["imu_batches"] += 1
            self.counters["imu_samples"] += len(stamps)

    def _publish_truth(self, frame: Frame) -> None:
        t = _plain(frame.truth)
        try:
            stamp = int(t.get("true_stamp_ns", frame.stamp_ns))
            msg = SimTruth(header(frame.seq, "world", stamp), str(t.get("scenario", self.cfg.scenario)),
                           t["position_m"], t["orientation_xyzw"], float(t.get("distance_walked_m", 0.0)),
                           t.get("hazards", []), t.get("vehicles", []), t.get("events", []))
        except (KeyError, TypeError, ValueError, SchemaError) as exc:
            self.report_error("front", "truth", f"sim truth not publishable: {type(exc).__name__}: {exc}",
                              dropped=False)
            return
        self.bus.publish("sim/truth", msg)

    def publish_side(self, camera: str, img, stamp_ns: int, intr: Intrinsics | None) -> None:
        cam = self.cameras[camera]
        if not cam.enabled:
            return
        if intr is not None:
            cam.intrinsics = intr
        if img is None or img.ndim != 3 or img.shape[2] != 3 or (
                cam.intrinsics is not None and img.shape[:2] != (cam.intrinsics.height, cam.intrinsics.width)):
            self.count("frames_corrupt")
            self.report_error(camera, "corrupt", f"expected a {cam.intrinsics} BGR image, got "
                              f"{None if img is None else img.shape}")
            return
        try:
            self.bus.publish(f"camera/{camera}/color",
                             color_msg(header(cam.seq, FRAME_IDS[camera], stamp_ns), img, self.compress))
        except SchemaError as exc:
            self.count("frames_corrupt")
            self.report_error(camera, "encode", str(exc))
            return
        self._maybe_info(camera, stamp_ns)
        with self._lock:
            cam.seq += 1
            cam.sent += 1
            self.counters["side_frames_sent"] += 1

    # -- loops ----------------------------------------------------------------------------------
    def on_source_state(self, state: str, detail: str) -> None:
        if state == "ok":
            if self._bad_reads:
                return  # reopened, but no good frame since: the bad reads still stand
            self.heartbeat.set("degraded" if self._imu_missing_logged else "ok",
                               "no IMU stream" if self._imu_missing_logged else "")
        else:
            self.count("device_errors")
            self.heartbeat.set("error", detail)
            with self._lock:
                self.cameras["front"].last_error = detail
            self.publish_states(force=True)

    def _read_failed(self, source: Reopener, failures: int, text: str) -> None:
        """After the n-th failed read in a row: every REOPEN_AFTER_FAILURES, an error, and a reopen
        of a device (a file is not reopened: that would start it again from its beginning, and a
        recording with a long run of bad frames would then replay forever)."""
        if failures % REOPEN_AFTER_FAILURES:
            return
        self.on_source_state("error", f"{failures} bad reads in a row: {text}")
        self._bad_reads = failures
        if getattr(source.source, "reopenable", True):
            log.error("front camera: %d bad reads in a row; reopening %s", failures, source.name)
            source.close()
        else:
            log.error("front camera: %d bad reads in a row from %s (a file: read on, not reopened)",
                      failures, source.name)

    def _read_ok(self) -> None:
        """A good read after bad ones: the error they set is over."""
        if self._bad_reads:
            log.info("front camera: frames again after %d bad reads", self._bad_reads)
            self._bad_reads = 0
            self.on_source_state("ok", "frames again")

    def run_source(self, source: Reopener) -> str:
        """Publish until the stream ends, max_frames or stop; returns why it ended."""
        sent = 0
        failures = 0
        while not self.stop.is_set():
            self.apply_controls()
            try:
                frame = source.read()
                failures = 0
            except DeviceError as exc:
                if not isinstance(exc, FrameError):
                    raise  # a file that cannot be opened or read (devices are reopened by the Reopener)
                failures += 1
                self.count("frames_dropped")
                self.count("frames_corrupt")
                self.report_error("front", "read", str(exc))
                self._read_failed(source, failures, str(exc))
                self.stop.wait(min(FAILURE_BACKOFF_S * failures, MAX_FAILURE_WAIT_S))
                continue
            except Exception as exc:  # an unexpected read failure is one dropped frame, never a crash
                failures += 1
                text = f"{type(exc).__name__}: {exc}"
                self.count("frames_dropped")
                self.report_error("front", "exception", text)
                log.debug("device read exception", exc_info=True)
                self._read_failed(source, failures, text)
                self.stop.wait(min(FAILURE_BACKOFF_S * failures, MAX_FAILURE_WAIT_S))
                continue
            if frame is None:
                return "end" if not self.stop.is_set() else "stopped"
            self._read_ok()
            if self.publish_frame(frame):
                sent += 1
            if self.cfg.max_frames and sent >= self.cfg.max_frames:
                return "max_frames"
        return "stopped"

    def run_replay(self, replay_source, speed: float) -> str:
        """Forward recorded payloads byte for byte (or restamped to now), side cameras only while enabled."""
        from services.capture.recording import ReplayClock, first_stamp_ns, restamp_payload

        clock = ReplayClock(speed)
        front_frames = 0
        last_loop = 0
        stamp_map = None  # restamp: recorded stamp -> now, at the replay's speed
        for item in replay_source.items():
            if self.stop.is_set():
                return "stopped"
            if replay_source.loops != last_loop:
                last_loop, stamp_map = replay_source.loops, None
                clock.restart()
            self.apply_controls()
            jumps = clock.jumps
            delay = clock.delay_s(item.log_time_ns, time.monotonic())
            if clock.jumps != jumps:
                self.count("replay_clock_jumps")
            if delay > 0 and self.stop.wait(delay):
                return "stopped"
            cam = item.camera
            if cam in SIDES and not self.cameras[cam].enabled:
                self.side_available.setdefault(cam, "replay")
                self.count("replay_skipped")
                continue
            payload = item.payload
            if self.cfg.restamp:
                if stamp_map is None:
                    first = first_stamp_ns(payload)
                    if first is not None:
                        now_ns, rate = time.time_ns(), (speed if speed > 0 else 1.0)
                        stamp_map = lambda s, f=first, n=now_ns, r=rate: n + int((s - f) / r)  # noqa: E731
                if stamp_map is not None:
                    payload = restamp_payload(payload, stamp_map)
            self.bus.put_raw(item.key, payload)
            self.count("replayed")
            if cam is not None:
                if item.suffix.endswith("/color"):
                    with self._lock:
                        self.cameras[cam].sent += 1
                    if cam == "front":
                        self.count("frames_sent")
                        front_frames += 1
                    else:
                        self.count("side_frames_sent")
            self.publish_states()
            if self.cfg.max_frames and front_frames >= self.cfg.max_frames:
                return "max_frames"
            self._check_replay_errors(replay_source)
        self._check_replay_errors(replay_source)
        return "end" if not self.stop.is_set() else "stopped"

    def _check_replay_errors(self, replay_source) -> None:
        """A truncated/damaged recording: reported once per occurrence, replay goes on with what was read."""
        while self._replay_errors_seen < len(replay_source.errors):
            text = replay_source.errors[self._replay_errors_seen]
            self._replay_errors_seen += 1
            self.report_error("front", "recording", text, dropped=False)
            self.heartbeat.set("degraded", "recording truncated or damaged")

    def end_of_stream(self) -> None:
        """The file has ended: the heartbeat says so, without hiding an error or a damaged recording."""
        if self.heartbeat.state == "error":
            return  # nothing readable, or a failed source: that is still what the heartbeat must say
        if self._replay_errors_seen:
            self.heartbeat.set("error", "end of stream; recording truncated or damaged")
        else:
            self.heartbeat.set("degraded", "end of stream")

    def idle(self, until_stop: bool) -> None:
        """After the end of a file: keep serving control, state and heartbeat until stopped."""
        while until_stop and not self.stop.wait(IDLE_S):
            self.apply_controls()
            self.publish_states()


class SideWebcam:
    """A side webcam: opened when enabled, closed when disabled; frames published from a thread."""

    def __init__(self, service: CaptureService, camera: str, source: Source):
        self.service = service
        self.camera = camera
        self.source = source
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def alive(self) -> bool:
        """True while the thread that publishes the camera's frames runs."""
        return self._thread is not None and self._thread.is_alive()

    def enable(self) -> None:
        if self.alive:
            return
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"capture-{self.camera}", daemon=True)
        self._thread.start()

    def disable(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
            self._thread = None

    def _run(self) -> None:
        svc = self.service

        def on_state(state: str, detail: str) -> None:
            if state != "ok":
                svc.report_error(self.camera, "device", detail, dropped=False)

        stop = threading.Event()
        reopener = Reopener(self.source, svc.cfg.reconnect_max_backoff_s, stop, on_state)

        def watch() -> None:
            self._stop.wait()
            stop.set()

        threading.Thread(target=watch, daemon=True).start()
        failures = 0
        try:
            while not stop.is_set() and not svc.stop.is_set():
                try:
                    frame = reopener.read()
                    failures = 0
                except FrameError as exc:
                    failures += 1
                    svc.count("frames_corrupt")
                    svc.report_error(self.camera, "read", str(exc))
                    stop.wait(min(FAILURE_BACKOFF_S * failures, MAX_FAILURE_WAIT_S))
                    continue
                if frame is None:
                    if not stop.is_set():
                        log.info("%s camera: end of %s", self.camera, self.source.name)
                    break
                svc.publish_side(self.camera, frame.color_bgr, frame.stamp_ns, frame.intrinsics.get(self.camera))
        except Exception:  # a side camera failure must not take capture down; it is reported
            log.exception("%s camera thread failed", self.camera)
            svc.report_error(self.camera, "thread", "side camera thread failed (see log)", dropped=False)
        finally:
            reopener.close()


# -------------------------------------------------------------------------------------------------
# Building sources from the config
# -------------------------------------------------------------------------------------------------


def build_source(cfg: CaptureConfig, stop: threading.Event) -> tuple[Source, str]:
    if cfg.source == "realsense":
        from services.capture.sources.realsense import RealSenseSource

        return RealSenseSource(cfg.width, cfg.height, cfg.fps, cfg.serial, cfg.imu, stop=stop), \
            f"realsense{':' + cfg.serial if cfg.serial else ''}"
    if cfg.source == "bag":
        from services.capture.sources.bag import BagSource

        return BagSource(cfg.file, cfg.realtime, cfg.loop, stop, cfg.speed), f"bag:{Path(cfg.file).name}"
    if cfg.source == "webcam":
        from services.capture.sources.webcam import WebcamSource

        src = WebcamSource(cfg.file, "front", cfg.width, cfg.height, cfg.webcam_hfov_deg, cfg.realtime, cfg.loop, stop)
        return src, f"webcam:{cfg.file}"
    if cfg.source == "sim":
        from services.capture.sources.sim import SimSource

        return SimSource(cfg.scenario, cfg.seed, cfg.duration_s, cfg.realtime, cfg.loop, stop,
                         tuple(cfg.sim_sides), cfg.speed, cfg.sim_param_values()), f"sim:{cfg.scenario}:{cfg.seed}"
    raise DeviceError(f"capture: no frame source {cfg.source!r}")


def main(argv: list[str] | None = None) -> int:
    from wayguide.bus import ZenohBus, add_bus_arguments, bus_config_from_args
    from wayguide.config import config_path, load_section
    from wayguide.logs import setup_logging
    from wayguide.node import StopFlag, entry_point

    @entry_point
    def run(argv):
        p = argparse.ArgumentParser(prog="wayguide capture", description="publish camera frames on the bus")
        p.add_argument("--source", choices=["realsense", "bag", "webcam", "sim", "replay"])
        p.add_argument("--file", help="bag/db3 (bag), MCAP (replay), webcam index or video (webcam)")
        p.add_argument("--realtime", action=argparse.BooleanOptionalAction, default=None,
                       help="pace files at their recorded rate (default) or as fast as consumers take them")
        p.add_argument("--speed", type=float,
                       help="playback speed of files (1 = recorded rate, 0 = as fast as possible)")
        p.add_argument("--loop", action=argparse.BooleanOptionalAction, default=None, help="repeat the file")
        p.add_argument("--restamp", action=argparse.BooleanOptionalAction, default=None,
                       help="replay: stamps moved to now (as if captured live) instead of byte for byte")
        p.add_argument("--hold", action=argparse.BooleanOptionalAction, default=None,
                       help="stay up after the end of the file (heartbeat, state, control)")
        p.add_argument("--left", help="left webcam: index, /dev/videoN or a video file")
        p.add_argument("--right", help="right webcam: index, /dev/videoN or a video file")
        p.add_argument("--serial", help="RealSense serial number (default: the first camera)")
        p.add_argument("--no-imu", dest="imu", action="store_false", default=None, help="realsense: no motion streams")
        p.add_argument("--scenario", help="sim scenario")
        p.add_argument("--seed", type=int, help="sim seed")
        p.add_argument("--duration", dest="duration_s", type=float, help="sim duration in seconds")
        p.add_argument("--sim-param", dest="sim_params", action="append", default=None, metavar="NAME=VALUE",
                       help="sim parameter override (JSON value), repeatable, e.g. side_width=1920")
        p.add_argument("--max-frames", type=int, help="stop after this many front frames")
        p.add_argument("--start-delay", dest="start_delay_s", type=float,
                       help="wait this long before the first frame (lets subscribers connect)")
        add_bus_arguments(p)
        args = p.parse_args(argv)
        setup_logging()
        names = ("source", "file", "realtime", "speed", "loop", "restamp", "hold", "left", "right", "serial", "imu", "scenario",
                 "seed", "duration_s", "max_frames", "start_delay_s", "sim_params")
        cfg = load_section(CaptureConfig, "capture", config_path(args.config), {n: getattr(args, n) for n in names})
        bus_cfg = bus_config_from_args(args)
        stop = StopFlag()
        stop.install()
        bus = ZenohBus(bus_cfg)
        # not paced: "as fast as consumers take them", so a slow consumer (a recorder) slows the
        # replay rather than losing frames to zenoh's congestion drop
        bus.lossless_images = not cfg.realtime
        replay_source = None
        source = None
        label = cfg.source
        if cfg.source == "replay":
            from services.capture.sources.replay import ReplaySource

            replay_source = ReplaySource(cfg.file, bus.device, cfg.loop, stop.event)
            label = f"replay:{Path(cfg.file).name}"
        else:
            source, label = build_source(cfg, stop.event)
        service = CaptureService(bus, cfg, stop.event, label)
        service.source_stats = getattr(source, "stats", None)
        if source is not None:
            for cam in getattr(source, "side_cameras", ()):
                service.side_available[cam] = label
        if cfg.source != "replay":
            from services.capture.sources.webcam import WebcamSource

            for cam in SIDES:
                spec = getattr(cfg, cam)
                if spec:
                    service.side_available[cam] = f"webcam:{spec}"
                    service.side_webcams[cam] = SideWebcam(
                        service, cam, WebcamSource(spec, cam, cfg.width, cfg.height, cfg.webcam_hfov_deg,
                                                   cfg.realtime, cfg.loop, stop.event))
        why = "stopped"
        damaged = ""  # why the recording could not be replayed to its end
        try:
            service.start()
            if cfg.start_delay_s > 0:
                stop.wait(cfg.start_delay_s)
            if replay_source is not None:
                replay_source.open()
                try:
                    why = service.run_replay(replay_source, cfg.speed if cfg.realtime else 0.0)
                except RecordingError as exc:  # nothing readable at all (report_error logs it)
                    service.report_error("front", "recording", str(exc), dropped=False)
                    service.heartbeat.set("error", str(exc))
                    damaged = str(exc)
                    why = "end"
                damaged = damaged or (replay_source.errors[0] if replay_source.errors else "")
            else:
                reopener = Reopener(source, cfg.reconnect_max_backoff_s, stop.event, service.on_source_state)
                try:
                    why = service.run_source(reopener)
                finally:
                    reopener.close()
            log.info("capture: %s (%s)", why, ", ".join(f"{k}={v}" for k, v in service.counter_snapshot().items() if v))
            if why == "end":
                service.end_of_stream()
                service.publish_states(force=True)
            service.idle(until_stop=cfg.hold and why == "end")
        finally:
            service.close()
            bus.close()
        if damaged and why != "stopped":
            raise RecordingError(f"capture: {damaged}")
        return 0

    return run(argv)
