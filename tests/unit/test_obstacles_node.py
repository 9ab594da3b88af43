"""The node on a FakeBus: messages in, Obstacles / SpeechRequest / labels out; degraded inputs."""

import numpy as np
import pytest

from schemas import images
from schemas.messages import CameraInfo, ImuBatch
from services.obstacles.config import ObstaclesConfig
from services.obstacles.node import ObstaclesNode
from services.obstacles.synth import D455_640, Scene, accel_at_rest, camera_pose, render_depth
from wayguide.bus import FakeBus, FakeNetwork
from wayguide.node import header

FRAME_NS = 33_333_333


def info_msg():
    g = D455_640
    return CameraInfo(header(0, "camera_front", 0), "front", g.width, g.height, g.fx_px, g.fy_px, g.cx_px, g.cy_px,
                      depth_units_m=0.001)


@pytest.fixture
def rig(tmp_path):
    net = FakeNetwork()
    service_bus, feeder = FakeBus("wg0", net), FakeBus("wg0", net)
    got = {"obstacles/hazards": [], "voice/request": [], "obstacles/labels": []}
    for suffix in got:
        feeder.subscribe(suffix, lambda k, m, s=suffix: got[s].append(m))
    cfg = ObstaclesConfig(calibration_dir=str(tmp_path), camera_height_m=1.6, publish_labels=True)
    node = ObstaclesNode(service_bus, cfg)
    node.start()
    yield node, feeder, got
    node.stop()


def feed(node, feeder, depth_m, T, k, imu=True, info=True):
    stamp = 1_000_000_000 + k * FRAME_NS
    if info:
        feeder.publish("camera/front/info", info_msg())
    if imu:
        a = accel_at_rest(T).tolist()
        feeder.publish("camera/front/imu", ImuBatch(header(k, "imu", stamp), [stamp - 5_000_000, stamp],
                                                    [a, a], [[0.0, 0, 0], [0.0, 0, 0]]))
    raw = np.round(depth_m * 1000).astype(np.uint16)
    feeder.publish("camera/front/depth", images.depth_msg(header(k, "camera_front", stamp), raw, 0.001))
    node.step(node.depth_box.take(0))


def test_box_ahead_gives_obstacles_and_urgent_speech(rig):
    node, feeder, got = rig
    T = camera_pose(0, 0, 1.6, 0, 40, 2)
    depth = render_depth(Scene(boxes=[(-0.25, 0.25, 1.2, 1.5, 0, 0.4)]), T)
    for k in range(4):
        feed(node, feeder, depth, T, k)
    last = got["obstacles/hazards"][-1]
    assert last.status == "ok" and last.floor_visible
    hz = [h for h in last.hazards if h.sector == "ahead"]
    assert hz and hz[0].kind == "obstacle" and hz[0].distance_m == pytest.approx(1.2, abs=0.06)
    assert got["obstacles/hazards"][0].hazards == []  # one frame does not raise a warning
    speech = got["voice/request"]
    assert len(speech) == 1  # said once, not every frame
    assert speech[0].priority == "urgent" and speech[0].key == "obstacles:ahead:obstacle"
    assert speech[0].text.startswith("Stop. Obstacle ahead")
    assert images.mask_array(got["obstacles/labels"][-1]).shape == (480, 640)


def test_missing_imu_and_info_are_reported_never_clear(rig):
    node, feeder, got = rig
    T = camera_pose(0, 0, 1.6, 0, 35, 0)
    depth = render_depth(Scene(), T)
    feed(node, feeder, depth, T, 0, imu=False, info=False)
    first = got["obstacles/hazards"][-1]
    assert first.status == "no_depth" and not first.floor_visible and first.clear_ahead_m is None
    feed(node, feeder, depth, T, 1, imu=False)
    assert got["obstacles/hazards"][-1].status == "no_imu"
    feed(node, feeder, depth, T, 2)
    assert got["obstacles/hazards"][-1].status == "ok"
    # The IMU stops: after imu_stale_s the frames say so and still use the depth.
    for k in range(3, 3 + 12):
        feed(node, feeder, depth, T, k, imu=False)
    last = got["obstacles/hazards"][-1]
    assert last.status == "imu_stale" and last.floor_visible and "IMU stale" in last.detail


def test_bad_depth_frame_is_dropped_and_the_node_goes_on(rig):
    node, feeder, got = rig
    feeder.publish("camera/front/info", info_msg())
    small = images.depth_msg(header(0, "camera_front", 1), np.zeros((10, 10), np.uint16), 0.001)
    feeder.publish("camera/front/depth", small)
    node.step(node.depth_box.take(0))
    assert got["obstacles/hazards"][-1].status == "no_depth"
    assert node.counters["errors"] == 1
    feeder.put_raw("wayguide/wg0/camera/front/depth", b"\x00garbage")  # malformed: the bus drops it
    assert node.depth_box.take(0) is None
    T = camera_pose(0, 0, 1.6, 0, 35, 0)
    feed(node, feeder, render_depth(Scene(), T), T, 1)
    assert got["obstacles/hazards"][-1].status == "ok"


