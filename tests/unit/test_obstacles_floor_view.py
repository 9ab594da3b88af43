"""Floor barely in view, the prior-constrained floor fit, and the online (stale) calibration."""

import numpy as np
import pytest

from services.obstacles import calibration as cal
from services.obstacles.attitude import Attitude, angles_from_up, up_from_angles
from services.obstacles.config import ObstaclesConfig
from services.obstacles.detector import ObstacleDetector
from services.obstacles.evaluate import Runner
from services.obstacles.synth import D455_640, Scene, camera_pose, render_depth, up_in_camera

CFG = ObstaclesConfig()


def attitude(T, err_deg=(0.0, 0.0)):
    p, r = angles_from_up(up_in_camera(T))
    return Attitude(up_from_angles(p + err_deg[0], r + err_deg[1]), False, 0.0)


def run(scene, pitch, roll=0.0, h=1.6, calibrated_h=None, err_deg=(0.0, 0.0), frames=3):
    T = camera_pose(0, 0, h, 0, pitch, roll)
    depth = render_depth(scene, T)
    det = ObstacleDetector(CFG, D455_640, calibrated_h or h, calibrated=True)
    res = None
    for k in range(frames):
        res = det.process(depth, k * 33_000_000, attitude(T, err_deg))
    return res


def test_far_strip_of_floor_before_a_wall_keeps_the_calibrated_height():
    # Looking almost level at a wall 2.9 m ahead: the floor is a strip 2.2-2.9 m away, and the IMU
    # is 2.5 deg off. A free plane fit slides along "height - distance x pitch" (11 cm off seen):
    # the prior keeps the height, the fit corrects the pitch, and the wall is the hazard.
    wall = (-3.0, 3.0, 2.9, 3.1, 0.0, 2.8)
    res = run(Scene(boxes=[wall]), pitch=5.0, roll=-4.0, err_deg=(2.5, 0.5))
    assert res.plane.source == "imu+depth"
    assert res.plane.height_m == pytest.approx(1.6, abs=0.04)
    assert angles_from_up(res.plane.up)[0] == pytest.approx(5.0, abs=1.0)
    ahead = [h for h in res.hazards if h.sector == "ahead"]
    assert [h.kind for h in ahead] == ["wall"] and ahead[0].distance_m == pytest.approx(2.9, abs=0.1)
    assert not [h for h in res.hazards if h.kind == "drop_off"]


def test_road_seen_from_the_kerb_is_floor_not_in_view_never_clear_nor_a_fake_step():
    # Standing 0.3 m before a 13 cm kerb, looking at the road: the floor the user stands on is out
    # of view, the road is 13 cm below the calibrated height. Not "clear", no drop-off at a made-up
    # distance; a car on the road is still reported.
    car = (-1.0, 1.0, 4.0, 6.0, -0.13, 1.4)
    res = run(Scene(boxes=[car], step_y_m=0.3, step_depth_m=0.13), pitch=12.0, roll=1.0)
    assert res.status == "floor_not_in_view" and not res.floor_visible and res.clear_ahead_m is None
    assert not [h for h in res.hazards if h.kind == "drop_off"]
    ahead = [h for h in res.hazards if h.sector == "ahead"]
    assert ahead and ahead[0].kind in ("obstacle", "wall") and ahead[0].distance_m == pytest.approx(4.0, abs=0.2)


def test_kerb_with_the_floor_before_it_is_still_a_drop_off():
    res = run(Scene(step_y_m=2.0, step_depth_m=0.12), pitch=25.0, roll=3.0, err_deg=(1.5, -1.0))
    assert res.status == "ok"
    ahead = [h for h in res.hazards if h.sector == "ahead"]
    assert ahead and ahead[0].kind == "drop_off" and ahead[0].distance_m == pytest.approx(2.0, abs=0.1)


def test_plane_uncertainty_widens_the_tolerance_only_where_the_floor_was_not_seen():
    from services.obstacles import classify as cl
    from services.obstacles.floor import prior_plane

    T = camera_pose(0, 0, 1.6, 0, 30, 0)
    depth = render_depth(Scene(), T)
    det = ObstacleDetector(CFG, D455_640, 1.6, calibrated=True)
    fitted = det.process(depth, 0, attitude(T)).plane
    cells = cl.downsample_depth(depth, CFG.grid_step_px)
    g_fit = cl.geometry(det.grid, cells, fitted, CFG)
    g_prior = cl.geometry(det.grid, cells, prior_plane(fitted.up, 1.6, True), CFG)
    far = (g_fit.horiz_m > 2.5) & (g_fit.horiz_m < 3.0)
    base = cl.floor_tolerance_m(g_fit.horiz_m[far], CFG.floor_tol_base_m, CFG.floor_tol_per_m, CFG.floor_tol_per_m2)
    assert np.median(g_fit.tol_m[far] - base) < 0.01  # the depth saw this floor
    assert np.median(g_prior.tol_m[far] - base) > 0.05  # 2 deg of attitude doubt at 2.7 m


