"""Each class on analytic scenes, tracking hysteresis, speech phrases, degraded inputs."""

import numpy as np
import pytest

from schemas.messages import Hazard
from services.obstacles import classify as cl
from services.obstacles.attitude import Attitude, up_from_angles
from services.obstacles.config import ObstaclesConfig
from services.obstacles.detector import ObstacleDetector
from services.obstacles.hazards import Candidate, HazardTracker
from services.obstacles.node import header
from services.obstacles.speech import SpeechPolicy, phrase, say_distance
from services.obstacles.synth import D455_640, Scene, camera_pose, render_depth, up_in_camera

CFG = ObstaclesConfig()


def run(scene, pitch=30.0, roll=4.0, h=1.6, frames=3, imu_error_deg=(0.0, 0.0), attitude="ok", noise=0.0):
    T = camera_pose(0, 0, h, 0, pitch, roll)
    depth = render_depth(scene, T)
    up = up_in_camera(T)
    if imu_error_deg != (0.0, 0.0):
        from services.obstacles.attitude import angles_from_up
        p, r = angles_from_up(up)
        up = up_from_angles(p + imu_error_deg[0], r + imu_error_deg[1])
    att = {"ok": Attitude(up, False, 0.0), "stale": Attitude(up, True, 0.5), "none": None}[attitude]
    det = ObstacleDetector(CFG, D455_640, h, calibrated=True)
    rng = np.random.default_rng(0)
    res = None
    for k in range(frames):
        d = depth
        if noise:
            depth = np.where(depth > 8.0, 0, depth)  # beyond what a D455 returns
            d = np.where(depth > 0, depth + rng.normal(0, noise, depth.shape) * depth**2, 0).astype(np.float32)
        res = det.process(d, k * 33_000_000, att)
    return res


def ahead(res):
    return [h for h in res.hazards if h.sector == "ahead"]


def test_clear_floor_is_clear_and_visible():
    res = run(Scene(), imu_error_deg=(2.0, -1.5), noise=0.002)
    assert res.status == "ok" and res.floor_visible
    assert res.hazards == []
    assert res.clear_ahead_m is not None and res.clear_ahead_m > 3.0
    assert (res.labels == cl.FLOOR).mean() > 0.5


def test_box_ahead_is_an_obstacle_with_its_measured_distance():
    res = run(Scene(boxes=[(-0.2, 0.2, 2.0, 2.4, 0.0, 0.12)]), noise=0.002)
    hz = ahead(res)
    assert len(hz) == 1 and hz[0].kind == "obstacle"
    assert hz[0].distance_m == pytest.approx(2.0, abs=0.05)
    assert hz[0].height_m == pytest.approx(0.12, abs=0.04)
    assert abs(hz[0].bearing_deg) < 8
    assert res.clear_ahead_m == pytest.approx(hz[0].distance_m, abs=1e-6)
    assert (res.labels == cl.OBSTACLE).any()


def test_step_down_is_a_drop_off_at_the_edge():
    res = run(Scene(step_y_m=1.8, step_depth_m=0.12), imu_error_deg=(1.5, 1.0))
    hz = ahead(res)
    assert len(hz) == 1 and hz[0].kind == "drop_off"
    assert hz[0].distance_m == pytest.approx(1.8, abs=0.08)
    assert hz[0].height_m == pytest.approx(-0.12, abs=0.03)


def test_board_at_head_height_is_an_overhang():
    res = run(Scene(boxes=[(-0.4, 0.4, 1.8, 2.0, 1.45, 1.6)]), pitch=10.0)
    hz = ahead(res)
    assert len(hz) == 1 and hz[0].kind == "overhang"
    assert hz[0].distance_m == pytest.approx(1.8, abs=0.05)
    assert hz[0].height_m == pytest.approx(1.45, abs=0.05)  # the clearance under it


def test_wide_tall_thing_ahead_is_a_wall_and_a_pole_is_not():
    wall = run(Scene(boxes=[(-3, 3, 2.5, 2.7, 0, 3)]), pitch=15.0)
    assert ahead(wall)[0].kind == "wall"
    assert ahead(wall)[0].distance_m == pytest.approx(2.5, abs=0.05)
    pole = run(Scene(boxes=[(-0.05, 0.05, 2.0, 2.1, 0, 2.5)]), pitch=15.0)
    assert ahead(pole)[0].kind == "obstacle"


