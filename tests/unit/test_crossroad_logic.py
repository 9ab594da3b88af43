"""Tracker, ranging, road recognition, decision, crossing follow-up and speech (pure modules)."""

import math

import numpy as np
import pytest

from services.crossroad.crossing import CrossingMonitor
from services.crossroad.decision import DecisionConfig, DecisionInputs, LostView, TrackView, decide
from services.crossroad.lights import LightReading
from services.crossroad.ranging import Intrinsics, RangeEstimate, RangingConfig, distance_from_box, estimate
from services.crossroad.road import RoadRecognizer, RoadState
from services.crossroad.speech import Speaker, decision_text, number_words
from services.crossroad.tracker import Tracker

INTR = Intrinsics.from_fov(640, 480, 60.0)


def car_box(d_m, u_px=320.0, h_m=1.5, w_m=1.8):
    h = INTR.fy_px * h_m / d_m
    w = INTR.fx_px * w_m / d_m
    return (u_px - w / 2, 240 - h / 2, u_px + w / 2, 240 + h / 2)


# -- tracker -------------------------------------------------------------------------------------

@pytest.mark.parametrize("mode,crossing", [("bytetrack", True), ("bytetrack", False), ("nearest_x", False)])
def test_tracker_keeps_ids_of_two_cars(mode, crossing):
    # The paper's nearest-x association compares x only: it swaps IDs when two cars pass each
    # other in x (in different rows), so it is tested only on cars that do not.
    tr = Tracker(mode)
    ids = {}
    for k in range(30):
        t = k * 0.1
        a = (50 + 10 * k, 100, 150 + 10 * k, 140)     # moving right
        b = (500 - 8 * k, 300, 620 - 8 * k, 350) if crossing else (500 + 2 * k, 300, 620 + 2 * k, 350)
        tracks = tr.update(t, [("car", 0.9, a), ("car", 0.8, b)])
        for track in tracks:
            cx = (track.box[0] + track.box[2]) / 2
            ids.setdefault("a" if track.box[1] < 200 else "b", set()).add(track.track_id)
    assert len(ids["a"]) == 1 and len(ids["b"]) == 1
    assert all(t.confirmed for t in tr.tracks)
    a = next(t for t in tr.tracks if t.box[1] < 200)
    if mode == "bytetrack":
        assert a.velocity_px_s[0] == pytest.approx(100, rel=0.2)


def test_bytetrack_bridges_misses_and_low_scores_and_drops_lone_false_positives():
    tr = Tracker("bytetrack", max_age_s=1.0)
    for k in range(40):
        t = k * 0.1
        box = (100 + 5 * k, 200, 160 + 5 * k, 240)
        dets = []
        if k % 4 != 3:  # every 4th frame missed
            dets.append(("car", 0.9 if k % 2 else 0.35, box))  # and every other frame weak
        if k == 10:
            dets.append(("car", 0.6, (400, 50, 420, 65)))  # one-off false positive
        tr.update(t, dets)
    confirmed = [t for t in tr.tracks if t.confirmed]
    assert len(confirmed) == 1
    assert confirmed[0].hits > 20


def test_tracker_rejects_unknown_mode():
    with pytest.raises(ValueError):
        Tracker("magic")


# -- ranging -------------------------------------------------------------------------------------

def test_pinhole_and_paper_area_distance():
    d, sd, src = distance_from_box(car_box(20.0, h_m=1.55), "car", INTR)
    assert d == pytest.approx(20.0, rel=0.01) and src == "pinhole"
    assert 0.05 * d < sd < 0.2 * d
    d2, _, src2 = distance_from_box((0, 0, 400, 200), "car", INTR, "paper_area")
    assert d2 == pytest.approx(160000 / (2 * 80000)) and src2 == "paper_area"


def test_approaching_car_speed_and_time_to_margin():
    rng = np.random.default_rng(0)
    tr = Tracker()
    v, d0 = 12.0, 40.0
    for k in range(20):
        t = k * 0.1
        b = car_box(d0 - v * t, h_m=1.55)
        j = rng.normal(0, 0.5, 4)
        tr.update(t, [("car", 0.9, tuple(np.add(b, j)))])
    now = 1.9
    e = estimate(tr.tracks[0], INTR, RangingConfig(), now, "left")
    d_true = d0 - v * now
    assert e.approaching and e.direction == "towards"
    assert e.distance_m == pytest.approx(d_true, rel=0.15)
    assert e.speed_mps == pytest.approx(v, rel=0.2)
    t_true = (d_true - 2.0) / v
    assert e.time_to_margin_low_s <= t_true  # the lower bound is on the safe side
    assert e.time_to_margin_low_s > 0.4 * t_true  # and not useless
    assert e.ttc_scale_s == pytest.approx(d_true / v, rel=0.25)


