"""Crossroad over real Zenoh: a simulated crossing, from the road being seen to the far kerb.

The test process plays capture and the walker: it publishes front frames + info, the right or
left side frames only while ``camera/control`` has enabled them (as capture does), ``sim/truth``
with the true vehicle boxes of every camera (same ``seq`` as the frames) and ``odometry/pose``
of a walker who waits at the kerb, starts one second after the first CROSS and veers off the
line half way. The crossroad service runs as a subprocess with ``--detector sim`` (true boxes go
through the measured detector model, never straight to the tracker).

The rendered replay (capture replaying a ``wayguide sim`` crossing, the walker's timing fixed
in the recording) is ``test_crossroad_sim_replay.py``. This one keeps what a recording can not
do: the walker reacts to CROSS (closed loop), and the paper's 640x480 60 deg webcams, with which
YOLOX-Nano reliably sees a car only to ~8 m, so the right answer on any road is UNKNOWN, never
CROSS (tested below). The crossing here uses a 1920x1080 side camera with a 30 deg lens and band
tiling (reliable to ~90 m) on a 2-lane one-way (``--one-way``) 20 km/h road.
"""

from __future__ import annotations

import math
import threading
import time

import cv2
import numpy as np
import pytest

from schemas.messages import CameraControl, CameraInfo, ColorImage, Header, Odometry, SimTruth
from services.crossroad.ranging import Intrinsics
from services.crossroad.scenarios import Camera, Vehicle, vehicle_box

pytestmark = pytest.mark.integration

FRONT = Intrinsics(640, 480, 386.0, 386.0, 320.0, 240.0)
SIDE = Intrinsics.from_fov(1920, 1080, 30.0)
PAPER_SIDE = Intrinsics.from_fov(640, 480, 60.0)
RATE_HZ = 10.0
KMH = 1 / 3.6
ROAD = dict(lanes=2, width=7.0, kerb=0.5, limit_kmh=20.0)


