"""The obstacles service: depth + IMU in, nearest hazard per sector and speech requests out.

Subscribes ``camera/front/{depth,info,imu}``, ``odometry/pose`` (the distance walked since a
drop-off's edge went below the view; without it a brisk pace is assumed: motion.py) and ``color``
when ``--overlay-dir`` is given;
publishes ``obstacles/hazards`` (Obstacles, every depth frame; status ``no_depth`` every
NO_DEPTH_REPEAT_S while none comes), ``obstacles/labels`` (MaskImage, when ``publish_labels``),
``voice/request`` (SpeechRequest) and ``obstacles/health``; liveliness token ``obstacles``. Zenoh callbacks only hand data over (Latest for frames, Inbox for IMU); one
worker thread does the work, so a slow frame never blocks the transport.

Calibration: the per-user height is loaded at start; ``--calibrate`` takes the next frames where
the user looks down (paper, VIII) and stores the height; while walking, good floor fits refresh it.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from pathlib import Path

import numpy as np

from schemas import images
from schemas.messages import CameraInfo, ColorImage, DepthImage, ImuBatch, Odometry
from services.obstacles import calibration as cal
from services.obstacles.attitude import AttitudeEstimator
from services.obstacles.classify import LABELS, upsample_labels
from services.obstacles.config import ObstaclesConfig
from services.obstacles.detector import ObstacleDetector, no_frame_message
from services.obstacles.floor import Intrinsics
from services.obstacles.motion import Travel
from services.obstacles.overlay import write_overlay
from services.obstacles.speech import SpeechPolicy
from wayguide.bus import ZenohBus, add_bus_arguments, bus_config_from_args
from wayguide.config import config_path, load_section
from wayguide.errors import SchemaError
from wayguide.logs import setup_logging
from wayguide.node import Heartbeat, Inbox, Latest, StopFlag, entry_point, header

log = logging.getLogger(__name__)

SERVICE = "obstacles"
#: IMU batches kept between two frames (200 Hz / 30 fps ~ 7 samples per batch; room for stalls).
IMU_INBOX = 256
#: Poses kept between two frames (odometry publishes one per frame; room for stalls).
POSE_INBOX = 64
#: Worker wait for a frame before checking the stop flag (s).
FRAME_WAIT_S = 0.2
#: Write an overlay PNG every this many frames (with --overlay-dir).
OVERLAY_EVERY = 30
#: Persist a refreshed calibration at most this often (s).
CALIBRATION_SAVE_PERIOD_S = 30.0
#: --calibrate: give up after this many frames without a good looking-down frame.
CALIBRATION_MAX_FRAMES = 300
#: No depth frame for this long (several frames at 30 Hz: not one late frame) means the camera
#: stopped or its payloads cannot be decoded: "no depth" is published, never silence (the voice's
#: hazard tone goes stale without Obstacles and the user would hear "clear").
NO_DEPTH_AFTER_S = 1.0
#: While there is no depth, the no-depth Obstacles go out this often (the voice's hazard_stale_s).
NO_DEPTH_REPEAT_S = 0.5
#: ... but not before this long after the service started without any frame yet: the camera's
#: own start (a RealSense takes 2-5 s) and the stack's start order are not a fault (the voice's
#: watchdog has the same startup grace for services that never come up).
NO_DEPTH_STARTUP_S = 10.0


class ObstaclesNode:
    """The service around a bus (ZenohBus or FakeBus): testable without Zenoh."""

    def __init__(self, bus, cfg: ObstaclesConfig, overlay_dir: str | None = None, calibrate: bool = False) -> None:
        self.bus = bus
        self.cfg = cfg
        self.store = cal.HeightStore(cfg.calibration_dir or None)
        stored = self.store.load(cfg.user)
        self.height_m = stored.camera_height_m if stored else None
        if cfg.camera_height_m > 0:
            self.height_m = cfg.camera_height_m
        self.calibrated = self.height_m is not None
        if not self.calibrated:
            log.warning("no calibration for user %r: assuming camera height %.2f m until calibrated",
                        cfg.user, cfg.default_camera_height_m())
        self.calibrating = calibrate
        self.calib_frames = 0
        self.attitude = AttitudeEstimator(cfg.attitude_time_constant_s, cfg.imu_stale_s)
        self.detector: ObstacleDetector | None = None
        self.speech = SpeechPolicy(cfg)
        self.depth_box: Latest[DepthImage] = Latest()
        self.color_box: Latest[ColorImage] = Latest()
        self.imu_box: Inbox[ImuBatch] = Inbox(IMU_INBOX)
        self.pose_box: Inbox[Odometry] = Inbox(POSE_INBOX)
        self.travel = Travel()  # handed to each detector (it outlives a change of intrinsics)
        self.info: CameraInfo | None = None
        self.overlay_dir = Path(overlay_dir) if overlay_dir else None
        self.last_color = None
        self.seq = 0
        self.counters = {"frames": 0, "published": 0, "speech": 0, "errors": 0, "no_info": 0, "imu_batches": 0,
                         "poses": 0, "no_depth": 0}
        self._last_depth_s = time.monotonic()  # when the last depth frame was taken (start: none yet)
        self._no_depth_due_s = 0.0  # when the next no-depth message is due while there is none
        self._last_save = 0.0
        self.online = cal.OnlineCalibration(self.height_m, cfg.default_camera_height_m(), cfg.refresh_calibration)
        self.calibration_note = ""  # said in the heartbeat while the measured floor disagrees
        self.save_note = ""  # said in the heartbeat while the calibration store cannot be written
        self._dirty = False
        self.heartbeat = Heartbeat(bus, SERVICE, lambda: dict(self.counters))

    # -- bus callbacks (zenoh threads: hand over only) --------------------------------------
    def on_depth(self, _key, msg: DepthImage) -> None:
        self.depth_box.put(msg)

    def on_color(self, _key, msg: ColorImage) -> None:
        self.color_box.put(msg)

    def on_info(self, _key, msg: CameraInfo) -> None:
        self.info = msg

    def on_imu(self, _key, msg: ImuBatch) -> None:
        self.imu_box.put(msg)

    def on_pose(self, _key, msg: Odometry) -> None:
        self.pose_box.put(msg)

    def start(self) -> None:
        self.bus.subscribe("camera/front/depth", self.on_depth)
        self.bus.subscribe("camera/front/info", self.on_info)
        self.bus.subscribe("camera/front/imu", self.on_imu)
        self.bus.subscribe("odometry/pose", self.on_pose)
        if self.overlay_dir is not None:
            self.bus.subscribe("camera/front/color", self.on_color)
        self.bus.declare_alive(SERVICE)
        self.heartbeat.start()

    # -- work -------------------------------------------------------------------------------
    def _ensure_detector(self, info: CameraInfo) -> ObstacleDetector:
        intr = Intrinsics.coerce(info)
        if self.detector is None or self.detector.intr != intr:
            self.detector = ObstacleDetector(self.cfg, intr, self.height_m, self.calibrated, self.travel)
            self.attitude.rotation = np.asarray(info.imu_to_camera_rotation, float).reshape(3, 3)
            log.info("obstacles: %dx%d fx %.1f, camera height %.3f m (%s)", intr.width, intr.height, intr.fx_px,
                     self.detector.camera_height_m, "calibrated" if self.calibrated else "assumed")
        return self.detector

    def drain_imu(self) -> None:
        for batch in self.imu_box.drain():
            self.attitude.update(batch.stamps_ns, batch.accel_mps2, batch.gyro_radps)
            self.counters["imu_batches"] += 1
        for pose in self.pose_box.drain():
            self.travel.on_pose(pose.header.stamp_ns, pose.distance_m, pose.heading_deg, pose.valid)
            self.counters["poses"] += 1

    def step(self, msg: DepthImage) -> None:
        """Process one depth frame: publish Obstacles (always), labels, speech."""
        self.drain_imu()
        self._last_depth_s, self._no_depth_due_s = time.monotonic(), 0.0
        self.counters["frames"] += 1
        hdr = header(self.seq, "camera_front", msg.header.stamp_ns)
        self.seq += 1
        if self.info is None:
            self.counters["no_info"] += 1
            self.heartbeat.set("degraded", "no camera/front/info yet")
            h = self.height_m or self.cfg.default_camera_height_m()
            self.bus.publish("obstacles/hazards", no_frame_message(self.cfg, hdr, "no_depth",
                                                                   "no camera info: cannot use depth", h))
            return
        try:
            if (msg.width, msg.height) != (self.info.width, self.info.height):
                raise SchemaError(f"depth {msg.width}x{msg.height} does not match camera info "
                                  f"{self.info.width}x{self.info.height}")
            depth = images.depth_m(msg)
        except SchemaError as exc:
            self.counters["errors"] += 1
            log.error("bad depth frame dropped: %s", exc)
            h = self.height_m or self.cfg.default_camera_height_m()
            self.bus.publish("obstacles/hazards", no_frame_message(self.cfg, hdr, "no_depth", str(exc), h))
            return
        det = self._ensure_detector(self.info)
        att = self.attitude.at(msg.header.stamp_ns)
        if self.calibrating:
            self._calibrate(depth, det, att)
        res = det.process(depth, msg.header.stamp_ns, att if att.up is not None else None)
        self.bus.publish("obstacles/hazards", det.message(res, hdr))
        self.counters["published"] += 1
        if self.cfg.publish_labels:
            full = upsample_labels(res.labels, self.cfg.grid_step_px, depth.shape)
            self.bus.publish("obstacles/labels", images.mask_msg(hdr, full, LABELS))
        for req in self.speech.requests(res.hazards, time.monotonic(), hdr):
            self.bus.publish("voice/request", req)
            self.counters["speech"] += 1
        self._refresh(res, det)
        state = "ok" if res.status == "ok" and not self.calibration_note and not self.save_note else "degraded"
        detail = "; ".join(x for x in (res.detail, self.calibration_note, self.save_note) if x)
        self.heartbeat.set(state, detail if state != "ok" else "")
        self._overlay(res)

    def _calibrate(self, depth, det: ObstacleDetector, att) -> None:
        self.calib_frames += 1
        result = cal.calibrate_looking_down(depth, det.intr, att.up if att.valid else None)
        if result.ok:
            height_m = float(result.camera_height_m)
            self._save(self.store.store_result, self.cfg.user, result)
            log.info("calibrated %r: camera height %.3f m (%s)", self.cfg.user, height_m, result.method)
            self.height_m, self.calibrated, self.calibrating = height_m, True, False
            det.set_height(height_m, True)
            self.online = cal.OnlineCalibration(height_m, height_m, self.cfg.refresh_calibration)
        elif self.calib_frames % 30 == 1:
            log.info("calibration: %s", result.reason)
        if self.calibrating and self.calib_frames >= CALIBRATION_MAX_FRAMES:
            log.error("calibration failed after %d frames: %s", self.calib_frames, result.reason)
            self.calibrating = False

    def _refresh(self, res, det: ObstacleDetector) -> None:
        """The online calibration (shared with the offline eval): adopt, refresh, say, replace."""
        if self.cfg.camera_height_m > 0:
            return  # a height given on the command line is the user's word: never changed
        ev = self.online.update(res, res.stamp_ns * 1e-9)
        if self.calibration_note and not self.online.disagreeing:
            log.info("calibration of %r: the measured floor agrees again", self.cfg.user)
            self.calibration_note = ""
        if ev is None:
            return
        det.set_height(self.online.height_m, self.online.calibrated)
        self.height_m, self.calibrated = self.online.height_m, self.online.calibrated
        if ev.kind == "disagrees":
            log.warning("calibration of %r: %s", self.cfg.user, ev.message)
            self.calibration_note = ev.message
            self.heartbeat.set("degraded", ev.message)
            return
        self.calibration_note = ""
        if ev.kind in ("adopted", "replaced"):
            log.log(logging.WARNING if ev.kind == "replaced" else logging.INFO, "calibration of %r: %s",
                    self.cfg.user, ev.message)
            prev = self.store.load(self.cfg.user)
            self._save(self.store.save, cal.UserCalibration(
                self.cfg.user, round(ev.height_m, 4), "walking_fit" if ev.kind == "adopted" else "replaced_by_floor",
                time.time(), (prev.samples if prev else 0) + 1))
            return
        self._dirty = True
        now = time.monotonic()
        if now - self._last_save > CALIBRATION_SAVE_PERIOD_S:
            self._last_save = now
            self._dirty = False
            prev = self.store.load(self.cfg.user)
            self._save(self.store.save, cal.UserCalibration(self.cfg.user, round(self.online.height_m, 4), "refresh",
                                                            time.time(), (prev.samples if prev else 0) + 1))

    def _save(self, write, *args) -> None:
        """One write to the calibration store. Storage that cannot be written (read-only, full) loses
        no frame: the height stays in memory, the first failure is logged and the heartbeat says so."""
        try:
            write(*args)
        except OSError as exc:
            if not self.save_note:
                log.error("calibration of %r not saved (%s): the height is kept until the service stops",
                          self.cfg.user, exc)
            self.save_note = "calibration not saved"
            return
        if self.save_note:
            log.info("calibration of %r saved again", self.cfg.user)
        self.save_note = ""

    def _overlay(self, res) -> None:
        if self.overlay_dir is None:
            return
        c = self.color_box.take(0)
        if c is not None:
            try:
                self.last_color = images.color_array(c)
            except SchemaError as exc:
                log.error("bad colour frame for the overlay: %s", exc)
        if self.last_color is not None and self.counters["frames"] % OVERLAY_EVERY == 1:
            write_overlay(self.last_color, res, self.overlay_dir / f"obstacles_{self.counters['frames']:06d}.png")

    def check_depth(self, now_s: float) -> None:
        """Between frames: no depth for NO_DEPTH_AFTER_S is published as such (status no_depth,
        never "clear") every NO_DEPTH_REPEAT_S and said in the heartbeat; a depth frame ends it."""
        since_s = now_s - self._last_depth_s
        if since_s < NO_DEPTH_AFTER_S or now_s < self._no_depth_due_s:
            return
        if self._no_depth_due_s == 0.0:
            log.warning("obstacles: no depth frame for %.1f s: publishing no_depth until depth returns", since_s)
        self._no_depth_due_s = now_s + NO_DEPTH_REPEAT_S
        hdr = header(self.seq, "camera_front")
        self.seq += 1
        h = self.height_m or self.cfg.default_camera_height_m()
        self.bus.publish("obstacles/hazards", no_frame_message(self.cfg, hdr, "no_depth",
                                                               f"no depth frame for {since_s:.1f} s", h))
        self.counters["no_depth"] += 1
        self.heartbeat.set("degraded", f"no depth frame for over {NO_DEPTH_AFTER_S:.0f} s")

    def run(self, stop: StopFlag) -> None:
        # the first report of no depth comes NO_DEPTH_STARTUP_S after the start if no frame came
        self._last_depth_s = time.monotonic() + NO_DEPTH_STARTUP_S - NO_DEPTH_AFTER_S
        while not stop.is_set():
            msg = self.depth_box.take(FRAME_WAIT_S)
            if msg is None:
                self.drain_imu()
                self.check_depth(time.monotonic())
                continue
            try:
                self.step(msg)
            except Exception:  # one bad frame must not end the service: logged, counted, next frame
                self.counters["errors"] += 1
                log.exception("obstacles: frame %d failed", self.counters["frames"])
                self.heartbeat.set("error", "a frame failed (see log)")

    def stop(self) -> None:
        self.heartbeat.stop()


@entry_point
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="wayguide obstacles", description=__doc__.split("\n")[0])
    add_bus_arguments(ap)
    ap.add_argument("--user", help="whose calibration to use")
    ap.add_argument("--camera-height", type=float, help="camera height above the floor (m), skips calibration")
    ap.add_argument("--calibrate", action="store_true", help="calibrate the height (look down at the floor)")
    ap.add_argument("--labels", dest="publish_labels", action="store_true", default=None,
                    help="publish obstacles/labels")
    ap.add_argument("--overlay-dir", help="write overlay PNGs here now and then (needs camera/front/color)")
    ap.add_argument("--calibration-dir", help="where per-user calibrations live")
    args = ap.parse_args(argv)
    setup_logging()
    overrides = {"user": args.user, "camera_height_m": args.camera_height, "publish_labels": args.publish_labels,
                 "calibration_dir": args.calibration_dir}
    cfg = load_section(ObstaclesConfig, "obstacles", config_path(args.config), overrides)
    bus = ZenohBus(bus_config_from_args(args))
    stop = StopFlag()
    stop.install()
    node = ObstaclesNode(bus, cfg, args.overlay_dir, args.calibrate)
    worker = threading.Thread(target=node.run, args=(stop,), name="obstacles-worker", daemon=True)
    try:
        node.start()
        worker.start()
        log.info("obstacles: running (device %s)", bus.device)
        while not stop.wait(0.5):
            pass
    finally:
        stop.set()
        worker.join(timeout=2.0)
        node.stop()
        bus.close()
    return 0