def test_stopped_car_is_not_approaching_and_new_track_is_assumed_approaching():
    tr = Tracker()
    for k in range(20):
        tr.update(k * 0.1, [("car", 0.9, car_box(15.0))])
    e = estimate(tr.tracks[0], INTR, RangingConfig(), 1.9, "left")
    assert not e.approaching and math.isinf(e.time_to_margin_low_s)
    tr2 = Tracker()
    tr2.update(0.0, [("car", 0.9, car_box(15.0))])
    e2 = estimate(tr2.tracks[0], INTR, RangingConfig(), 0.0, "left")
    assert e2.approaching and e2.time_to_margin_low_s is None


# -- road ---------------------------------------------------------------------------------------

class FakeTrack:
    def __init__(self, tid, box, vx):
        self.track_id, self.box, self.velocity_px_s, self.age_frames, self.confirmed = tid, box, (vx, 0.0), 5, True


def test_side_on_cars_moving_right_enable_the_left_camera_and_road_is_forgotten():
    r = RoadRecognizer()
    assert r.state(0.0).wanted_camera == "none"
    r.observe_front(1.0, [FakeTrack(1, (100, 200, 300, 270), 150.0)])  # wide, moving right
    s = r.state(1.0)
    assert s.road_in_view and s.wanted_camera == "left" and not s.two_way
    r.observe_front(2.0, [FakeTrack(2, (300, 200, 340, 300), -150.0)])  # taller than wide: head-on, ignored
    assert r.state(2.0).right_to_left == 0
    assert not r.state(1.0 + r.cfg.memory_s + 1).road_in_view
    r2 = RoadRecognizer()
    r2.observe_front(1.0, [FakeTrack(1, (100, 200, 300, 270), -150.0)])
    assert r2.state(1.0).wanted_camera == "right"
    r2.anchor_pose(0, 0, 0)
    r2.observe_pose(0, 20.0, 0)  # walked away
    assert not r2.state(1.5).road_in_view


# -- decision -------------------------------------------------------------------------------------

def road(cam="left", two_way=False):
    return RoadState(True, cam, two_way, 1, 0, "road")


def est(t_low, approaching=True, d=30.0, v=10.0):
    return RangeEstimate(d, 2.0, v, 1.0, t_low, 0.5, t_low, None, approaching, "towards", "pinhole")


def inputs(**kw):
    base = dict(now_s=10.0, road=road(), side_camera_enabled="left", side_last_frame_s=9.95,
                side_watch_since_s=0.0, front_last_frame_s=9.95, detector_ok=True, tracks=[],
                reliable_range_m=200.0, clear_since_s=0.0)
    base.update(kw)
    return DecisionInputs(**base)


CFG = DecisionConfig(road_width_m=7.0, speed_limit_kmh=30.0, road_one_way=True)


def test_cross_only_when_every_vehicle_is_later_than_crossing_time_plus_reaction():
    ct = CFG.crossing_time_s()
    assert ct == pytest.approx(7.0 / 0.9)
    far = TrackView(1, "car", True, est(ct + CFG.reaction_margin_s + 0.5))
    near = TrackView(2, "truck", True, est(ct + CFG.reaction_margin_s - 0.5))
    d = decide(inputs(tracks=[far]), CFG)
    assert d.decision == "CROSS" and d.clear_for_s <= far.estimate.time_to_margin_low_s
    d = decide(inputs(tracks=[far, near]), CFG)
    assert d.decision == "WAIT" and d.blocking_track_id == 2 and "truck" in d.reason
    unmeasured = TrackView(3, "car", False, RangeEstimate(20, 2, None, None, None, None, None, None, True,
                                                          "towards", "pinhole"))
    assert decide(inputs(tracks=[unmeasured]), CFG).decision == "WAIT"
    stopped = TrackView(4, "car", True, est(math.inf, approaching=False))
    assert decide(inputs(tracks=[stopped]), CFG).decision == "CROSS"