class _Res:
    """The fields of a FrameResult the online calibration reads."""

    def __init__(self, h, near=0.8, cells=1500, hazards=()):
        self.measured_height_m, self.fit_near_m, self.fit_cells, self.hazards = h, near, cells, list(hazards)


def test_online_calibration_adopts_refreshes_and_says_a_stale_height():
    oc = cal.OnlineCalibration(None, 1.75)
    events = [oc.update(_Res(1.55 + 0.005 * np.sin(k)), k / 30) for k in range(int(cal.ADOPT_SPAN_S * 30) + 1)]
    adopted = [k for k, e in enumerate(events) if e is not None and e.kind == "adopted"]
    # once, after most of ADOPT_SPAN_S of clear views (in seconds: the same at any frame rate)
    assert len(adopted) == 1 and adopted[0] / 30 >= cal.VIEW_SPAN_SHARE * cal.ADOPT_SPAN_S
    assert oc.calibrated and oc.height_m == pytest.approx(1.55, abs=0.01)
    oc10 = cal.OnlineCalibration(None, 1.75)  # 10 fps: adopted after the same time
    at = [k for k in range(40) if (e := oc10.update(_Res(1.55), k / 10)) is not None and e.kind == "adopted"]
    assert at and at[0] / 10 == pytest.approx(adopted[0] / 30, abs=0.15)
    # Another user (15 cm shorter) with this stored height: said once, then replaced after
    # REPLACE_SPAN_S of consistently disagreeing clear views of the floor.
    oc = cal.OnlineCalibration(1.62, 1.75)
    kinds = [e.kind for k in range(int(cal.REPLACE_SPAN_S * 30) + 2 * int(cal.ADOPT_SPAN_S * 30))
             if (e := oc.update(_Res(1.47), k / 30)) is not None]
    assert kinds[0] == "disagrees" and kinds.count("disagrees") == 1 and "replaced" in kinds
    assert oc.height_m == pytest.approx(1.47, abs=0.005)
    # Agreeing floor only nudges; a lower road seen from far (not the floor under the feet) and
    # frames with a hazard ahead change nothing.
    oc = cal.OnlineCalibration(1.60, 1.75)
    for k in range(600):
        assert oc.update(_Res(1.47, near=1.8), k / 30) is None
        assert oc.update(_Res(1.47, hazards=[type("H", (), {"sector": "ahead"})()]), k / 30) is None
    assert oc.height_m == 1.60
    oc.update(_Res(1.62), 0.0)
    assert 1.60 < oc.height_m < 1.601


def test_offline_eval_calibrates_like_the_node():
    # No height given: the evaluator starts uncalibrated and adopts the floor's height from the
    # depth fits, as the node does (it used to stay "uncalibrated" for a whole walk).

    T = camera_pose(0, 0, 1.52, 0, 40, 2)
    depth = render_depth(Scene(), T)
    runner = Runner(ObstaclesConfig(user_height_m=1.85))
    runner.intrinsics(D455_640)
    from services.obstacles.synth import accel_at_rest

    a = accel_at_rest(T)
    statuses = []
    for k in range(int(cal.ADOPT_SPAN_S * 30) + 5):
        stamp = 1_000_000_000 + k * 33_333_333
        runner.att.update([stamp], [a], [[0.0, 0.0, 0.0]])
        statuses.append(runner.frame(depth, stamp, None).status)
    assert statuses[0] == "uncalibrated" and statuses[-1] == "ok"
    assert runner.det.camera_height_m == pytest.approx(1.52, abs=0.01)
    assert [e["kind"] for e in runner.calibration_events] == ["adopted"]


