"""``wayguide crossroad``: the crossroad service on the bus (thin I/O around CrossroadPipeline).

Subscribes camera/front/color (+ depth, info), camera/left|right/color (+ info), odometry/pose,
obstacles/hazards, voice/event (to ask again for a decision voice could not say) and, with
``--detector sim`` only, sim/truth (true vehicle boxes go through the measured detector model
instead of YOLO). Publishes crossroad/detections, crossroad/tracks,
crossroad/state, camera/control, voice/request and crossroad/health; liveliness ``crossroad``.

YOLO runs at most on the front camera and the one enabled side camera, always on the newest
frame (one-slot mailboxes: no backlog). Times are the frames' capture stamps; "now" is the
newest stamp advanced by the local monotonic clock, so frames that stop coming become stale.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from typing import Any

from schemas.images import color_array, depth_m
from schemas.messages import (CameraControl, CameraInfo, ColorImage, CrossingState, Detection, DepthImage,
                              Odometry, Obstacles, SimTruth, SpeechEvent, Track, VehicleDetections, VehicleTracks)
from services.crossroad.config import CrossroadConfig
from services.crossroad.detector_model import DetectorModel, TrueBox, load_profile, models_for
from services.crossroad.lights import read_light
from services.crossroad.pipeline import CrossroadPipeline
from services.crossroad.ranging import Intrinsics, RangeEstimate, depth_lookup, estimate
from services.crossroad.speech import NOT_HEARD
from services.crossroad.speech import SOURCE as SPEECH_SOURCE
from wayguide.bus import ZenohBus, add_bus_arguments, bus_config_from_args
from wayguide.config import config_path, load_section
from wayguide.errors import WayguideError
from wayguide.logs import setup_logging
from wayguide.node import Heartbeat, Inbox, Latest, StopFlag, entry_point, header

log = logging.getLogger(__name__)

SERVICE = "crossroad"
#: Re-send the current camera request this often (a restarted capture gets it again).
CONTROL_REPEAT_S = 2.0
#: sim/truth messages kept to pair with frames by sequence number.
TRUTH_KEEP = 64
#: Idle wait of the worker loop when no frame is new.
IDLE_WAIT_S = 0.005
#: voice/event reports on our lost requests kept between decisions (a few per second at most).
VOICE_EVENTS_KEPT = 32
COCO_IDS = {"bicycle": 1, "car": 2, "motorcycle": 3, "bus": 5, "truck": 7, "traffic light": 9}


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def truth_boxes(truth: SimTruth, camera: str) -> list[TrueBox]:
    """True vehicle boxes of ``camera`` from a SimTruth.

    Accepted vehicle maps: the simulator's (``services/capture/sim/traffic.py``: ``{"id",
    "class", "boxes_px": {camera: [x1,y1,x2,y2] | None}, "occluded": {camera: fraction | None}}``),
    with ``"visible": {camera: fraction}`` accepted instead of ``occluded``, or one entry per view
    ``{"id", "class_name", "camera", "box_xyxy_px", "visible_fraction"}``.
    """
    out = []
    for i, v in enumerate(truth.vehicles):
        vid = v.get("id", v.get("obj", i))
        try:
            oid = int(vid)
        except (TypeError, ValueError):
            oid = abs(hash(str(vid))) % (10 ** 9)
        cls = str(v.get("class_name", v.get("class", "car")))
        box, vis = None, 1.0
        if isinstance(v.get("boxes_px"), dict):
            box = v["boxes_px"].get(camera)
            occ = (v.get("occluded") or {}).get(camera)
            vis = float((v.get("visible") or {}).get(camera, 1.0 if occ is None else 1.0 - float(occ)))
        elif v.get("camera") == camera:
            box = v.get("box_xyxy_px")
            vis = float(v.get("visible_fraction", 1.0))
        if box is not None and len(box) == 4:
            out.append(TrueBox(oid, cls, tuple(float(b) for b in box), vis))
    return out


class CrossroadNode:
    def __init__(self, bus, cfg: CrossroadConfig) -> None:
        self.bus = bus
        self.cfg = cfg
        self.profile = load_profile(cfg.profile_path or None)
        self.pipe = CrossroadPipeline(cfg, self.profile)
        self.detector = None
        self.sim_models: dict[str, DetectorModel] = {}
        if cfg.detector == "yolo":
            from services.crossroad.detector import Detector

            self.detector = Detector(cfg.model_path or None, cfg.threads, cfg.score_threshold,
                                     tiling=False, tile_band=cfg.tile_band())
            self.model_name = self.detector.model_name
        else:
            self.model_name = "sim-detector-model"
        self.frames = {c: Latest() for c in ("front", "left", "right")}
        self.depth: Latest = Latest()
        self.last_depth: DepthImage | None = None
        self.poses: Inbox = Inbox(64)
        self.obstacles: Latest = Latest()
        #: What voice did with our requests (a lost decision is asked for again: speech.py).
        self.voice_events: Inbox = Inbox(VOICE_EVENTS_KEPT)
        self.truths: dict[int, SimTruth] = {}
        self._truth_lock = threading.Lock()
        self.counters = {"front_frames": 0, "side_frames": 0, "side_frames_ignored": 0, "detector_errors": 0,
                         "bad_frames": 0, "states": 0, "speech": 0, "camera_controls": 0, "truth_missing": 0,
                         "frames_without_info": 0, "speech_not_heard": 0}
        self._warned_info: set[str] = set()
        self._seq = 0
        self._clock: tuple[float, float] | None = None  # (stamp_s, monotonic)
        self._control_sent: tuple[str, float] | None = None
        self._last_decision: str | None = None
        self.heartbeat = Heartbeat(bus, SERVICE, self._counters)
        self._warm_up()

    def _warm_up(self) -> None:
        """Run the model and the logic once before going alive, so the first frames do not stall."""
        import numpy as np

        if self.detector is not None:
            self.detector.detect(np.full((480, 640, 3), 114, np.uint8))
        warm = CrossroadPipeline(self.cfg, self.profile)
        warm.on_front(0.0, [("car", 0.9, (10, 10, 60, 40))])
        warm.on_front(0.1, [("car", 0.9, (12, 10, 62, 40)), ("car", 0.9, (200, 10, 260, 40))])
        warm.step(0.1)

    def _counters(self) -> dict[str, int]:
        c = dict(self.counters)
        c.update({f"{k}_skipped": v.overwritten for k, v in self.frames.items()})
        return c

    # -- subscriptions (zenoh threads: hand over only) ---------------------------------------------
    def wire(self) -> None:
        b = self.bus
        for cam in ("front", "left", "right"):
            b.subscribe(f"camera/{cam}/color", lambda k, m, c=cam: self.frames[c].put(m))
            b.subscribe(f"camera/{cam}/info", lambda k, m, c=cam: self._on_info(c, m))
        b.subscribe("camera/front/depth", lambda k, m: self.depth.put(m))
        b.subscribe("odometry/pose", lambda k, m: self.poses.put(m))
        b.subscribe("obstacles/hazards", lambda k, m: self.obstacles.put(m))
        b.subscribe("voice/event", lambda k, m: self._on_voice_event(m))
        if self.cfg.detector == "sim":
            b.subscribe("sim/truth", lambda k, m: self._on_truth(m))

    def _on_voice_event(self, m: SpeechEvent) -> None:
        if m.request_id.startswith(SPEECH_SOURCE + "-") and m.event in NOT_HEARD:  # ours, and lost
            self.voice_events.put(m)

    def _on_info(self, camera: str, m: CameraInfo) -> None:
        """Each camera's CameraInfo replaces the configured default intrinsics (ranging, reliable
        range, front-view geometry all use the camera's own). Runs on a zenoh thread: one
        attribute assignment in the pipeline, read by the worker."""
        self.pipe.set_intrinsics(camera, Intrinsics(m.width, m.height, m.fx_px, m.fy_px, m.cx_px, m.cy_px))

    def _on_truth(self, m: SimTruth) -> None:
        with self._truth_lock:
            self.truths[m.header.seq] = m
            while len(self.truths) > TRUTH_KEEP:
                self.truths.pop(min(self.truths))

    # -- clock -------------------------------------------------------------------------------------
    def _see_stamp(self, stamp_s: float) -> None:
        if self._clock is None or stamp_s > self._clock[0]:
            self._clock = (stamp_s, time.monotonic())

    def now_s(self) -> float:
        if self._clock is None:
            return time.time()  # no frame yet: the decision sees the front camera as stale
        return self._clock[0] + (time.monotonic() - self._clock[1])

    # -- detection -------------------------------------------------------------------------------
    def _detect(self, camera: str, msg: ColorImage) -> tuple[list, Any, float]:
        t0 = time.perf_counter()
        img = None
        if self.cfg.detector == "yolo":
            img = color_array(msg)
            tiled = self.cfg.tiling if camera != "front" else self.cfg.front_tiling
            raw = self.detector.detect(img, tiling=tiled)
            dets = [(d.class_name, d.score, d.box_xyxy) for d in raw]
        else:
            with self._truth_lock:
                truth = self.truths.get(msg.header.seq)
            if truth is None:
                self.counters["truth_missing"] += 1
                dets = []
            else:
                dets = [(c, s, b) for c, s, b, _ in self._sim_model(camera, msg).detect(truth_boxes(truth, camera))]
        return dets, img, (time.perf_counter() - t0) * 1000.0

    def _sim_model(self, camera: str, msg: ColorImage) -> DetectorModel:
        m = self.sim_models.get(camera)
        if m is None or (m.w, m.h) != (msg.width, msg.height):
            import numpy as np

            tiled = self.cfg.tiling if camera != "front" else self.cfg.front_tiling
            rng = np.random.default_rng([self.cfg.sim_seed, {"front": 0, "left": 1, "right": 2}[camera]])
            m = self.sim_models[camera] = models_for(self.profile, msg.width, msg.height, tiled, rng,
                                                     self.cfg.tile_band())
        return m

    def _publish_detections(self, camera: str, msg: ColorImage, dets: list, ms: float) -> None:
        out = [Detection(COCO_IDS.get(c, -1), c, float(s), [float(v) for v in b]) for c, s, b in dets]
        self.bus.publish("crossroad/detections", VehicleDetections(
            header(msg.header.seq, camera, msg.header.stamp_ns), camera, out, self.model_name, float(ms),
            msg.width, msg.height))

    def _publish_tracks(self, camera: str, msg: ColorImage, pairs) -> None:
        tracks = []
        for t, e in pairs:
            tracks.append(Track(
                t.track_id, t.class_name, [float(v) for v in t.box], t.age_frames, _finite(e.distance_m),
                _finite(e.distance_sigma_m), _finite(e.speed_mps), _finite(e.speed_sigma_mps), bool(e.approaching),
                e.direction, _finite(e.time_to_margin_low_s if e.time_to_margin_s is None else e.time_to_margin_s),
                _finite(e.time_to_margin_sigma_s), e.source))
        self.bus.publish("crossroad/tracks", VehicleTracks(header(msg.header.seq, camera, msg.header.stamp_ns),
                                                           camera, tracks, self.cfg.tracker))

    def _intrinsics_fit(self, camera: str, msg: ColorImage) -> bool:
        """The frame's size matches the intrinsics we hold for its camera (its CameraInfo, or the
        configured defaults until one arrives). Otherwise the frame is not used: box sizes in
        another camera's pixels would give wrong distances and speeds, so the camera counts as
        silent (its data go stale: UNKNOWN) until its CameraInfo arrives."""
        intr = self.pipe.intr[camera]
        if (intr.width, intr.height) == (msg.width, msg.height):
            return True
        self.counters["frames_without_info"] += 1
        if camera not in self._warned_info:
            self._warned_info.add(camera)
            log.warning("%s frame %dx%d but the %s intrinsics are %dx%d (no CameraInfo yet?): frames unused "
                        "until its CameraInfo arrives", camera, msg.width, msg.height, camera, intr.width, intr.height)
        return False

    def process_front(self, msg: ColorImage) -> None:
        t_s = msg.header.stamp_ns * 1e-9
        self._see_stamp(t_s)
        if not self._intrinsics_fit("front", msg):
            return
        try:
            dets, img, ms = self._detect("front", msg)
            self.pipe.set_detector(True)
        except WayguideError as exc:
            self.counters["bad_frames"] += 1
            log.warning("front frame %d dropped: %s", msg.header.seq, exc)
            return
        except Exception as exc:  # the detector itself failed (onnxruntime): the decision goes UNKNOWN
            self.counters["detector_errors"] += 1
            self.pipe.set_detector(False, str(exc)[:120])
            log.exception("detector failed on the front frame")
            return
        light = None
        if img is not None:
            lights = [d for d in dets if d[0] == "traffic light"]
            if lights:
                best = max(lights, key=lambda d: d[1])
                light = read_light(img, best[2])
        tracks = self.pipe.on_front(t_s, dets, light)
        d = self.depth.take(0)
        if d is not None:
            self.last_depth = d
        depth_at = None
        if self.last_depth is not None and abs(self.last_depth.header.stamp_ns - msg.header.stamp_ns) < 100_000_000:
            try:
                dm = depth_m(self.last_depth)
                depth_at = depth_lookup(dm, dm.shape[1] / msg.width, dm.shape[0] / msg.height)
            except WayguideError as exc:
                self.counters["bad_frames"] += 1
                log.warning("depth frame unusable: %s", exc)
        rc = self.pipe.rcfg
        pairs = [(t, estimate(t, self.pipe.intr["front"], rc, t_s, "front", depth_at)) for t in tracks]
        self.counters["front_frames"] += 1
        self._publish_detections("front", msg, dets, ms)
        self._publish_tracks("front", msg, pairs)

    def process_side(self, camera: str, msg: ColorImage) -> None:
        t_s = msg.header.stamp_ns * 1e-9
        self._see_stamp(t_s)
        if not self._intrinsics_fit(camera, msg):
            return
        try:
            dets, _, ms = self._detect(camera, msg)
        except WayguideError as exc:
            self.counters["bad_frames"] += 1
            log.warning("%s frame %d dropped: %s", camera, msg.header.seq, exc)
            return
        except Exception as exc:  # detector failure: reported, decision UNKNOWN
            self.counters["detector_errors"] += 1
            self.pipe.set_detector(False, str(exc)[:120])
            log.exception("detector failed on the %s frame", camera)
            return
        pairs = self.pipe.on_side(camera, t_s, dets)
        self.counters["side_frames"] += 1
        self._publish_detections(camera, msg, dets, ms)
        self._publish_tracks(camera, msg, pairs)

    # -- decision -------------------------------------------------------------------------------
    def _control(self, now: float, wanted: str) -> None:
        last = self._control_sent
        if last is not None and last[0] == wanted and time.monotonic() - last[1] < CONTROL_REPEAT_S:
            return
        msgs = []
        if last is not None and last[0] != wanted and last[0] != "none":
            msgs.append(CameraControl(header(self._seq, SERVICE), last[0], False, SERVICE, "no longer needed"))
        others = [c for c in ("left", "right") if c != wanted]
        if wanted == "none":
            msgs += [CameraControl(header(self._seq, SERVICE), c, False, SERVICE, "no road in view") for c in others]
        else:
            msgs += [CameraControl(header(self._seq, SERVICE), c, False, SERVICE, "one side camera at a time")
                     for c in others if last is None]
            msgs.append(CameraControl(header(self._seq, SERVICE), wanted, True, SERVICE,
                                      f"traffic comes from the {wanted}"))
        for m in msgs:
            self.bus.publish("camera/control", m)
            self.counters["camera_controls"] += 1
        self._control_sent = (wanted, time.monotonic())

    def decide(self) -> None:
        now = self.now_s()
        for p in self.poses.drain():
            p: Odometry
            if p.valid:
                self.pipe.on_pose(p.header.stamp_ns * 1e-9, p.position_m, p.heading_deg)
        for ev in self.voice_events.drain():
            ev: SpeechEvent
            if self.pipe.speaker.on_voice_event(now, ev.request_id, ev.event):
                self.counters["speech_not_heard"] += 1
                log.info("voice did not say %r (%s: %s): asking again", ev.text, ev.event, ev.reason)
        o: Obstacles | None = self.obstacles.take(0)
        if o is not None:
            self.pipe.on_obstacles(o.hazards)
        out = self.pipe.step(now)
        if out.decision != self._last_decision:
            log.info("decision %s: %s", out.decision, out.reason)
            self._last_decision = out.decision
        self._control(now, out.wanted_camera)
        active = out.wanted_camera if out.wanted_camera in ("left", "right") else "none"
        self.bus.publish("crossroad/state", CrossingState(
            header(self._seq, SERVICE, int(now * 1e9)), out.decision, out.reason, out.road.road_in_view, active,
            float(out.crossing_time_s), float(out.road_width_m), float(out.sight_needed_m),
            _finite(out.sight_available_m), _finite(out.clear_for_s), _finite(out.progress_m),
            _finite(out.heading_error_deg), out.blocking_track_id))
        self._seq += 1
        self.counters["states"] += 1
        for r in out.speech:
            self.bus.publish("voice/request", r)
            self.counters["speech"] += 1
        state = "ok" if self.pipe.detector_ok and not out.degraded else "degraded"
        # The decision only (its reason changes every few frames and the heartbeat logs changes).
        # while crossing, out.degraded already names a failed detector (pipeline._crossing_blind)
        detail = out.decision if state == "ok" else (out.degraded or self.pipe.detector_error)
        self.heartbeat.set(state, detail)

    def run(self, stop: StopFlag) -> None:
        next_decision = time.monotonic()
        while not stop.is_set():
            did = False
            f = self.frames["front"].take(0)
            if f is not None:
                self.process_front(f)
                did = True
            wanted = self.pipe.wanted_camera
            for cam in ("left", "right"):
                s = self.frames[cam].take(0)
                if s is None:
                    continue
                if cam == wanted or (self.pipe.mode != "deciding" and cam == self.pipe.road.camera):
                    self.process_side(cam, s)
                    did = True
                else:
                    self.counters["side_frames_ignored"] += 1
            if time.monotonic() >= next_decision:
                self.decide()
                next_decision = time.monotonic() + self.cfg.decision_period_s
            if not did:
                stop.wait(IDLE_WAIT_S)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="wayguide crossroad", description="vehicle detection and crossing decision")
    add_bus_arguments(ap)
    ap.add_argument("--detector", choices=["yolo", "sim"], help="yolo (real model) or sim (detector model on sim/truth)")
    ap.add_argument("--model", dest="model_path", help="ONNX model path (a larger YOLOX export works)")
    ap.add_argument("--tracker", choices=["bytetrack", "nearest_x"])
    ap.add_argument("--ranging", choices=["pinhole", "paper_area"])
    ap.add_argument("--tiling", action=argparse.BooleanOptionalAction, default=None)
    ap.add_argument("--road-width-m", type=float)
    ap.add_argument("--lanes", type=int)
    ap.add_argument("--speed-limit-kmh", type=float)
    ap.add_argument("--one-way", dest="road_one_way", action=argparse.BooleanOptionalAction, default=None,
                    help="the road is one-way (without it CROSS is never said: one side camera sees one way)")
    ap.add_argument("--walking-speed-mps", type=float)
    ap.add_argument("--threads", type=int)
    ap.add_argument("--log-level", default=None)
    return ap


@entry_point
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level)
    keys = ("detector", "model_path", "tracker", "ranging", "tiling", "road_width_m", "lanes", "speed_limit_kmh",
            "road_one_way", "walking_speed_mps", "threads")
    cfg = load_section(CrossroadConfig, "crossroad", config_path(args.config), {k: getattr(args, k) for k in keys})
    stop = StopFlag()
    stop.install()
    bus = ZenohBus(bus_config_from_args(args))
    try:
        node = CrossroadNode(bus, cfg)
        node.wire()
        alive = bus.declare_alive(SERVICE)
        node.heartbeat.start()
        log.info("crossroad running: detector %s, tracker %s, ranging %s, road %.1f m, limit %.0f km/h",
                 cfg.detector, cfg.tracker, cfg.ranging, cfg.road_width_m, cfg.speed_limit_kmh)
        node.run(stop)
        node.heartbeat.stop()
        undeclare = getattr(alive, "undeclare", None)
        if callable(undeclare):
            undeclare()
    finally:
        bus.close()
    return 0