def test_calibrate_stores_the_height(tmp_path):
    net = FakeNetwork()
    bus, feeder = FakeBus("wg0", net), FakeBus("wg0", net)
    cfg = ObstaclesConfig(calibration_dir=str(tmp_path), user="dana")
    node = ObstaclesNode(bus, cfg, calibrate=True)
    node.start()
    assert not node.calibrated
    T = camera_pose(0, 0, 1.58, 0, 85, 1)
    feed(node, feeder, render_depth(Scene(), T), T, 0)
    assert node.calibrated and node.height_m == pytest.approx(1.58, abs=0.01)
    assert (tmp_path / "dana.json").is_file()
    node.stop()


def test_uncalibrated_user_gets_a_height_from_walking_fits(tmp_path):
    from services.obstacles.calibration import ADOPT_SPAN_S

    WALKING_CALIBRATION_FITS = int(ADOPT_SPAN_S * 30)  # frames at 30 fps

    net = FakeNetwork()
    bus, feeder = FakeBus("wg0", net), FakeBus("wg0", net)
    got = []
    feeder.subscribe("obstacles/hazards", lambda k, m: got.append(m))
    node = ObstaclesNode(bus, ObstaclesConfig(calibration_dir=str(tmp_path), user="erin", user_height_m=1.9))
    node.start()
    T = camera_pose(0, 0, 1.55, 0, 35, 2)
    depth = render_depth(Scene(), T)
    feed(node, feeder, depth, T, 0)
    assert got[-1].status == "uncalibrated"
    for k in range(1, WALKING_CALIBRATION_FITS + 2):
        feed(node, feeder, depth, T, k, info=False)
    assert node.calibrated and node.height_m == pytest.approx(1.55, abs=0.01)
    assert got[-1].status == "ok" and (tmp_path / "erin.json").is_file()
    node.stop()


def test_stale_stored_calibration_is_said_not_kept_silently(tmp_path, caplog):
    # Another user's (or an old) calibration: stored 1.62 m, the camera is at 1.50 m. The floor
    # clearly seen under the feet wins (no 12 cm "obstacle" everywhere), every frame says that the
    # floor disagrees with the calibration, and the node warns that the calibration may be stale.
    import json

    from services.obstacles import calibration as cal

    (tmp_path / "fay.json").write_text(json.dumps({"user": "fay", "camera_height_m": 1.62, "method": "looking_down",
                                                   "updated_unix_s": 0.0, "samples": 1}))
    net = FakeNetwork()
    bus, feeder = FakeBus("wg0", net), FakeBus("wg0", net)
    got = []
    feeder.subscribe("obstacles/hazards", lambda k, m: got.append(m))
    node = ObstaclesNode(bus, ObstaclesConfig(calibration_dir=str(tmp_path), user="fay"))
    node.start()
    assert node.calibrated and node.height_m == 1.62
    T = camera_pose(0, 0, 1.50, 0, 45, 1)
    depth = render_depth(Scene(), T)
    with caplog.at_level("WARNING"):
        for k in range(int(cal.ADOPT_SPAN_S * 30) + 2):
            feed(node, feeder, depth, T, k, info=(k == 0))
    assert all(m.hazards == [] for m in got)
    assert all("calibrated height" in m.detail and "measured floor" in m.detail for m in got)
    assert any("may be stale" in r.getMessage() for r in caplog.records)
    assert node.heartbeat.state == "degraded" and "stale" in node.heartbeat.detail
    node.stop()


def test_walking_up_to_a_kerb_with_odometry_says_stop_at_the_kerb(rig):
    # odometry/pose on the bus: the kerb's edge leaves the view ~1.6 m before it; the node carries
    # it over by the distance walked, so "Stop. Step down ahead" comes before the user is at the
    # edge (urgent below 1.5 m) and the distance said at the kerb is the real one, not 1.5 m.
    from schemas.messages import Odometry

    node, feeder, got = rig
    scene = Scene(step_y_m=3.0, step_depth_m=0.14)
    y, k = 0.6, 0
    while y < 2.65:
        T = camera_pose(0, y, 1.6, 0, 12.0, 1.0)
        stamp = 1_000_000_000 + k * FRAME_NS
        feeder.publish("odometry/pose", Odometry(header(k, "odometry", stamp), [0.0, y - 0.6, 0.0], [0, 0, 0, 1],
                                                 y - 0.6, 0.0, "sim", "", 1.0, True))
        feed(node, feeder, render_depth(scene, T), T, k)
        k += 1
        y += 1.2 * FRAME_NS * 1e-9
    assert node.counters["poses"] == k
    last = got["obstacles/hazards"][-1]
    drop = [h for h in last.hazards if h.sector == "ahead" and h.kind == "drop_off"]
    assert drop and drop[0].distance_m < 0.6, last  # the edge is 0.35 m ahead
    urgent = [r for r in got["voice/request"] if r.priority == "urgent" and r.key == "obstacles:ahead:drop_off"]
    assert urgent and urgent[-1].text.startswith("Stop. Step down ahead")
    assert urgent[-1].magnitude <= node.cfg.urgent_distance_m