def test_a_tentative_track_holds_back_a_cross_but_only_a_confirmed_one_revokes_it():
    """A one-frame false detection must not flip "cross now" to "wait" under the user's feet; a
    confirmed vehicle (a few frames later) does."""
    ct = CFG.crossing_time_s()
    unmeasured = RangeEstimate(20, 2, None, None, None, None, None, None, True, "towards", "pinhole")
    tentative = TrackView(3, "car", False, unmeasured)
    close_tentative = TrackView(4, "car", False, est(ct))  # would reach the margin within the crossing
    assert decide(inputs(tracks=[tentative]), CFG).decision == "WAIT"  # before CROSS: it holds it back
    assert decide(inputs(tracks=[close_tentative]), CFG).decision == "WAIT"
    assert decide(inputs(tracks=[tentative, close_tentative], cross_given=True), CFG).decision == "CROSS"
    confirmed = TrackView(5, "car", True, est(ct))
    d = decide(inputs(tracks=[tentative, confirmed], cross_given=True), CFG)
    assert d.decision == "WAIT" and d.blocking_track_id == 5
    confirmed_unmeasured = TrackView(6, "car", True, unmeasured)
    assert decide(inputs(tracks=[confirmed_unmeasured], cross_given=True), CFG).decision == "WAIT"


@pytest.mark.parametrize("kw,word", [
    (dict(detector_ok=False, detector_error="onnx failed"), "detector"),
    (dict(side_last_frame_s=9.0), "stale"),
    (dict(front_last_frame_s=None), "front camera"),
    (dict(side_camera_enabled="none"), "not running"),
    (dict(road=road(two_way=True)), "both ways"),
    (dict(births_last_s=10.0), "unstable"),
    (dict(reliable_range_m=20.0), "far enough"),
    (dict(occluded_from_m=12.0, occluder_id=7), "blocked"),
])
def test_unknown_when_it_can_not_judge(kw, word):
    d = decide(inputs(**kw), CFG)
    assert d.decision == "UNKNOWN" and word in d.reason, d.reason


def test_sight_needed_is_speed_limit_times_crossing_time_plus_margins():
    cfg = DecisionConfig(road_width_m=7.0, speed_limit_kmh=50.0, speeding_factor=1.0)
    assert cfg.sight_needed_m() == pytest.approx(50 / 3.6 * (7 / 0.9 + 2.0) + 2.0)


def test_light_priority_and_no_road_and_watch_time():
    red = LightReading("red", 0.95, "red")
    assert decide(inputs(light=red), CFG).decision == "WAIT"
    assert decide(inputs(road=RoadState(False, "none", False, 0, 0, "")), CFG).decision == "NO_ROAD"
    # ... but a dead front camera can not tell there is no road
    assert decide(inputs(road=RoadState(False, "none", False, 0, 0, ""), front_last_frame_s=None),
                  CFG).decision == "UNKNOWN"
    assert decide(inputs(side_watch_since_s=9.5), CFG).decision == "WAIT"
    assert decide(inputs(clear_since_s=9.9), CFG).decision == "WAIT"
    # An unconfident red is not trusted; a green never overrides a close vehicle.
    weak = LightReading("red", 0.3, "weak")
    assert decide(inputs(light=weak), CFG).decision == "CROSS"
    green = LightReading("green", 0.95, "green")
    near = TrackView(2, "car", True, est(2.0))
    assert decide(inputs(light=green, tracks=[near]), CFG).decision == "WAIT"


def test_lost_close_vehicle_holds_wait():
    lv = LostView(5, "car", 9.5, est(0.5, d=4.0, v=12.0))
    assert decide(inputs(lost=[lv]), CFG).decision == "WAIT"
    old = LostView(5, "car", 1.0, est(0.5, d=4.0, v=12.0))
    assert decide(inputs(lost=[old]), CFG).decision == "CROSS"


# -- crossing -------------------------------------------------------------------------------------

def test_crossing_progress_veer_alarm_and_arrival():
    m = CrossingMonitor(7.0, 0.9)
    m.start(0.0, [0, 0, 0], 0.0)
    st = m.status(0.1, [])
    assert st.phase == "waiting_start"
    t = 0.0
    for k in range(1, 20):  # straight along +z, 1 m/s
        t = k * 0.1
        m.update_pose(t, [0.0, 0.0, 0.1 * k], 0.0)
    # A car now reaches the margin before the user is across; the kerb behind is nearer: go back
    assert m.status(t, [(9, 1.0)]).alarm == "go back"
    assert m.status(t, [(9, 20.0)]).alarm is None
    for k in range(20, 40):
        t = k * 0.1
        m.update_pose(t, [0.0, 0.0, 0.1 * k], 0.0)
    st = m.status(t, [])
    assert st.phase == "crossing" and st.progress_m == pytest.approx(3.9, abs=0.05) and st.veer is None
    for k in range(40, 60):  # drifting to the right (x+) with heading 25 deg
        t = k * 0.1
        m.update_pose(t, [0.1 * (k - 39), 0.0, 0.1 * k], 25.0)
    st = m.status(t, [])
    assert st.veer == "right" and st.lateral_m > 0.75
    assert m.status(t, [(9, 1.0)]).alarm == "hurry"

    class H:
        sector, kind, distance_m, height_m = "ahead", "obstacle", 0.8, 0.12

    m.update_obstacles([H()])
    assert m.status(t, []).phase == "arrived"


