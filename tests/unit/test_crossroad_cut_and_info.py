"""Crossroad fixes found by the rendered replay: cut boxes, lost far detections, lost cars'
speed, and frames whose size does not match their camera's intrinsics."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.messages import CameraInfo, ColorImage, Header
from services.crossroad.config import CrossroadConfig
from services.crossroad.decision import DecisionConfig, DecisionInputs, LostView, decide
from services.crossroad.pipeline import CrossroadPipeline
from services.crossroad.ranging import Intrinsics, RangeEstimate, RangingConfig, box_cut, estimate
from services.crossroad.road import RoadState
from services.crossroad.tracker import Tracker

TELE = Intrinsics.from_fov(1920, 1080, 30.0)


def car_box(d_m, v_px=700.0, u_px=1200.0, h_m=1.55, w_m=1.8, intr=TELE):
    """A car box whose bottom sits at ``v_px`` + its height/2 (the far the lower: a car close by
    runs off the bottom of a narrow tele view)."""
    h = intr.fy_px * h_m / d_m
    w = intr.fx_px * w_m / d_m
    top = v_px - h / 2
    return (u_px - w / 2, top, u_px + w / 2, min(float(intr.height - 1), top + h))


def test_box_cut_at_top_or_bottom_with_a_jitter_margin():
    assert box_cut((100, 0, 200, 300), TELE) and box_cut((100, 700, 200, 1079), TELE)
    assert box_cut((100, 700, 200, 1060), TELE)  # 19 px short of the edge: within 10 % of 360 px
    assert not box_cut((100, 500, 200, 800), TELE)
    assert not box_cut((0, 500, 1919, 800), TELE)  # cut at the sides: height still measures


def test_a_cut_box_does_not_make_a_close_car_look_far_or_slow():
    tr = Tracker()
    v, d0 = 5.5, 30.0
    for k in range(40):
        t = k * 0.1
        tr.update(t, [("car", 0.9, car_box(d0 - v * t, v_px=760.0 + 6 * k))])
    now = 3.9
    d_true = d0 - v * now
    box = tr.tracks[0].box
    assert box_cut(box, TELE)  # close by the box runs off the bottom ...
    naive = TELE.fy_px * 1.55 / (box[3] - box[1])
    assert naive > 1.4 * d_true  # ... and its height alone would put the car much farther
    e = estimate(tr.tracks[0], TELE, RangingConfig(), now, "right")
    assert e.approaching
    assert e.distance_m <= 1.15 * d_true
    if e.speed_mps is not None:
        assert e.speed_mps == pytest.approx(v, rel=0.3)
        assert e.time_to_margin_low_s <= (d_true - 2.0) / v


def est(d, v, t_low, sd=1.0):
    return RangeEstimate(d, sd, v, None if v is None else 0.5, t_low, 0.5, t_low, None, True, "towards", "pinhole")


def inputs(**kw):
    road = RoadState(True, "right", False, 0, 2, "road")
    base = dict(now_s=10.0, road=road, side_camera_enabled="right", side_last_frame_s=9.95, side_watch_since_s=0.0,
                front_last_frame_s=9.95, detector_ok=True, tracks=[], reliable_range_m=200.0, clear_since_s=0.0)
    base.update(kw)
    return DecisionInputs(**base)


CFG = DecisionConfig(road_width_m=7.0, speed_limit_kmh=20.0, road_one_way=True)


def test_a_detection_lost_far_beyond_the_sight_needed_does_not_hold_the_road():
    need = CFG.sight_needed_m()
    far = LostView(7, "car", 9.5, est(need + 60.0, None, None, sd=5.0))
    assert decide(inputs(lost=[far]), CFG).decision == "CROSS"
    # ... one lost within the sight needed (or whose distance is unsure enough) still does
    near = LostView(7, "car", 9.5, est(need - 10.0, None, None))
    assert decide(inputs(lost=[near]), CFG).decision == "WAIT"
    unsure = LostView(7, "car", 9.5, est(need + 10.0, None, None, sd=8.0))
    assert decide(inputs(lost=[unsure]), CFG).decision == "WAIT"


def test_a_lost_car_keeps_its_best_measured_speed_and_is_held_from_when_last_seen():
    cfg = CrossroadConfig(road_width_m=7.0, speed_limit_kmh=20.0, side_width=1920, side_height=1080,
                          side_hfov_deg=30.0, tiling=True)
    pipe = CrossroadPipeline(cfg, {"modes": {}})
    v, d0 = 5.5, 30.0
    t = 0.0
    last_seen = 0.0
    for k in range(60):
        t = k * 0.1
        d = d0 - v * t
        if d > 4.0:
            pipe.on_side("right", t, [("car", 0.9, car_box(d, v_px=700.0 + 5 * k))])
            last_seen = t
        else:
            pipe.on_side("right", t, [])
    lost = pipe.lost["right"]
    assert len(lost) == 1, lost
    lv = lost[0]
    assert lv.lost_at_s == pytest.approx(last_seen)
    # Its speed (for how long it is held as passing) is the car's, not lost to the cut boxes.
    assert lv.estimate.speed_mps == pytest.approx(v, rel=0.3)


def _color(seq, w, h, cam):
    return ColorImage(Header(seq, 1_000_000_000 + seq * 100_000_000, cam), w, h, "jpeg", b"\xff\xd8")


def test_node_uses_each_cameras_camerainfo_and_skips_frames_without_matching_intrinsics():
    from services.crossroad.node import CrossroadNode
    from wayguide.bus import FakeBus

    bus = FakeBus("wg0")
    cfg = CrossroadConfig(detector="sim")
    node = CrossroadNode(bus, cfg)
    node.wire()
    # A 1920x1080 side frame before its CameraInfo: not used (the 640x480 default does not fit).
    node.process_side("right", _color(1, 1920, 1080, "right"))
    assert node.counters["frames_without_info"] == 1 and node.counters["side_frames"] == 0
    info = CameraInfo(Header(1, 1, "right"), "right", 1920, 1080, 3583.0, 3583.0, 959.5, 539.5)
    bus.publish("camera/right/info", info)
    assert node.pipe.intr["right"] == Intrinsics(1920, 1080, 3583.0, 3583.0, 959.5, 539.5)
    node.process_side("right", _color(2, 1920, 1080, "right"))
    assert node.counters["side_frames"] == 1 and node.counters["frames_without_info"] == 1
    # The front camera's CameraInfo replaces its default too.
    finfo = CameraInfo(Header(1, 1, "front"), "front", 640, 480, 390.0, 391.0, 322.0, 238.0)
    bus.publish("camera/front/info", finfo)
    assert node.pipe.intr["front"].fy_px == 391.0
    assert np.isfinite(node.pipe.reliable_range("right"))


def test_cross_only_on_a_road_known_to_be_one_way():
    from services.crossroad.decision import TrackView

    unknown_dir = DecisionConfig(road_width_m=7.0, speed_limit_kmh=20.0)
    assert not unknown_dir.road_one_way  # the default: cars seen one way do not make a road one-way
    d = decide(inputs(), unknown_dir)
    assert d.decision == "UNKNOWN" and "one-way" in d.reason
    assert decide(inputs(), CFG).decision == "CROSS"
    # A car coming on the watched side is a WAIT either way.
    near = TrackView(3, "car", True, est(20.0, 5.0, 3.0))
    assert decide(inputs(tracks=[near]), unknown_dir).decision == "WAIT"
    # Vehicles seen both ways contradict "one-way": cannot judge.
    both = RoadState(True, "right", True, 2, 2, "road")
    assert decide(inputs(road=both), CFG).decision == "UNKNOWN"


def test_a_side_camera_lost_while_crossing_is_said_and_its_last_view_ages():
    """On the road, the side camera stops: the last estimate of a car coming must age (a frozen
    one never comes closer and the alarm went quiet as the user's time left shrank), and the user
    is told what the device no longer watches; the heartbeat detail says it too."""
    from services.crossroad.crossing import CrossingMonitor

    cfg = CrossroadConfig(road_width_m=7.0, speed_limit_kmh=50.0, side_width=1920, side_height=1080,
                          side_hfov_deg=30.0, tiling=True)
    from services.crossroad.detector_model import load_profile

    pipe = CrossroadPipeline(cfg, load_profile())
    pipe.road.camera = "right"
    v, d0 = 10.0, 60.0
    for k in range(21):  # tracked until t = 2 s, then the camera stops
        t = k * 0.1
        pipe.on_side("right", t, [("car", 0.9, car_box(d0 - v * t, v_px=700.0))])
    assert any(e.approaching and e.time_to_margin_low_s is not None for _, e in pipe.side_estimates["right"])
    pipe.mode = "crossing"
    pipe.monitor = CrossingMonitor(cfg.road_width_m, pipe.dcfg.walking_speed_mps, cfg.crossing())
    pipe.monitor.start(2.0, [0.0, 0.0, 0.0], 0.0)
    said, alarms, degraded = [], {}, {}
    for k in range(1, 41):  # walking on at 1 m/s, 2.0 .. 6.0 s
        t = 2.0 + 0.1 * k
        pipe.on_pose(t, [0.0, 0.0, 1.0 * (t - 2.0)], 0.0)
        out = pipe.step(t)
        said += [(round(t, 1), r.text) for r in out.speech]
        alarms[round(t, 1)] = out.crossing.alarm if out.crossing is not None else None
        degraded[round(t, 1)] = out.degraded
    assert any("Right camera lost" in text for _, text in said), said
    assert "right camera lost" in degraded[4.0]
    # the car is ~10 m away at 5 s: the alarm holds (it went quiet before, on the frozen estimate)
    assert alarms[5.0] is not None and alarms[6.0] is not None, alarms
