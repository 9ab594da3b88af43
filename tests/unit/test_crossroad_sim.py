"""Detector model (measured profile), scenario kinematics, evaluation and the node on a FakeBus."""

import math

import numpy as np
import pytest

from schemas.messages import CameraInfo, ColorImage, Header, SimTruth, SpeechEvent
from services.crossroad.config import CrossroadConfig
from services.crossroad.detector_model import (DetectorModel, TrueBox, load_profile, reliable_range_m,
                                               size_profile)
from services.crossroad.evaluate import SETUPS, run_scenario, summarize
from services.crossroad.ranging import Intrinsics
from services.crossroad.scenarios import Camera, Vehicle, make_scenario, true_boxes, vehicle_box
from wayguide.bus import FakeBus, FakeNetwork


@pytest.fixture(scope="module")
def profile():
    return load_profile()


def test_profile_was_measured_on_real_images_and_is_monotone_enough(profile):
    assert "dog.jpg" in profile["method"] and profile["model"] == "yolox_nano"
    for mode in ("letterbox", "tiled"):
        sp = size_profile(profile, mode, "car")
        assert sp.recall_at(4) == 0.0 and sp.recall_at(300) >= 0.95
        assert 20 <= sp.reliable_input_px() <= 120


def test_detector_model_reproduces_the_measured_recall(profile):
    sp = size_profile(profile, "letterbox", "car")
    rng = np.random.default_rng(1)
    for h_native in (60, 90, 150):
        found = 0
        n = 400
        for i in range(n):
            m = DetectorModel(sp, 640, 480, False, rng)  # fresh latent per object
            box = (100, 100, 100 + 2.4 * h_native, 100 + h_native)
            found += bool([d for d in m.detect([TrueBox(i, "car", box)]) if d[3] == i])
        want = sp.recall_at(h_native * 416 / 640)
        assert found / n == pytest.approx(want, abs=0.08)
    # Occluded or tiny boxes are missed; detections keep the true id for evaluation.
    m = DetectorModel(sp, 640, 480, False, rng)
    assert not [d for d in m.detect([TrueBox(1, "car", (0, 0, 300, 200), visible_fraction=0.2)]) if d[3] == 1]
    assert not [d for d in m.detect([TrueBox(1, "car", (0, 0, 10, 5))]) if d[3] == 1]


def test_reliable_range_follows_pixel_size(profile):
    lb = size_profile(profile, "letterbox", "car")
    tl = size_profile(profile, "tiled", "car")
    webcam = reliable_range_m(lb, 554.3, 640, 480, False, 1.4)
    tele = reliable_range_m(tl, Intrinsics.from_fov(1920, 1080, 30).fy_px, 1920, 1080, True, 1.4)
    assert 4.0 < webcam < 15.0  # the paper's webcams: a car is reliably seen only to ~8 m
    assert tele > 5 * webcam


def test_vehicle_projection_and_time_to_zone():
    cam = Camera("left", Intrinsics.from_fov(640, 480, 60), -90.0)
    v = Vehicle(1, "car", 0, 2.25, -30.0, 10.0, 4.5, 1.8, 1.5)  # 30 m to the left, coming at 10 m/s
    box, z = vehicle_box(v, 0.0, cam)
    assert z == pytest.approx(30.0 - 0.0, abs=0.5)
    assert box[3] - box[1] == pytest.approx(554.3 * 1.5 / 30.0, rel=0.1)
    assert v.time_to_zone(0.0, 2.0) == pytest.approx(2.8)
    assert v.time_to_zone(3.0, 2.0) == 0.0  # in the zone
    assert math.isinf(v.time_to_zone(10.0, 2.0))  # passed
    sc = make_scenario(3)
    assert 1 <= sc.lanes <= 4 and sc.vehicles and sc.road_type
    assert make_scenario(3).vehicles[0].x0_m == sc.vehicles[0].x0_m  # seeded
    tb = true_boxes(sc.vehicles, 5.0, Camera("front", Intrinsics(640, 480, 386, 386, 320, 240), 0.0))
    assert all(0 <= b.visible_fraction <= 1 for b in tb)