def _jpeg(w: int, h: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", np.full((h, w, 3), 90, np.uint8))
    assert ok
    return buf.tobytes()


def vehicles() -> list[Vehicle]:
    """Traffic from the right (moving left): one car in the far lane passes the front view at
    ~4 s (the road is seen), one in the near lane arrives at ~12 s (WAIT), then a long gap."""
    v = 20.0 * KMH
    y1, y2 = ROAD["kerb"] + 1.75, ROAD["kerb"] + 5.25
    return [
        Vehicle(1, "car", 1, y2, v * 4.0, -v, 4.5, 1.8, 1.5),
        Vehicle(2, "car", 0, y1, v * 12.0, -v, 4.5, 1.8, 1.5),
        Vehicle(3, "car", 0, y1, v * 70.0, -v, 4.5, 1.8, 1.5),
    ]


class Walker:
    """Stands at the kerb; walks across at 1.1 m/s from ``start_s``, veering 25 deg after 2 m."""

    def __init__(self) -> None:
        self.start_s: float | None = None
        self.x, self.y, self.heading = 0.0, 0.0, 0.0  # heading: deg from +y, + = to the right

    def pose(self, t: float, dt: float) -> None:
        if self.start_s is None or t < self.start_s:
            return
        if self.y > 2.0:
            self.heading = min(25.0, self.heading + 30.0 * dt)
        a = math.radians(self.heading)
        self.x += 1.1 * dt * math.sin(a)
        self.y += 1.1 * dt * math.cos(a)


def clip(box, intr):
    x1, y1, x2, y2 = box
    c = (max(0.0, x1), max(0.0, y1), min(float(intr.width), x2), min(float(intr.height), y2))
    return list(c) if c[2] - c[0] >= 1 and c[3] - c[1] >= 1 else None


class FakeCapture:
    """Publishes what capture + odometry would, honouring camera/control."""

    def __init__(self, bus, side: Intrinsics, duration_s: float) -> None:
        self.bus = bus
        self.side = side
        self.duration_s = duration_s
        self.enabled: dict[str, bool] = {"left": False, "right": False}
        self.controls: list[CameraControl] = []
        self.truth_log: list[tuple[float, float]] = []  # (t, min time to zone)
        self.walker = Walker()
        self.vehicles = vehicles()
        self.cams = {"front": Camera("front", FRONT, 0.0), "left": Camera("left", side, -80.0),
                     "right": Camera("right", side, 80.0)}
        self.jpeg = {"front": _jpeg(FRONT.width, FRONT.height), "side": _jpeg(side.width, side.height)}
        self.t0_ns = 0
        self.stop = threading.Event()
        self.t = 0.0
        bus.subscribe("camera/control", self._on_control)
        self.thread = threading.Thread(target=self.run, daemon=True)

    def _on_control(self, _key, msg: CameraControl) -> None:
        self.controls.append(msg)
        self.enabled[msg.camera] = msg.enable

    def info(self, seq: int, stamp: int, cam: str, k: Intrinsics) -> CameraInfo:
        return CameraInfo(Header(seq, stamp, cam), cam, k.width, k.height, k.fx_px, k.fy_px, k.cx_px, k.cy_px)

    def run(self) -> None:
        dt = 1.0 / RATE_HZ
        self.t0_ns = time.time_ns()
        t_wall0 = time.monotonic()
        seq = 0
        while not self.stop.is_set() and self.t < self.duration_s:
            t = self.t
            stamp = self.t0_ns + int(t * 1e9)
            self.walker.pose(t, dt)
            cam_world = np.array([self.walker.x, self.walker.y])
            vehicles = []
            for v in self.vehicles:
                boxes, occl = {}, {}
                for name, cam in self.cams.items():
                    # the cameras move with the walker: shift the vehicle instead
                    shifted = Vehicle(v.vid, v.class_name, v.lane, v.y_m - cam_world[1], v.x0_m - cam_world[0],
                                      v.speed_mps, v.length_m, v.width_m, v.height_m)
                    r = vehicle_box(shifted, t, cam)
                    boxes[name] = clip(r[0], cam.intr) if r else None
                    occl[name] = 0.0 if r else None
                vehicles.append({"id": str(v.vid), "class": v.class_name, "boxes_px": boxes, "occluded": occl})
            tz = min(v.time_to_zone(t, 2.0) for v in self.vehicles)
            self.truth_log.append((t, tz))
            hdr = Header(seq, stamp, "front_color_optical")
            self.bus.publish("sim/truth", SimTruth(hdr, "crossroad-test", [self.walker.x, self.walker.y, 1.6],
                                                   [0, 0, 0, 1], self.walker.y, [], vehicles, []))
            if seq % 10 == 0:
                self.bus.publish("camera/front/info", self.info(seq, stamp, "front", FRONT))
                for cam in ("left", "right"):
                    self.bus.publish(f"camera/{cam}/info", self.info(seq, stamp, cam, self.side))
            self.bus.publish("camera/front/color", ColorImage(hdr, FRONT.width, FRONT.height, "jpeg",
                                                              self.jpeg["front"]))
            for cam in ("left", "right"):
                if self.enabled[cam]:
                    self.bus.publish(f"camera/{cam}/color", ColorImage(Header(seq, stamp, cam), self.side.width,
                                                                        self.side.height, "jpeg", self.jpeg["side"]))
            # Odometry: x right, z forward (y down), heading + to the right.
            self.bus.publish("odometry/pose", Odometry(Header(seq, stamp, "odom"), [self.walker.x, 0.0, self.walker.y],
                                                       [0, 0, 0, 1], self.walker.y, self.walker.heading, "test", "",
                                                       1.0, True))
            seq += 1
            self.t += dt
            sleep = t_wall0 + self.t - time.monotonic()
            if sleep > 0:
                time.sleep(sleep)


def crossroad_args(tiling: bool) -> list[str]:
    args = ["--detector", "sim", "--road-width-m", str(ROAD["width"]), "--lanes", str(ROAD["lanes"]),
            "--speed-limit-kmh", str(ROAD["limit_kmh"]), "--one-way"]
    return args + (["--tiling"] if tiling else [])


def states_of(col) -> list:
    return col.decoded("crossroad/state")


def test_crossing_wait_cross_follow_veer_arrive(spawn_service, bus_client, zenoh_port):
    from tests.integration.conftest import Collector, wait_for

    bus = bus_client(zenoh_port)
    states = Collector(bus, "crossroad/state")
    tracks = Collector(bus, "crossroad/tracks")
    voice = Collector(bus, "voice/request")
    env = {"WAYGUIDE_CROSSROAD_TILE_BAND_TOP": "0.35", "WAYGUIDE_CROSSROAD_TILE_BAND_BOTTOM": "0.65"}
    svc = spawn_service("crossroad", crossroad_args(tiling=True), zenoh_port, env=env)
    svc.wait_alive(bus, "crossroad")
    cap = FakeCapture(bus, SIDE, duration_s=34.0)

    def on_state(_k, msg) -> None:
        if msg.decision == "CROSS" and cap.walker.start_s is None:
            cap.walker.start_s = cap.t + 1.0  # the user reacts in a second

    bus.subscribe("crossroad/state", on_state)
    cap.thread.start()
    try:
        assert wait_for(lambda: any(s.decision == "ARRIVED" for s in states_of(states)), 38.0), \
            f"no ARRIVED; decisions: {[(s.decision, s.reason) for s in states_of(states)][-15:]}\n{svc.output()[-3000:]}"
    finally:
        cap.stop.set()
        cap.thread.join(5)
    seq = states_of(states)
    decisions = [s.decision for s in seq]
    prev = None
    for s_ in seq:
        if (s_.decision, s_.reason) != prev:
            print(f"{(s_.header.stamp_ns - cap.t0_ns) * 1e-9:6.1f} {s_.decision} {s_.reason}")
            prev = (s_.decision, s_.reason)
    # The right camera (traffic comes from the right) was enabled, the left one never.
    assert any(c.camera == "right" and c.enable for c in cap.controls), cap.controls
    assert not any(c.camera == "left" and c.enable for c in cap.controls)
    # WAIT while the near car comes, then CROSS, then CROSSING, then ARRIVED, in that order.
    first = {d: decisions.index(d) for d in ("WAIT", "CROSS", "CROSSING", "ARRIVED") if d in decisions}
    assert set(first) == {"WAIT", "CROSS", "CROSSING", "ARRIVED"}, decisions
    assert first["WAIT"] < first["CROSS"] < first["CROSSING"] < first["ARRIVED"]
    waits = [s for s in seq if s.decision == "WAIT"]
    assert any("car from the right" in s.reason for s in waits), [s.reason for s in waits]
    # CROSS only when no vehicle reaches the margin within the crossing time (truth at that time).
    cross_stamps = [s.header.stamp_ns for s in seq if s.decision == "CROSS"]
    ct = ROAD["width"] / 0.9
    for stamp in cross_stamps:
        t = (stamp - cap.t0_ns) * 1e-9
        tz = min((abs(tt - t), z) for tt, z in cap.truth_log)[1]
        assert tz > ct, f"CROSS at t={t:.1f} s with a vehicle {tz:.1f} s away (crossing takes {ct:.1f} s)"
    # The near car (id 2) was not judged clear: CROSS came after it passed (~12 s).
    t_cross = (cross_stamps[0] - cap.t0_ns) * 1e-9
    assert t_cross > 12.0
    # Stable tracking: one track id follows the approaching car on the right camera for many frames.
    right = [m for m in tracks.decoded("crossroad/tracks") if m.camera == "right"]
    ids = {}
    for m in right:
        for tr in m.tracks:
            if tr.approaching and tr.speed_mps is not None:
                ids[tr.track_id] = ids.get(tr.track_id, 0) + 1
    summary = [(m.header.seq, [(t.track_id, t.approaching, t.speed_mps, t.distance_m) for t in m.tracks])
               for m in right][:60]
    assert ids and max(ids.values()) >= 15, (ids, len(right), summary, svc.output()[-2000:])
    best = max(ids, key=ids.get)
    speeds = [tr.speed_mps for m in right for tr in m.tracks if tr.track_id == best and tr.speed_mps is not None]
    assert np.median(speeds) == pytest.approx(20 * KMH, rel=0.35)
    # Followed across: progress grows, a veer warning was spoken, far side announced.
    progress = [s.progress_m for s in seq if s.decision == "CROSSING" and s.progress_m is not None]
    assert progress and max(progress) > 4.0
    texts = [r.text for r in voice.decoded("voice/request")]
    assert any(t.startswith("Wait.") for t in texts), texts
    assert any(t.startswith("Cross now") for t in texts), texts
    assert any(t.startswith("Veering right") for t in texts), texts
    assert any("other side" in t for t in texts), texts
    assert svc.running()


def test_paper_webcams_never_cross(spawn_service, bus_client, zenoh_port):
    """With the simulator's 640x480 60 deg webcams the car is reliably seen only to ~8 m: the
    service must say it cannot judge, and never CROSS, even in the long gap."""
    from tests.integration.conftest import Collector, wait_for

    bus = bus_client(zenoh_port)
    states = Collector(bus, "crossroad/state")
    svc = spawn_service("crossroad", crossroad_args(tiling=False), zenoh_port)
    svc.wait_alive(bus, "crossroad")
    cap = FakeCapture(bus, PAPER_SIDE, duration_s=16.0)
    cap.thread.start()
    try:
        assert wait_for(lambda: any("far enough" in s.reason for s in states_of(states)), 20.0), \
            sorted({(s.decision, s.reason) for s in states_of(states)})
    finally:
        cap.stop.set()
        cap.thread.join(5)
    seq = states_of(states)
    assert not any(s.decision == "CROSS" for s in seq)
    unknown = [s for s in seq if s.decision == "UNKNOWN" and "far enough" in s.reason]
    assert unknown[0].sight_available_m < 15 < unknown[0].sight_needed_m