def test_calibration_storage_that_cannot_be_written_loses_no_frame(tmp_path, monkeypatch, caplog):
    # read-only or full storage: the measured height is used, calibrating ends, the heartbeat says so
    import errno

    net = FakeNetwork()
    bus, feeder = FakeBus("wg0", net), FakeBus("wg0", net)
    got = []
    feeder.subscribe("obstacles/hazards", lambda k, m: got.append(m))
    node = ObstaclesNode(bus, ObstaclesConfig(calibration_dir=str(tmp_path), user="gil"), calibrate=True)
    node.start()

    def read_only(_cal):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(node.store, "save", read_only)
    T = camera_pose(0, 0, 1.58, 0, 85, 1)
    with caplog.at_level("ERROR"):
        feed(node, feeder, render_depth(Scene(), T), T, 0)
        feed(node, feeder, render_depth(Scene(), T), T, 1)
        node._save(node.store.save, None)  # a later save failing too is not logged again
    assert len(got) == 2  # both frames published
    assert node.calibrated and not node.calibrating and node.height_m == pytest.approx(1.58, abs=0.01)
    assert node.heartbeat.state == "degraded" and "calibration not saved" in node.heartbeat.detail
    assert sum("not saved" in r.getMessage() for r in caplog.records) == 1
    node.stop()


def test_no_depth_for_a_while_is_published_as_no_depth_never_silence(rig):
    # the camera stops: silence would let the voice's hazard tone go stale (heard as "clear")
    from services.obstacles.node import NO_DEPTH_AFTER_S, NO_DEPTH_REPEAT_S

    node, feeder, got = rig
    T = camera_pose(0, 0, 1.6, 0, 35, 0)
    feed(node, feeder, render_depth(Scene(), T), T, 0)
    assert got["obstacles/hazards"][-1].status == "ok" and node.heartbeat.state == "ok"
    n, t0 = len(got["obstacles/hazards"]), node._last_depth_s
    node.check_depth(t0 + 0.5 * NO_DEPTH_AFTER_S)
    assert len(got["obstacles/hazards"]) == n  # one late frame is not "no depth"
    for dt in (0.0, 0.5 * NO_DEPTH_REPEAT_S, NO_DEPTH_REPEAT_S):
        node.check_depth(t0 + NO_DEPTH_AFTER_S + dt)
    late = got["obstacles/hazards"][n:]
    assert len(late) == 2  # every NO_DEPTH_REPEAT_S, not every idle wake-up
    assert all(m.status == "no_depth" and not m.floor_visible and m.clear_ahead_m is None for m in late)
    assert node.heartbeat.state == "degraded" and "no depth frame" in node.heartbeat.detail
    feed(node, feeder, render_depth(Scene(), T), T, 1)  # depth is back
    assert got["obstacles/hazards"][-1].status == "ok" and node.heartbeat.state == "ok"


def test_the_worker_publishes_no_depth_while_no_frame_comes(rig, monkeypatch):
    import threading
    import time

    import services.obstacles.node as mod
    from wayguide.node import StopFlag

    monkeypatch.setattr(mod, "FRAME_WAIT_S", 0.01)
    monkeypatch.setattr(mod, "NO_DEPTH_AFTER_S", 0.05)
    monkeypatch.setattr(mod, "NO_DEPTH_REPEAT_S", 0.02)
    monkeypatch.setattr(mod, "NO_DEPTH_STARTUP_S", 0.1)
    node, feeder, got = rig
    stop = StopFlag()
    worker = threading.Thread(target=node.run, args=(stop,), daemon=True)
    worker.start()
    deadline = time.monotonic() + 5.0
    while not got["obstacles/hazards"] and time.monotonic() < deadline:
        time.sleep(0.01)
    stop.set()
    worker.join(timeout=2.0)
    assert got["obstacles/hazards"] and got["obstacles/hazards"][0].status == "no_depth"