def test_sectors_left_and_right():
    res = run(Scene(boxes=[(-1.2, -0.8, 1.5, 1.9, 0, 0.5), (0.8, 1.2, 2.5, 2.9, 0, 0.5)]), pitch=25.0)
    by = {h.sector: h for h in res.hazards}
    assert set(by) == {"left", "right"}
    assert by["left"].bearing_deg < 0 < by["right"].bearing_deg
    assert by["left"].distance_m < by["right"].distance_m


def test_no_depth_where_the_floor_should_be_is_unknown_not_clear():
    T = camera_pose(0, 0, 1.6, 0, 35, 0)
    depth = render_depth(Scene(), T)
    depth[250:, 200:440] = 0  # glass / black floor: nothing comes back
    det = ObstacleDetector(CFG, D455_640, 1.6, True)
    for k in range(3):
        res = det.process(depth, k, Attitude(up_in_camera(T), False, 0.0))
    kinds = {(h.sector, h.kind) for h in res.hazards}
    assert ("ahead", "unknown") in kinds
    assert (res.labels == cl.UNKNOWN).any()


def test_blind_camera_reports_no_depth_and_never_clear():
    det = ObstacleDetector(CFG, D455_640, 1.6, True)
    res = det.process(np.zeros((480, 640), np.float32), 0, Attitude(up_from_angles(30, 0), False, 0.0))
    assert res.status == "no_depth" and not res.floor_visible and res.clear_ahead_m is None
    msg = det.message(res, header(0, "camera_front"))
    assert msg.clear_ahead_m is None and not msg.floor_visible


def test_looking_up_floor_not_in_view():
    res = run(Scene(boxes=[(-5, 5, 3.0, 3.2, 0, 3)]), pitch=-25.0)
    assert res.status == "floor_not_in_view" and not res.floor_visible and res.clear_ahead_m is None


@pytest.mark.parametrize("attitude,status", [("stale", "imu_stale"), ("none", "no_imu")])
def test_without_imu_the_floor_comes_from_depth_and_boxes_are_still_found(attitude, status):
    res = run(Scene(boxes=[(-0.2, 0.2, 2.0, 2.4, 0.0, 0.3)]), attitude=attitude)
    assert res.status == status and res.plane is not None and res.plane.source == "depth"
    hz = ahead(res)
    assert hz and hz[0].kind == "obstacle" and hz[0].distance_m == pytest.approx(2.0, abs=0.08)


def test_roll_counts_in_the_floor_model():
    # 12 degrees of roll and a low box: a pitch-only model would see the floor as a slope.
    res = run(Scene(boxes=[(0.1, 0.4, 2.2, 2.5, 0.0, 0.1)]), roll=12.0)
    assert [h.kind for h in ahead(res)] == ["obstacle"]
    assert not [h for h in res.hazards if h.sector != "ahead" and h.kind != "obstacle"]


def _cand(d=2.0, kind="obstacle"):
    return Candidate("ahead", kind, d, 0.0, 0.3, 50, 0.9)


def test_tracker_hysteresis():
    tr = HazardTracker(on_frames=2, window=3, off_frames=3)
    assert tr.update([_cand()]) == []  # one frame does not raise a warning
    assert tr.update([]) == []
    assert tr.update([_cand()])[0].kind == "obstacle"  # 2 of the last 3
    assert tr.update([]) != []  # one missed frame does not drop it
    assert tr.update([]) != []
    assert tr.update([]) == []  # three in a row do
    # A kind change of the same thing (obstacle -> wall) keeps the track.
    tr2 = HazardTracker()
    tr2.update([_cand()])
    out = tr2.update([_cand(1.9, "wall")])
    assert out[0].kind == "wall" and out[0].frames_seen == 2


