"""The odometry service over Zenoh.

Subscribes ``camera/front/{color,depth,info,imu}``; publishes ``odometry/pose`` (Odometry) for every
processed frame, ``odometry/dynamic_mask`` (MaskImage, every ``mask_every_n`` frames) and the
``odometry/health`` heartbeat; holds the liveliness token ``odometry``.

Threads: Zenoh callbacks only pair colour and depth by ``header.seq`` and hand the pair to a
one-slot mailbox (a slow frame makes the next one skip, never a backlog); IMU batches go to a FIFO
that is drained completely, so the gyro integration never loses a sample even when frames are
skipped; a frame whose samples have not reached its stamp yet waits briefly for them
(``IMU_WAIT_S``: the batch travels on its own key). The worker thread does the odometry.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections import Counter
from typing import Any

from schemas.images import color_array, depth_m, mask_msg
from schemas.messages import CameraInfo, ColorImage, DepthImage, ImuBatch, Odometry
from services.odometry import pose as se3
from services.odometry.config import METHODS, OdometryConfig
from services.odometry.fusion import Odometer
from services.odometry.inputs import Intrinsics
from wayguide.bus import BaseBus, ZenohBus, add_bus_arguments, bus_config_from_args
from wayguide.config import config_path, load_section
from wayguide.errors import SchemaError
from wayguide.logs import setup_logging
from wayguide.node import Heartbeat, Inbox, Latest, StopFlag, entry_point, header, run_forever

log = logging.getLogger(__name__)

SERVICE = "odometry"
FRAME_ID = "odom"
#: Unpaired colour/depth frames older than this many sequence numbers are dropped.
PAIR_WINDOW = 5
#: IMU samples kept while waiting for frames (about 5 s at 400 Hz).
IMU_QUEUE = 2000
#: Frame stamps going back by more than this restart the odometry (a looped replay).
TIME_JUMP_BACK_NS = 500_000_000
#: No frame for this long: the heartbeat says degraded.
FRAME_TIMEOUT_S = 1.0
#: The IMU batch that ends at a frame travels on its own key and may arrive after the frame's
#: images: a frame whose samples do not reach its stamp yet waits this long for them (capture
#: sends them within microseconds of the images; a frame period is 33 ms), then goes on without.
IMU_WAIT_S = 0.03
#: ... "reach": the newest sample within this of the frame's stamp (two periods of a 200 Hz IMU
#: plus stamp jitter).
IMU_REACH_NS = 10_000_000
#: ... and only while the IMU is flowing: none for this long and frames no longer wait.
IMU_STALE_S = 0.5
#: ... and not for a source whose batches never reach their frames (an IMU clock behind the
#: frames'): after this many frames in a row waited in vain, frames stop waiting until one's
#: samples reach it again (each wait would cost most of a frame period).
IMU_LATE_RUN_MAX = 3


class OdometryNode:
    def __init__(self, bus: BaseBus, cfg: OdometryConfig, stop: StopFlag | None = None):
        self.bus = bus
        self.cfg = cfg
        self.stop = stop or StopFlag()
        self.frames: Latest[tuple[ColorImage, DepthImage]] = Latest()
        self.imu: Inbox[ImuBatch] = Inbox(IMU_QUEUE)
        self.info: CameraInfo | None = None
        self.odo: Odometer | None = None
        self._colors: dict[int, ColorImage] = {}
        self._depths: dict[int, DepthImage] = {}
        self._lock = threading.Lock()
        self.counters: Counter = Counter()
        self.last_frame_t = 0.0
        self.last_pose_t = 0.0  # when a pose was last published (monotonic)
        self.problem = ""  # why the last frame gave no pose ('' after a pose)
        self.seq = 0
        self.heartbeat = Heartbeat(bus, SERVICE, self._counters)
        self._thread: threading.Thread | None = None
        self._imu_pending: list[tuple[int, Any, Any]] = []
        self._imu_newest_ns: int | None = None  # the newest IMU sample received
        self._imu_rx_t: float | None = None  # when the last batch was taken in (monotonic)
        self._imu_late_run = 0  # frames in a row whose samples did not come in time

    # -- wiring -----------------------------------------------------------------------------
    def start(self, threaded: bool = True) -> "OdometryNode":
        self.bus.subscribe("camera/front/info", self._on_info)
        self.bus.subscribe("camera/front/color", self._on_color)
        self.bus.subscribe("camera/front/depth", self._on_depth)
        self.bus.subscribe("camera/front/imu", self._on_imu)
        self.bus.declare_alive(SERVICE)
        self.heartbeat.start()
        if threaded:
            self._thread = threading.Thread(target=self._loop, name="odometry-worker", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        self.stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.heartbeat.stop()

    def _counters(self) -> dict[str, int]:
        c = dict(self.counters)
        c["frames_skipped"] = self.frames.overwritten
        c["imu_dropped"] = self.imu.dropped
        now = time.monotonic()
        if now - self.last_frame_t > FRAME_TIMEOUT_S:
            self.heartbeat.set("degraded", "no camera frames")
        elif self.info is None:
            self.heartbeat.set("degraded", "waiting for camera/front/info")
        elif now - self.last_pose_t > FRAME_TIMEOUT_S:
            # frames come but none gives a pose (each fails to decode, has the wrong size, or
            # its processing raises): "ok" from the last pose would hide it
            self.heartbeat.set("degraded", f"frames arrive but no pose for {now - self.last_pose_t:.1f} s: "
                                           f"{self.problem or 'unknown'}"[:200])
        return c

    # -- callbacks (zenoh threads): cheap --------------------------------------------------
    def _on_info(self, _key: str, msg: CameraInfo) -> None:
        if msg.camera == "front":
            self.info = msg

    def _on_imu(self, _key: str, msg: ImuBatch) -> None:
        self.imu.put(msg)

    def _on_color(self, _key: str, msg: ColorImage) -> None:
        self._pair(msg.header.seq, color=msg)

    def _on_depth(self, _key: str, msg: DepthImage) -> None:
        self._pair(msg.header.seq, depth=msg)

    def _pair(self, seq: int, color: ColorImage | None = None, depth: DepthImage | None = None) -> None:
        with self._lock:
            if color is not None:
                self._colors[seq] = color
            if depth is not None:
                self._depths[seq] = depth
            if seq in self._colors and seq in self._depths:
                pair = (self._colors.pop(seq), self._depths.pop(seq))
                for d in (self._colors, self._depths):
                    for old in [k for k in d if k < seq or k > seq + 1000]:
                        d.pop(old)
                self.frames.put(pair)
            else:
                for d in (self._colors, self._depths):
                    for old in [k for k in d if k < seq - PAIR_WINDOW]:
                        d.pop(old)

    # -- worker -----------------------------------------------------------------------------
    def _loop(self) -> None:
        while not self.stop.is_set():
            try:
                self.run_once(timeout_s=0.1)
            except Exception as exc:  # a bug on one frame must not kill the service: logged and counted
                self.counters["errors"] += 1
                self.problem = f"frame processing failed: {type(exc).__name__}: {exc}"
                log.exception("odometry: frame processing failed")

    def _take_imu(self, batches: list[ImuBatch]) -> None:
        for batch in batches:
            self._imu_pending.extend(zip(batch.stamps_ns, batch.accel_mps2, batch.gyro_radps))
            if batch.stamps_ns:
                # the latest batch's, not the largest ever: a replay that loops starts again low
                self._imu_newest_ns = max(batch.stamps_ns)
                self._imu_rx_t = time.monotonic()

    def _imu_reaches(self, stamp_ns: int) -> bool:
        """Whether the IMU samples taken so far reach the frame at ``stamp_ns`` (IMU_REACH_NS)."""
        return self._imu_newest_ns is not None and self._imu_newest_ns >= stamp_ns - IMU_REACH_NS

    def run_once(self, timeout_s: float = 0.0) -> Odometry | None:
        pair = self.frames.take(timeout_s)
        if pair is None:
            return None
        color_msg, depth_msg = pair
        self.last_frame_t = time.monotonic()
        stamp = color_msg.header.stamp_ns
        self._take_imu(self.imu.drain())
        fresh = self._imu_rx_t is not None and time.monotonic() - self._imu_rx_t < IMU_STALE_S
        if fresh and not self._imu_reaches(stamp) and self._imu_late_run < IMU_LATE_RUN_MAX:
            deadline = time.monotonic() + IMU_WAIT_S
            while not self._imu_reaches(stamp):
                left = deadline - time.monotonic()
                batch = self.imu.get(left) if left > 0 else None
                if batch is None:
                    # the gyro's rotation of this step is short; the samples come with the next
                    # frame (none is lost) and the gyro gate does not judge this step (fusion.py)
                    self.counters["imu_late"] += 1
                    self._imu_late_run += 1
                    break
                self._take_imu([batch, *self.imu.drain()])
        if self._imu_reaches(stamp):
            self._imu_late_run = 0
        self._imu_pending.sort(key=lambda s: s[0])
        now = [s for s in self._imu_pending if s[0] <= stamp]
        self._imu_pending = [s for s in self._imu_pending if s[0] > stamp]
        info = self.info
        if info is None:
            self.counters["frames_without_info"] += 1
            return None
        try:
            color = color_array(color_msg)
            depth = depth_m(depth_msg)
        except SchemaError as exc:
            self.counters["bad_frames"] += 1
            self.problem = f"a frame does not decode: {exc}"
            log.error("odometry: dropped a frame that does not decode: %s", exc)
            return None
        if color.shape[:2] != (info.height, info.width) or depth.shape != (info.height, info.width):
            self.counters["bad_frames"] += 1
            self.problem = (f"expected {info.width}x{info.height} colour and depth (camera info), got "
                            f"{color.shape[:2]} and {depth.shape}")
            log.error("odometry: frame %d: expected %dx%d colour and depth (camera info), got %s and %s",
                      color_msg.header.seq, info.width, info.height, color.shape, depth.shape)
            return None
        went_back = self.odo is not None and self.odo.prev_stamp_ns is not None and \
            stamp < self.odo.prev_stamp_ns - TIME_JUMP_BACK_NS
        if went_back:  # a replay looped or the camera restarted: start a new odometry frame
            self.counters["restarts"] += 1
            log.warning("odometry: frame time went back by %.1f s: restarting", (self.odo.prev_stamp_ns - stamp) * 1e-9)
        if went_back or self.odo is None or (self.odo.intr.width, self.odo.intr.fx_px) != (info.width, info.fx_px):
            intr = Intrinsics(info.width, info.height, info.fx_px, info.fy_px, info.cx_px, info.cy_px)
            self.odo = Odometer(intr, self.cfg)
            log.info("odometry: started with %s, method %s", intr, self.cfg.method)
        if not now:
            self.counters["frames_without_imu"] += 1
        want_mask = self.cfg.mask_every_n > 0 and self.counters["frames"] % self.cfg.mask_every_n == 0
        est = self.odo.process(color, depth, stamp, now, want_mask=want_mask)
        self.counters["frames"] += 1
        if not est.valid:
            self.counters["invalid"] += 1
        self.counters[f"method_{est.method}"] += 1
        self.heartbeat.set("ok" if est.valid else "degraded", "" if est.valid else est.reason[:120])
        T = est.T_w_c
        msg = Odometry(header(color_msg.header.seq, FRAME_ID, stamp), [float(v) for v in T[:3, 3]],
                       se3.quat_from_R(T[:3, :3]), float(est.distance_m), float(est.heading_deg), est.method,
                       est.reason, float(est.confidence), est.valid, float(est.step_m), est.speed_mps)
        self.bus.publish("odometry/pose", msg)
        self.last_pose_t, self.problem = time.monotonic(), ""
        if est.mask is not None:
            self.bus.publish("odometry/dynamic_mask",
                             mask_msg(header(color_msg.header.seq, "camera_front", stamp), est.mask, {"dynamic": 255},
                                      compress=True))
        return msg


def main(argv: list[str] | None = None) -> int:
    return _main(argv)


@entry_point
def _main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wayguide odometry", description="visual odometry service")
    add_bus_arguments(p)
    p.add_argument("--method", choices=METHODS, default=None)
    p.add_argument("--log-level", default=None)
    args = p.parse_args(argv)
    setup_logging(args.log_level)
    cfg = load_section(OdometryConfig, "odometry", config_path(args.config), {"method": args.method})
    bus = ZenohBus(bus_config_from_args(args))
    stop = StopFlag()
    stop.install()
    node = OdometryNode(bus, cfg, stop).start()
    log.info("odometry: running (method %s)", cfg.method)
    try:
        run_forever(stop)
    finally:
        node.close()
        bus.close()
    return 0


__all__ = ["OdometryNode", "main"]