def test_crossing_arrives_by_distance_and_abandons_when_user_does_not_go():
    m = CrossingMonitor(3.5, 0.9)
    m.start(0.0, [0, 0, 0], 0.0)
    for k in range(1, 50):
        m.update_pose(k * 0.1, [0, 0, 0.1 * k], 0.0)
    assert m.status(5.0, []).phase == "arrived"
    m2 = CrossingMonitor(3.5, 0.9)
    m2.start(0.0, [0, 0, 0], 0.0)
    assert m2.status(10.0, []).phase == "abandoned"


def _walk(m, t0, z0, z1, speed=1.0, dt=0.1, x=0.0, heading=0.0):
    t, z = t0, z0
    step = speed * dt if z1 >= z0 else -speed * dt
    while (z1 - z) * step > 0:
        t, z = t + dt, z + step
        m.update_pose(t, [x, 0.0, z], heading)
    return t


def test_crossing_without_poses_says_position_unknown_then_ends():
    """Odometry that stops mid-road must not freeze the crossing for good: the status says the
    position is unknown, and a crossing far longer than expected is over (decide again)."""
    m = CrossingMonitor(7.0, 0.9)
    m.start(0.0, [0, 0, 0], 0.0)
    t = _walk(m, 0.0, 0.0, 2.0)
    assert m.status(t + 0.5, []).phase == "crossing" and not m.status(t + 0.5, []).position_lost
    st = m.status(t + 3.0, [])
    assert st.phase == "crossing" and st.position_lost and "position unknown" in st.reason
    assert m.status(t + 3.0, [(4, 1.0)]).alarm is not None  # vehicles still raise the alarm
    assert m.status(m.max_duration_s() + 1.0, []).phase == "abandoned"


def test_crossing_ends_when_the_user_walks_back_to_the_kerb():
    """After "Go back!" the user returns to the kerb: the crossing is over, not an alarm forever."""
    m = CrossingMonitor(7.0, 0.9)
    m.start(0.0, [0, 0, 0], 0.0)
    t = _walk(m, 0.0, 0.0, 1.5)
    assert m.status(t, [(4, 1.0)]).alarm == "go back"
    t = _walk(m, t, 1.5, 0.1)
    st = m.status(t, [(4, 1.0)])
    assert st.phase == "abandoned" and st.alarm is None and "back at the kerb" in st.reason


@pytest.mark.parametrize("turn_deg", [0.0, 90.0, -135.0])
def test_an_odometry_restart_is_not_metres_walked(turn_deg):
    """The odometry restarting mid-road puts the pose at a new origin (and heading 0): the jump
    is not walked distance (it used to read as the far side reached), the progress goes on."""
    import math

    m = CrossingMonitor(7.0, 0.9)
    h0 = turn_deg  # the old frame's heading of the walk
    a = math.radians(h0)
    ox, oz = 150.0, 80.0
    m.start(0.0, [ox, 0, oz], h0)
    t = 0.0
    for k in range(1, 21):  # 2 m along the heading h0 in the old frame
        t = k * 0.1
        d = 0.1 * k
        m.update_pose(t, [ox + d * math.sin(a), 0, oz + d * math.cos(a)], h0)
    assert m.status(t, []).progress_m == pytest.approx(2.0, abs=0.01)
    # restart: the same place is the origin now, facing along +z (heading 0)
    for k in range(1, 11):
        m.update_pose(t + 0.1 * k, [0.0, 0.0, 0.1 * k], 0.0)
    st = m.status(t + 1.0, [])
    assert st.phase == "crossing", st.reason
    # 2 m before, 0.9 m after (the one step across the restart is not known: 0.1 m lost)
    assert st.progress_m == pytest.approx(2.9, abs=0.05) and abs(st.lateral_m) < 0.05
    assert abs(st.heading_error_deg) < 1.0 and m.frame_resets == 1


# -- speech ---------------------------------------------------------------------------------------