def test_evaluation_runs_and_reports_safety(profile):
    results = [run_scenario(s, profile, SETUPS["tele_band"], duration_s=15.0) for s in (11, 12)]
    s = summarize(results)
    for key in ("scenarios", "false_cross", "false_cross_cases", "safe_gaps_used_pct", "unknown_pct",
                "per_road_type"):
        assert key in s
    assert s["scenarios"] == 2 and s["false_cross"] == 0


def test_node_on_fake_bus_enables_the_side_camera_and_decides(profile):
    from services.crossroad.node import CrossroadNode, truth_boxes

    net = FakeNetwork()
    bus, probe = FakeBus("wg0", net), FakeBus("wg0", net)
    got = {"control": [], "state": [], "det": [], "speech": []}
    probe.subscribe("voice/request", lambda k, m: got["speech"].append(m))
    probe.subscribe("camera/control", lambda k, m: got["control"].append(m))
    probe.subscribe("crossroad/state", lambda k, m: got["state"].append(m))
    probe.subscribe("crossroad/detections", lambda k, m: got["det"].append(m))
    node = CrossroadNode(bus, CrossroadConfig(detector="sim"))
    node.wire()
    img = np.zeros((480, 640, 3), np.uint8).tobytes()
    base = 1_000_000_000_000
    for k in range(20):
        stamp = base + k * 100_000_000
        x1 = 500 - 25 * k  # a side-on car moving left across the front view
        veh = [{"id": "7", "class": "car", "boxes_px": {"front": [x1, 200, x1 + 200, 280]}, "occluded": {"front": 0.0}}]
        hdr = Header(k, stamp, "front")
        probe.publish("sim/truth", SimTruth(hdr, "t", [0, 0, 0], [0, 0, 0, 1], 0.0, [], veh, []))
        probe.publish("camera/front/info", CameraInfo(hdr, "front", 640, 480, 386, 386, 320, 240))
        probe.publish("camera/front/color", ColorImage(hdr, 640, 480, "bgr8", img))
        node.process_front(node.frames["front"].take(0))
        node.decide()
    assert truth_boxes(SimTruth(hdr, "t", [0, 0, 0], [0, 0, 0, 1], 0.0, [], veh, []), "front")
    assert any(c.camera == "right" and c.enable for c in got["control"])
    assert got["det"] and got["det"][-1].model == "sim-detector-model"
    # The right camera has sent nothing yet: the service can not judge, and says so.
    assert got["state"][-1].decision == "UNKNOWN" and "right camera" in got["state"][-1].reason
    # Voice could not say it (expired behind other speech): the node asks for it again.
    said = got["speech"][-1]
    assert said.key == "crossroad:decision" and "cannot judge" in said.text
    probe.publish("voice/event", SpeechEvent(Header(0, stamp, "voice"), said.request_id, "expired", said.text,
                                             said.priority, said.category, "ttl ran out"))
    node.decide()
    assert got["speech"][-1].text == said.text and got["speech"][-1].request_id != said.request_id
    assert node.counters["speech_not_heard"] == 1
    # Malformed input does not crash it: a frame with no truth gives no detections.
    probe.publish("camera/front/color", ColorImage(Header(99, base + 3_000_000_000, "front"), 640, 480, "bgr8", img))
    node.process_front(node.frames["front"].take(0))
    assert node.counters["truth_missing"] == 1


def test_node_runs_the_real_model_on_a_real_frame():
    import cv2

    from services.crossroad.detector_model import shared_dir
    from services.crossroad.node import CrossroadNode

    net = FakeNetwork()
    bus, probe = FakeBus("wg0", net), FakeBus("wg0", net)
    got = []
    probe.subscribe("crossroad/detections", lambda k, m: got.append(m))
    node = CrossroadNode(bus, CrossroadConfig(detector="yolo"))
    node.wire()
    img = cv2.resize(cv2.imread(str(shared_dir() / "data" / "images" / "dog.jpg")), (640, 480))
    ok, jpg = cv2.imencode(".jpg", img)
    probe.publish("camera/front/color", ColorImage(Header(0, 1_000_000_000, "front"), 640, 480, "jpeg", jpg.tobytes()))
    node.process_front(node.frames["front"].take(0))
    names = {d.class_name for d in got[0].detections}
    assert "bicycle" in names and names & {"car", "truck"}
    assert got[0].model == "yolox_nano" and got[0].inference_ms > 0