def test_step_down_is_still_said_after_its_edge_went_below_the_view():
    # Walking at 1.2 m/s towards a 14 cm kerb, head 12 deg down: the lowest image row meets the
    # ground 1.66 m ahead, so the edge leaves the view there. The warning is kept for DROP_HOLD_S
    # (at most at the nearest lower ground in view), then the status alone says the floor is not
    # in view (standing at the kerb looking at the road: no made-up distance forever).
    from services.obstacles.detector import DROP_HOLD_S

    det = ObstacleDetector(CFG, D455_640, 1.6, calibrated=True)
    scene = Scene(step_y_m=3.0, step_depth_m=0.14)
    frame_ns = 33_333_333
    out = []
    k = 0
    y = 0.6
    while y < 2.0:  # edge 2.4 m -> 1.0 m ahead
        T = camera_pose(0, y, 1.6, 0, 12.0, 1.0)
        res = det.process(render_depth(scene, T), k * frame_ns, attitude(T))
        out.append((3.0 - y, res))
        k += 1
        y += 1.2 * frame_ns * 1e-9
    seen = [(d, r) for d, r in out if d > 1.8]
    assert all(any(h.kind == "drop_off" and h.sector == "ahead" for h in r.hazards) for d, r in seen[2:])
    below = [(d, r) for d, r in out if d < 1.5]
    assert below and all(r.status == "floor_not_in_view" for d, r in below)
    for d, r in below:
        drops = [h for h in r.hazards if h.kind == "drop_off" and h.sector == "ahead"]
        assert drops and drops[0].distance_m <= 1.75 and "below the view" in r.detail  # <= where the view starts
    # Standing still at the kerb looking at the road: the hold runs out.
    stop_k = k
    while (k - stop_k) * frame_ns * 1e-9 < DROP_HOLD_S + 0.3:
        res = det.process(render_depth(scene, T), k * frame_ns, attitude(T))
        k += 1
    assert res.status == "floor_not_in_view" and res.clear_ahead_m is None
    assert not [h for h in res.hazards if h.kind == "drop_off"]


def test_with_odometry_the_edge_below_the_view_comes_nearer_as_the_user_walks_and_stays_while_waiting():
    # The same walk with odometry/pose: the held edge's distance is the last measured one less
    # the distance walked ("Stop. Step down ahead, very close." at the kerb, not the 1.5-1.7 m
    # where the view starts), it stays while the user waits at the kerb, and goes once they have
    # stepped past it or turned away.
    from services.obstacles.detector import DROP_HOLD_S

    det = ObstacleDetector(CFG, D455_640, 1.6, calibrated=True)
    scene = Scene(step_y_m=3.0, step_depth_m=0.14)
    frame_ns = 33_333_333
    k, y = 0, 0.6

    def frame(T, walked_m, heading_deg=0.0):
        nonlocal k
        stamp = k * frame_ns
        det.travel.on_pose(stamp, walked_m, heading_deg, True)
        k += 1
        return det.process(render_depth(scene, T), stamp, attitude(T))

    errors = []
    while y < 2.65:  # edge 2.4 m -> 0.35 m ahead (the toes at the kerb)
        T = camera_pose(0, y, 1.6, 0, 12.0, 1.0)
        r = frame(T, y - 0.6)
        drops = [h for h in r.hazards if h.kind == "drop_off" and h.sector == "ahead"]
        if 3.0 - y < 1.5:
            assert drops and "below the view" in r.detail
            errors.append(drops[0].distance_m - (3.0 - y))
        y += 1.2 * frame_ns * 1e-9
    assert errors and max(errors) < 0.15 and min(errors) > -0.3, errors  # never much farther than it is
    # Waiting at the kerb (odometry: standing), far longer than the hold without odometry.
    for _ in range(int((DROP_HOLD_S + 3.0) / (frame_ns * 1e-9))):
        r = frame(T, y - 0.6)
    drops = [h for h in r.hazards if h.kind == "drop_off" and h.sector == "ahead"]
    assert drops and drops[0].distance_m < 0.5 and r.status == "floor_not_in_view"
    # Turned away (90 deg, still looking at the lower ground): no longer ahead.
    for _ in range(5):
        r = frame(T, y - 0.6, 90.0)
    assert not [h for h in r.hazards if h.kind == "drop_off"]