def test_speech_texts_and_priorities():
    assert decision_text("CROSS", "", "left", 9.7) == "Cross now. Road clear for nine seconds."
    assert decision_text("WAIT", "", "left", None, "car") == "Wait. Car from the left."
    assert decision_text("UNKNOWN", "can not see far enough", "left", None).startswith("I cannot judge this road: ")
    assert number_words(25) == "25"
    sp = Speaker()
    r = sp.on_decision(0.0, "WAIT", "car", "left", None, "car")
    assert r.priority == "high" and r.text == "Wait. Car from the left."
    assert sp.on_decision(0.5, "WAIT", "car", "left", None, "car") is None  # no repeat
    c = sp.on_decision(1.0, "CROSS", "", "left", 12.0)
    assert c.text.startswith("Cross now") and c.ttl_s <= 1.5
    assert sp.on_decision(1.1, "CROSS", "", "left", 11.0) is None
    a = sp.on_alarm(2.0, "go back", "truck", "left")
    assert a.priority == "urgent" and a.text == "Go back! Truck from the left."
    v = sp.on_veer(3.0, "right")
    assert "Veering right" in v.text


def test_a_decision_voice_could_not_say_is_asked_for_again():
    sp = Speaker(boot="b")
    w = sp.on_decision(0.0, "WAIT", "car", "right", None, "car")
    assert sp.on_decision(0.1, "WAIT", "car", "right", None, "car") is None
    # Voice says it expired behind obstacle warnings: the next step asks again, as it stands now.
    assert sp.on_voice_event(3.0, w.request_id, "expired")
    again = sp.on_decision(3.1, "WAIT", "car", "right", None, "car")
    assert again is not None and again.text == w.text and again.request_id != w.request_id
    # Heard (started / suppressed as a repeat) or not ours: nothing changes.
    assert not sp.on_voice_event(3.2, again.request_id, "started")
    assert not sp.on_voice_event(3.2, "obstacles-4", "expired")
    assert sp.on_decision(3.3, "WAIT", "car", "right", None, "car") is None
    # Cut off by an urgent warning, but lost again within RESAY_MIN_INTERVAL_S: no flood.
    assert not sp.on_voice_event(3.5, again.request_id, "interrupted")
    # A request replaced by a newer one of its key (WAIT -> CROSS) is not said again.
    c = sp.on_decision(5.0, "CROSS", "", "right", 12.0)
    assert not sp.on_voice_event(5.1, again.request_id, "interrupted")
    assert sp.on_decision(5.2, "CROSS", "", "right", 11.0) is None  # "cross now" once per episode...
    assert sp.on_voice_event(6.5, c.request_id, "expired")  # ...unless the user never heard it
    c2 = sp.on_decision(6.6, "CROSS", "", "right", 10.0)
    assert c2 is not None and c2.text == "Cross now. Road clear for ten seconds." and c2.ttl_s <= 1.5
    # The road's announcement is context only: not asked for again.
    r = sp.on_road(7.0, "left")
    assert not sp.on_voice_event(9.0, r.request_id, "expired")
    # Ids differ across restarts (voice may still report on a dead process's requests).
    assert Speaker().on_decision(0.0, "WAIT", "car", "right", None, "car").request_id != w.request_id


def test_a_near_truck_hides_the_far_lane_and_limits_the_sight():
    from services.crossroad.decision import occlusion_start_m
    from services.crossroad.scenarios import Camera, Vehicle, vehicle_box

    cfg = DecisionConfig(road_width_m=7.0, lanes=2, speed_limit_kmh=30.0, road_one_way=True)
    intr = Intrinsics.from_fov(1920, 1080, 30.0)
    cam = Camera("left", intr, -90.0)
    truck = Vehicle(1, "truck", 0, 0.5 + 1.75, -15.0, 0.0, 9.0, 2.5, 3.4)  # stopped in the near lane, 15 m
    box, z = vehicle_box(truck, 0.0, cam)
    tv = TrackView(1, "truck", True, est(math.inf, approaching=False, d=z), box)
    occ, tid = occlusion_start_m([tv], "left", intr, cfg, cfg.sight_needed_m())
    assert tid == 1 and occ == pytest.approx(z)
    d = decide(inputs(tracks=[tv], occluded_from_m=occ, occluder_id=tid, reliable_range_m=90.0), cfg)
    assert d.decision == "UNKNOWN" and "blocked" in d.reason
    # One lane only: a vehicle hides only its own lane, whose followers can not overtake it.
    one = DecisionConfig(road_width_m=3.5, lanes=1, speed_limit_kmh=30.0, road_one_way=True)
    occ1, _ = occlusion_start_m([tv], "left", intr, one, one.sight_needed_m())
    assert occ1 is None
