"""Cases an audit found reported as "ok, no hazard" (the way clear) while it was not."""

import numpy as np
import pytest

from services.obstacles.attitude import Attitude
from services.obstacles.config import ObstaclesConfig
from services.obstacles.detector import ObstacleDetector
from services.obstacles.synth import D455_640, Scene, camera_pose, render_depth, up_in_camera

CFG = ObstaclesConfig()


def run(depth, T, h=1.6, frames=3):
    det = ObstacleDetector(CFG, D455_640, h, calibrated=True)
    res = None
    for k in range(frames):
        res = det.process(depth, k * 33_000_000, Attitude(up_in_camera(T), False, 0.0))
    return res


def ahead(res, kind=None):
    return [h for h in res.hazards if h.sector == "ahead" and (kind is None or h.kind == kind)]


def test_a_thing_with_no_depth_in_the_path_is_unknown_not_clear():
    # A black / glass box 2 m ahead returns no depth; looking 20 deg down the floor at the feet
    # is most of the 0-3 m corridor, so its share of no depth over the whole corridor is small.
    T = camera_pose(0, 0, 1.6, 0, 20, 0)
    box = (-0.25, 0.25, 2.0, 2.4, 0.0, 1.0)
    seen = render_depth(Scene(boxes=[box]), T)
    depth = seen.copy()
    depth[np.abs(seen - render_depth(Scene(), T)) > 1e-4] = 0  # the box's pixels: no depth
    res = run(depth, T)
    hz = ahead(res)
    assert hz and hz[0].kind == "unknown" and hz[0].distance_m <= 2.1  # its front: 2.0 m (4x4 cells)
    # clear_ahead_m never extends across the gap (the floor beyond it is seen, the gap is not).
    assert res.clear_ahead_m is None or res.clear_ahead_m <= 2.1
    first = run(depth, T, frames=1)  # not yet a raised hazard (2 of 3 frames): still not past it
    assert first.clear_ahead_m is None or first.clear_ahead_m <= 2.1


def test_a_drop_deeper_than_the_range_is_a_drop_off():
    # A 1.5 m drop (loading dock, platform edge) 2.5 m ahead: the ground beyond it reads deeper
    # than max_range_m, yet it is where the floor should be.
    T = camera_pose(0, 0, 1.6, 0, 25, 0)
    res = run(render_depth(Scene(step_y_m=2.5, step_depth_m=1.5), T), T)
    drops = ahead(res, "drop_off")
    assert drops and drops[0].distance_m == pytest.approx(2.5, abs=0.15)


def test_with_head_roll_a_pole_straight_ahead_is_ahead():
    # 15 deg of roll must not swing the "ahead" corridor sideways off the walking direction.
    T = camera_pose(0, 0, 1.6, 0, 10, 15)
    res = run(render_depth(Scene(boxes=[(-0.1, 0.1, 2.6, 2.8, 0.0, 1.2)]), T), T)
    hz = ahead(res)
    assert hz and hz[0].kind in ("obstacle", "wall") and hz[0].distance_m == pytest.approx(2.6, abs=0.4)


def test_a_deep_step_down_is_still_said_after_its_edge_went_below_the_view():
    # Walking up to a 1 m drop, head 15 deg down: once its edge leaves the view the lower ground
    # is outside the floor fit's band (no floor-like ground at all), the warning is kept.
    det = ObstacleDetector(CFG, D455_640, 1.6, calibrated=True)
    scene = Scene(step_y_m=4.0, step_depth_m=1.0)
    out = []
    for k, y in enumerate(np.arange(2.0, 3.0, 0.1)):  # edge 2.0 m -> 1.1 m ahead
        T = camera_pose(0, y, 1.6, 0, 15, 0)
        res = det.process(render_depth(scene, T), k * 90_000_000, Attitude(up_in_camera(T), False, 0.0))
        out.append((4.0 - y, res))
    d, last = out[-1]
    assert d == pytest.approx(1.1, abs=0.01)
    drops = ahead(last, "drop_off")
    assert drops and drops[0].distance_m <= 1.3