def test_speech_phrases_priorities_and_repeats():
    assert say_distance(1.0) == "one metre"
    assert say_distance(1.4) == "one and a half metres"
    assert say_distance(0.6) == "very close"
    assert phrase(Hazard("ahead", "drop_off", 1.0, 0.0, -0.15, 0.9), True) == "Stop. Step down ahead, one metre."
    pol = SpeechPolicy(CFG)
    hdr = header(0, "camera_front")
    near = Hazard("ahead", "obstacle", 1.2, 3.0, 0.4, 0.9, 3)
    side = Hazard("left", "obstacle", 1.0, -40.0, 0.4, 0.9, 3)
    far = Hazard("right", "wall", 2.8, 30.0, 2.0, 0.9, 3)
    reqs = pol.requests([near, side, far], 0.0, hdr)
    assert [r.priority for r in reqs] == ["urgent", "normal"]
    assert reqs[0].key == "obstacles:ahead:obstacle" and reqs[0].magnitude == pytest.approx(1.2)
    assert reqs[0].text.startswith("Stop. Obstacle ahead")
    assert pol.requests([near, side], 0.5, hdr) == []  # no repeat every frame
    closer = Hazard("ahead", "obstacle", 0.6, 3.0, 0.4, 0.9, 5)
    assert [r.key for r in pol.requests([closer, side], 0.8, hdr)] == ["obstacles:ahead:obstacle"]
    assert len(pol.requests([closer, side], 0.8 + CFG.speech_repeat_s, hdr)) == 2
    high = pol.requests([Hazard("ahead", "drop_off", 2.5, 0.0, -0.15, 0.9)], 10.0, hdr)
    assert high[0].priority == "high" and not high[0].text.startswith("Stop")


def test_a_hazard_the_user_waits_at_is_a_reminder_lower_and_less_often():
    # Waiting at a kerb: "Stop. Step down ahead, very close." once, then reminders one priority
    # lower (they do not cut off the crossing assistant) at 3, 6, 12 ... s apart; walking closer
    # is news again, at full priority.
    from services.obstacles.speech import STANDING_REPEAT_MAX_S

    pol = SpeechPolicy(CFG)
    hdr = header(0, "camera_front")
    kerb = Hazard("ahead", "drop_off", 0.4, 0.0, -0.14, 0.5, 40)
    said = []
    for i in range(600):  # 60 s at 10 fps
        said += [(i * 0.1, r.priority, r.text) for r in pol.requests([kerb], i * 0.1, hdr)]
    assert said[0][1:] == ("urgent", "Stop. Step down ahead, very close.")
    assert all(p == "high" and not t.startswith("Stop") for _, p, t in said[1:])
    gaps = [round(b[0] - a[0], 1) for a, b in zip(said, said[1:])]
    assert gaps[:3] == [CFG.speech_repeat_s, 2 * CFG.speech_repeat_s, 4 * CFG.speech_repeat_s]
    assert max(gaps) <= STANDING_REPEAT_MAX_S + 0.1 and len(said) <= 6
    # A wall creeping closer by 0.3 m between reminders is news once it adds up to 0.5 m.
    wall = [Hazard("ahead", "obstacle", d, 0.0, 0.5, 0.9, 9) for d in (1.4, 1.1, 0.85)]
    assert pol.requests([wall[0]], 100.0, hdr)[0].priority == "urgent"
    assert pol.requests([wall[1]], 103.0, hdr)[0].priority == "high"  # a reminder (0.3 m closer)
    assert pol.requests([wall[2]], 104.0, hdr)[0].priority == "urgent"  # 0.55 m closer than the news


def test_curb_does_not_tilt_the_fitted_floor():
    # The lower street fills most of the view and the IMU is 2 deg off: a plane fitted across the
    # kerb would tilt between the two levels, turn the near floor into an "obstacle" and hide the
    # kerb. The fit uses only the floor reached from the bottom of the view without a step.
    res = run(Scene(step_y_m=1.2, step_depth_m=0.14), pitch=55.0, roll=-6.0, h=1.48, imu_error_deg=(-2.0, -1.0),
              noise=0.002)
    from services.obstacles.attitude import angles_from_up
    p, r = angles_from_up(res.plane.up)
    assert p == pytest.approx(55.0, abs=0.5) and r == pytest.approx(-6.0, abs=0.5)
    kinds = {(h.sector, h.kind) for h in res.hazards}
    assert ("ahead", "drop_off") in kinds and not any(k == "obstacle" for _, k in kinds)
    assert ahead(res)[0].distance_m == pytest.approx(1.2, abs=0.08)
