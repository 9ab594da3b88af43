"""Head height in view: looking down steeply, what hangs at head height ahead is out of the view.

The D455's 640x480 depth sees about 32 deg above its optical axis, so from about 30 deg of pitch
down the top of the view is below the head 3 m ahead (speak_distance_m) and an overhang there
(a branch, a sign, a truck mirror) cannot be seen: the result must say so (``head_in_view``
False, the detail), not let "no hazard" pass for "clear at head height".
"""

import math

import numpy as np
import pytest

from schemas.messages import Obstacles
from services.obstacles import evaluate
from services.obstacles.attitude import Attitude
from services.obstacles.config import ObstaclesConfig
from services.obstacles.detector import HEAD_VIEW_HYSTERESIS_M, FrameResult, ObstacleDetector, head_top_m
from services.obstacles.node import header
from services.obstacles.synth import D455_640, Scene, camera_pose, render_depth, up_in_camera

CFG = ObstaclesConfig()
#: A board hanging at head height 1.5 m ahead, its lowest edge at 1.65 m (under the 1.75 m head).
BOARD = (-0.5, 0.5, 1.5, 1.7, 1.65, 1.9)


def run(scene, pitch, roll=0.0, h=1.6, frames=3, det=None):
    T = camera_pose(0, 0, h, 0, pitch, roll)
    depth = render_depth(scene, T)
    det = det or ObstacleDetector(CFG, D455_640, h, calibrated=True)
    res = None
    for k in range(frames):
        res = det.process(depth, k * 33_000_000, Attitude(up_in_camera(T), False, 0.0))
    return res


@pytest.mark.parametrize("pitch", [0.0, 5.0, 10.0])
def test_walking_pitch_sees_head_height(pitch):
    res = run(Scene(), pitch)
    assert res.status == "ok" and res.floor_visible
    assert res.head_in_view is True
    assert res.head_view_top_m >= head_top_m(CFG, 1.6)
    assert "head height" not in res.detail
    assert det_message(res).head_in_view is True


@pytest.mark.parametrize("roll", [0.0, 8.0])
def test_looking_down_45_deg_says_head_height_is_not_in_view(roll):
    res = run(Scene(), 45.0, roll)
    # The floor is seen perfectly: the status keeps saying that; head height is the flag.
    assert res.status == "ok" and res.floor_visible and res.hazards == []
    assert res.head_in_view is False
    # 3 m ahead the top ray (13 deg below the horizon) is at 1.6 - 3 tan 13 deg = 0.9 m.
    top = 1.6 - 3.0 * math.tan(math.radians(45.0 - math.degrees(math.atan(238.6 / 386.0))))
    assert res.head_view_top_m == pytest.approx(top, abs=0.05)
    assert "head height not in view" in res.detail and "1.75 m" in res.detail
    msg = det_message(res)
    assert msg.head_in_view is False
    assert Obstacles.decode(msg.encode()).head_in_view is False


def test_the_gap_it_closes_a_board_at_head_height_is_unseen_looking_down():
    """Looking down 45 deg a board at head height 1.5 m ahead is not in the depth at all: no hazard,
    and only head_in_view says the way is not known to be clear there. At 10 deg it is seen."""
    down = run(Scene(boxes=[BOARD]), 45.0)
    assert [h for h in down.hazards if h.sector == "ahead"] == []
    assert down.head_in_view is False
    level = run(Scene(boxes=[BOARD]), 10.0)
    assert any(h.sector == "ahead" and h.kind == "overhang" for h in level.hazards)
    assert level.head_in_view is True


def test_threshold_follows_the_geometry_and_has_hysteresis():
    """In view up to where the top of the view reaches the head (1.75 m) 3 m ahead: for a 1.63 m
    camera 0.12 m above it, atan(0.12 / 3) = 2.3 deg above the horizon, so 31.5 - 2.3 = 29.2 deg of
    pitch. Once out, it must come back HEAD_VIEW_HYSTERESIS_M higher before it counts as in view."""
    h = 1.63
    assert run(Scene(), 28.5, h=h, frames=1).head_in_view is True
    assert run(Scene(), 30.0, h=h, frames=1).head_in_view is False
    det = ObstacleDetector(CFG, D455_640, h, calibrated=True)
    assert run(Scene(), 35.0, h=h, frames=1, det=det).head_in_view is False
    back = run(Scene(), 28.5, h=h, frames=1, det=det)  # just in view, but not by the margin
    assert back.head_in_view is False and back.head_view_top_m < head_top_m(CFG, h) + HEAD_VIEW_HYSTERESIS_M
    assert run(Scene(), 25.0, h=h, frames=1, det=det).head_in_view is True


def test_a_taller_user_than_configured_needs_the_view_higher():
    """The head top is at least camera_below_head_top_m above the measured camera height."""
    assert head_top_m(CFG, 1.60) == pytest.approx(CFG.user_height_m)
    assert head_top_m(CFG, 1.85) == pytest.approx(1.85 + CFG.camera_below_head_top_m)


def test_no_depth_is_not_judged():
    det = ObstacleDetector(CFG, D455_640, 1.6, True)
    res = det.process(np.zeros((480, 640), np.float32), 0, Attitude(up_in_camera(camera_pose(0, 0, 1.6, 0, 45)),
                                                                    False, 0.0))
    assert res.status == "no_depth" and res.head_in_view is None
    assert det.message(res, header(0, "camera_front")).head_in_view is None


def test_eval_never_counts_a_head_not_in_view_frame_as_plain_ok():
    """A clear frame whose view does not reach head height is not an "ok" clear frame, and an
    overhang missed there is still a miss (told to the user, counted apart)."""
    def frame(head_in_view):
        r = FrameResult(0, "ok", "", True, None, np.zeros((2, 2), np.uint8), [], [], 3.0)
        r.head_in_view = head_in_view
        return r

    sc = evaluate.Scorer()
    sc.add(frame(True), [], 1)
    sc.add(frame(False), [], 2)
    board = {"id": "o", "kind": "overhang", "subtype": "overhang", "range_m": 1.5, "ahead_m": 1.5, "in_view": True}
    sc.add(frame(False), [board], 3)
    out = sc.summary()
    assert out["clear_frames"] == 2
    assert out["clear_frames_by_status"] == {"ok": 1, "ok+head_not_in_view": 1}
    assert out["recall"]["overhang"] == 0.0
    assert out["missed_with_head_not_in_view"] == {"overhang": 1}
    # a box at the feet missed there is not excused by head height being out of view
    box = {"id": "b", "kind": "obstacle", "subtype": "box", "range_m": 1.5, "ahead_m": 1.5, "in_view": True}
    sc.add(frame(False), [box], 4)
    assert sc.summary()["missed_with_head_not_in_view"] == {"overhang": 1}


def det_message(res):
    return ObstacleDetector(CFG, D455_640, 1.6, True).message(res, header(0, "camera_front"))