def test_travel_uses_odometry_when_fresh_and_a_brisk_pace_otherwise():
    from services.obstacles.motion import ASSUMED_WALKING_SPEED_MPS, Travel

    tr = Travel()
    s = 1_000_000_000
    for i in range(11):  # 1 s at 0.8 m/s, turning 2 deg per pose
        tr.on_pose(s + i * 100_000_000, 0.08 * i, 2.0 * i, True)
    m = tr.since(s + 200_000_000, s + 1_000_000_000)
    assert m.source == "odometry" and m.walked_m == pytest.approx(0.64) and m.turned_deg == pytest.approx(16.0)
    # Poses stopped (link cut): the time since the sighting at the assumed pace.
    m = tr.since(s + 200_000_000, s + 3_000_000_000)
    assert m.source == "assumed" and m.walked_m == pytest.approx(2.8 * ASSUMED_WALKING_SPEED_MPS)
    # A sighting older than the poses kept: not comparable, assumed.
    assert tr.since(s - 1_000_000_000, s + 1_000_000_000).source == "assumed"
    # Odometry restarted (walked distance from 0 again) and invalid poses: old samples dropped.
    tr.on_pose(s + 1_050_000_000, 2.0, 0.0, True)
    tr.on_pose(s + 1_100_000_000, 0.0, 0.0, True)
    tr.on_pose(s + 1_200_000_000, 5.0, 0.0, False)
    assert tr.since(s + 500_000_000, s + 1_150_000_000).source == "assumed"


def test_uncalibrated_walk_to_a_kerb_does_not_adopt_the_road_seen_beyond_it():
    # Uncalibrated, walking up to a 13 cm kerb at 10 fps, then waiting at it looking at the road:
    # the edge goes below the view and the road is the only ground in view, a plane 13 cm lower.
    # It used to be adopted as the floor (camera "1.73 m" for 1.60 m), and once the user stepped
    # onto the road the road itself was a 13 cm obstacle all around ("Stop. Obstacle ahead").
    from services.obstacles.synth import accel_at_rest

    runner = Runner(ObstaclesConfig())
    runner.intrinsics(D455_640)
    scene = Scene(step_y_m=3.0, step_depth_m=0.13)
    frame_ns = 100_000_000
    k = 0

    def feed(T, depth=None):
        nonlocal k
        stamp = 1_000_000_000 + k * frame_ns
        k += 1
        runner.att.update([stamp], [accel_at_rest(T)], [[0.0, 0.0, 0.0]])
        return runner.frame(render_depth(scene, T) if depth is None else depth, stamp, None)

    for i in range(20):  # 1 m/s from 3.0 m to 1.0 m before the edge: the kerb is seen, then not
        feed(camera_pose(0, 0.1 * i, 1.6, 0, 12.0, 1.0))
    T = camera_pose(0, 2.6, 1.6, 0, 12.0, 1.0)  # waiting 0.4 m before the edge
    depth = render_depth(scene, T)
    for _ in range(int(2 * cal.ADOPT_SPAN_S * 10)):
        feed(T, depth)
    assert not runner.online.calibrated or runner.online.height_m == pytest.approx(1.6, abs=0.04)
    # On the road (camera 1.60 m above it): the road is the floor, adopted, nothing around.
    T = camera_pose(0, 3.6, 1.6 - 0.13, 0, 12.0, 1.0)
    depth = render_depth(scene, T)
    for _ in range(int(1.5 * cal.ADOPT_SPAN_S * 10)):
        res = feed(T, depth)
    assert runner.online.calibrated and runner.online.height_m == pytest.approx(1.6, abs=0.02)
    assert res.status == "ok" and res.hazards == []


def test_travel_takes_small_steps_back_of_the_walked_distance_and_extrapolates_at_the_measured_speed():
    from services.obstacles.motion import Travel

    tr = Travel()
    s = 1_000_000_000
    for i, d in enumerate([0.0, 0.1, 0.2, 0.3, 0.25, 0.3]):  # the chord meter steps back 5 cm
        tr.on_pose(s + i * 100_000_000, d, 0.0, True)
    m = tr.since(s, s + 500_000_000)
    assert m.source == "odometry" and m.walked_m == pytest.approx(0.3)
    # Standing for a while, then a frame whose own pose is not in yet: no made-up walk.
    for i in range(6, 12):
        tr.on_pose(s + i * 100_000_000, 0.3, 0.0, True)
    assert tr.since(s, s + 1_200_000_000).walked_m == pytest.approx(0.3)
    # Walking at 1 m/s: the 0.1 s past the newest pose adds 0.1 m.
    for i in range(12, 18):
        tr.on_pose(s + i * 100_000_000, 0.3 + 0.1 * (i - 11), 0.0, True)
    assert tr.since(s, s + 1_800_000_000).walked_m == pytest.approx(0.9 + 0.1, abs=0.02)
