"""The automatic choice: which method, when nothing can be trusted, standing still."""

import math

import numpy as np

from services.odometry.config import OdometryConfig
from services.odometry.fusion import DistanceMeter, Odometer
from services.odometry.synth import default_intrinsics

FRAME_NS = 33_333_333
G = 9.81


def _imu(k, gyro=(0.0, 0.0, 0.0), accel=(0.0, -G, 0.0), n=6):
    t0 = k * FRAME_NS
    return [(t0 - FRAME_NS + (i + 1) * FRAME_NS // n, accel, gyro) for i in range(n)]


def test_blank_wall_uses_xshape_and_gyro():
    intr = default_intrinsics(320, 240)
    odo = Odometer(intr, OdometryConfig(), "auto")
    gray = np.full((240, 320, 3), 140, np.uint8)  # a blank painted wall: nothing to track
    est = None
    for k in range(10):
        depth = np.full((240, 320), 2.0 - 0.04 * k, np.float32)  # approaching at 1.2 m/s
        est = odo.process(gray, depth, k * FRAME_NS, _imu(k))
    assert est.method == "xshape" and est.valid
    assert abs(est.T_w_c[2, 3] - 0.36) < 0.01


def test_darkness_and_no_depth_is_invalid_and_still():
    intr = default_intrinsics(320, 240)
    odo = Odometer(intr, OdometryConfig(), "auto")
    dark = np.zeros((240, 320, 3), np.uint8)
    nodepth = np.zeros((240, 320), np.float32)
    yaw_rate = 0.3
    for k in range(10):
        est = odo.process(dark, nodepth, k * FRAME_NS, _imu(k, gyro=(0.0, yaw_rate, 0.0)))
    assert not est.valid and est.method == "none" and "dark" in est.reason
    assert np.linalg.norm(est.T_w_c[:3, 3]) == 0.0
    # the heading still follows the gyro: 9 frame intervals at 0.3 rad/s
    assert abs(est.heading_deg - math.degrees(yaw_rate * 9 * FRAME_NS * 1e-9)) < 1.0


def test_distance_does_not_integrate_jitter_while_standing():
    rng = np.random.default_rng(0)
    meter = DistanceMeter(0.25)
    for _ in range(300):  # 10 s of 1 cm jitter around one spot
        meter.update(rng.normal(0, 0.01, 3))
    assert meter.update(np.zeros(3)) < 0.05
    meter2 = DistanceMeter(0.25)
    d = 0.0
    for k in range(101):  # straight 10 m
        d = meter2.update(np.array([0.0, 0.0, 0.1 * k]))
    assert abs(d - 10.0) < 1e-9


def test_standing_holds_the_position_but_a_walker_starting_off_is_not_held():
    """While the IMU says "standing", a visual step of a millimetre is noise (held at zero), but
    the first steps of a walker starting off (the accelerometer's window lags them) are walked."""
    intr = default_intrinsics(320, 240)
    odo = Odometer(intr, OdometryConfig(), "auto")
    gray = np.full((240, 320, 3), 140, np.uint8)
    depth = np.full((240, 320), 2.0, np.float32)
    step_m = {}

    def fake_choose(gray_, depth_, stamp_ns, *rest):
        step = np.eye(4)
        step[2, 3] = step_m[round(stamp_ns / FRAME_NS)]
        return step, "flow", "test step", 1.0, True, None

    odo.process(gray, depth, 0, _imu(0))
    odo._choose = fake_choose
    z_m = {}
    for k in range(1, 41):  # standing: 1 mm of jitter per frame (the detector needs ~0.4 s of IMU)
        step_m[k] = 0.001
        z_m[k] = odo.process(gray, depth, k * FRAME_NS, _imu(k)).T_w_c[2, 3]
    assert odo.is_standing and z_m[40] == z_m[20]
    for k in range(41, 51):  # starting off at 6 mm per frame; the IMU still looks still
        step_m[k] = 0.006
        z_m[k] = odo.process(gray, depth, k * FRAME_NS, _imu(k)).T_w_c[2, 3]
    assert odo.is_standing
    assert abs(z_m[50] - z_m[40] - 0.06) < 1e-6


def test_a_step_faster_than_walking_is_rejected():
    """Whatever method produced it, a 0.5 m step in one frame (15 m/s) is not walked."""
    intr = default_intrinsics(320, 240)
    odo = Odometer(intr, OdometryConfig(), "auto")
    gray = np.full((240, 320, 3), 140, np.uint8)
    depth = np.full((240, 320), 2.0, np.float32)
    odo.process(gray, depth, 0, _imu(0))
    steps = {1: 0.04, 2: 0.5, 3: 0.04}

    def fake_choose(gray_, depth_, stamp_ns, *rest):
        step = np.eye(4)
        step[2, 3] = steps[round(stamp_ns / FRAME_NS)]
        return step, "flow", "test step", 1.0, True, None

    odo._choose = fake_choose
    ests = [odo.process(gray, depth, k * FRAME_NS, _imu(k)) for k in (1, 2, 3)]
    assert ests[0].valid and ests[2].valid
    assert not ests[1].valid and "implausible speed 15.0 m/s" in ests[1].reason
    assert abs(ests[2].T_w_c[2, 3] - 0.08) < 1e-6  # only the two plausible steps count


def test_a_moving_body_holding_the_tracks_is_not_taken_for_the_walk_by_any_method():
    # the tracks turn 1 deg per frame while the gyro says still: what they follow moves (a body
    # passing close by). Neither the flow nor the whole-frame fit (which sees the same image) is
    # trusted: the step is invalid and says why, the position holds
    from services.odometry import pose as se3
    from services.odometry.synth import Scene, room

    intr = default_intrinsics(320, 240)
    scene = Scene(room(seed=3), intr)
    odo = Odometer(intr, OdometryConfig(gyro_gate=True), "auto")
    for k in range(8):
        c, d = scene.render(se3.make(se3.exp_so3([0.0, math.radians(1.0 * k), 0.0]), [0.0, 0.0, 0.0]))
        est = odo.process(c, d, k * FRAME_NS, _imu(k))
        if k:
            assert est.method not in ("fit", "flow") and not est.valid, est.reason
            assert "moving body" in est.reason
    assert np.linalg.norm(est.T_w_c[:3, 3]) < 1e-9


def test_a_moving_body_seen_on_a_wall_frame_still_holds_the_fit_off():
    # the flow refuses a lock on a moving body on a frame where the X-shape's wall is chosen; on
    # the next frames (no wall, flow lost) the whole-frame fit, which sees the same body, must not
    # be taken for the walk either (fusion.MOVING_BODY_HOLD_S)
    from services.odometry.flow import FlowResult
    from services.odometry.xshape import Wall, XShapeResult

    intr = default_intrinsics(320, 240)
    odo = Odometer(intr, OdometryConfig(gyro_gate=True), "auto")
    c = np.full((240, 320, 3), 120, np.uint8)
    d = np.full((240, 320), 2.0, np.float32)
    odo.process(c, d, 0, _imu(0))
    flows = iter([FlowResult(False, None, 0.0, 0, 40, "turns off the gyro", moving_body=True)]
                 + [FlowResult(False, None, 0.0, 0, 0, "lost")] * 3)
    walls = iter([True, False, False, False])
    odo.flow.step = lambda *a, **k: next(flows)
    wall = Wall(np.array([0.0, 0.0, 1.0]), 2.0, 2.0, 1.0, 0.0)
    odo.xshape.step = lambda *a, **k: XShapeResult(True, np.eye(4), 0.0, 0.9, "a wall", wall) if next(walls) \
        else XShapeResult(False, None, 0.0, 0.0, "no wall")
    fit_calls = []
    real_fit = odo.fit.step
    odo.fit.step = lambda *a, **k: fit_calls.append(1) or real_fit(*a, **k)
    est = odo.process(c, d, FRAME_NS, _imu(1))
    assert est.method == "xshape"
    for k in (2, 3, 4):
        est = odo.process(c, d, k * FRAME_NS, _imu(k))
        assert est.method == "none" and not est.valid and "moving body" in est.reason, est.reason
    assert not fit_calls


def test_a_late_gyro_batch_does_not_make_good_steps_look_like_a_moving_body():
    # over the bus a frame's IMU batch can arrive after its images: the step then gets a short
    # gyro rotation and the next step a long one. Turning 1 deg per frame, a gate judging by those
    # refuses good steps (the replay tests walked short); a batch that does not span its frame's
    # interval must not judge (fusion.GYRO_SPAN_SLACK_NS), and the rotation is not lost
    from services.odometry import pose as se3
    from services.odometry.synth import Scene, room

    intr = default_intrinsics(320, 240)
    scene = Scene(room(seed=3), intr)
    rate = math.radians(30.0)  # 1 deg per frame
    odo = Odometer(intr, OdometryConfig(gyro_gate=True), "auto")
    late = {2, 3, 5}
    held = []
    for k in range(8):
        c, d = scene.render(se3.make(se3.exp_so3([0.0, rate * k * FRAME_NS * 1e-9, 0.0]), [0.0, 0.0, 0.0]))
        batch = held + ([] if k in late else _imu(k, gyro=(0.0, rate, 0.0)))
        held = _imu(k, gyro=(0.0, rate, 0.0)) if k in late else []
        est = odo.process(c, d, k * FRAME_NS, batch)
        if k == 0:
            R0 = est.T_w_c[:3, :3]
            continue
        assert est.valid and est.method == "flow", (k, est.reason)
    # frames 2 and 5 have no gyro at all; 3 has frame 2's samples, 4 and 6 two frames' worth
    assert odo.gyro_gaps == 3
    yaw_deg = math.degrees(se3.log_so3(R0.T @ est.T_w_c[:3, :3])[1])
    assert abs(yaw_deg - 7.0) < 0.2


def test_a_walk_nothing_can_measure_for_a_moment_goes_on_at_the_recent_speed_then_holds():
    # walking at 1.2 m/s, then the view goes dark (or a body fills it): the walker does not stop
    # dead, so for up to fusion.DEAD_RECKON_MAX_S the position goes on at the measured velocity
    # (the message is invalid and says so); after that it holds
    from services.odometry import pose as se3
    from services.odometry.fusion import DEAD_RECKON_MAX_S
    from services.odometry.synth import Scene, room

    intr = default_intrinsics(320, 240)
    scene = Scene(room(seed=5, front_m=30.0), intr)
    odo = Odometer(intr, OdometryConfig(), "auto")
    step_m = 0.04
    dark, nodepth = np.zeros((240, 320, 3), np.uint8), np.zeros((240, 320), np.float32)
    walked = 15
    for k in range(70):
        bounce = (0.0, -G + 1.5 * math.sin(2 * math.pi * 2.0 * k / 30), 0.0)  # the IMU says walking
        if k < walked:
            c, d = scene.render(se3.make(np.eye(3), [0.0, 0.0, step_m * k]))
        else:
            c, d = dark, nodepth
        est = odo.process(c, d, k * FRAME_NS, _imu(k, accel=bounce))
        if k == walked + 9:  # 0.3 s in the dark
            assert not est.valid and "moving on at the last measured 1.2 m/s" in est.reason, est.reason
            assert abs(est.T_w_c[2, 3] - step_m * k) < 0.03
    assert "position held" in est.reason
    last_measured_k = walked - 1
    held_k = last_measured_k + int(DEAD_RECKON_MAX_S * 30)
    assert abs(est.T_w_c[2, 3] - step_m * held_k) < 0.06
    assert odo.dead_reckoned == held_k - last_measured_k


def test_a_step_its_method_does_not_trust_moves_on_at_the_recent_speed_not_by_itself():
    # a slow walk overtaken by a person (corridor 10 at 0.3 m/s, gyro gate on): the weak flow steps
    # left, on the person's few points, are invalid, yet their motion was applied: 3 cm backwards
    # per frame, 13 cm of error in 0.4 s. An invalid step is not the walker's motion: like a
    # refused or dark one it moves on at the recent velocity, turning with the gyro
    from services.odometry import pose as se3
    from services.odometry.synth import Scene, room

    intr = default_intrinsics(320, 240)
    scene = Scene(room(seed=5, front_m=30.0), intr)
    odo = Odometer(intr, OdometryConfig(), "auto")
    step_m, walked, weak = 0.01, 15, 5
    backwards = se3.make(np.eye(3), [0.0, 0.0, -0.03])
    for k in range(walked + weak):
        bounce = (0.0, -G + 1.5 * math.sin(2 * math.pi * 2.0 * k / 30), 0.0)  # the IMU says walking
        c, d = scene.render(se3.make(np.eye(3), [0.0, 0.0, step_m * min(k, walked - 1)]))
        if k == walked:
            odo._choose = lambda *a: (backwards, "flow", "weak: only 12 points", 0.05, False, None)
        est = odo.process(c, d, k * FRAME_NS, _imu(k, accel=bounce))
        if k >= walked:
            assert not est.valid and "its motion not used" in est.reason and "moving on at" in est.reason
    # on at 0.3 m/s for the weak frames, not 3 cm backwards each
    assert abs(est.T_w_c[2, 3] - step_m * (walked - 1 + weak)) < 0.02, est.T_w_c[2, 3]
    assert odo.dead_reckoned == weak
