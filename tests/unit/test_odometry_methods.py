"""Each method on small ray-cast scenes with a known camera motion."""

import math

import numpy as np
import pytest

from services.odometry import pose as se3
from services.odometry.config import OdometryConfig
from services.odometry.fit import FrameFit
from services.odometry.flow import FlowOdometry
from services.odometry.synth import Plane, Scene, default_intrinsics, room
from services.odometry.xshape import XShapeOdometry

FRAME_NS = 33_333_333


@pytest.fixture(scope="module")
def corridor():
    intr = default_intrinsics(320, 240)
    return intr, Scene(room(seed=3), intr)


def _motion(forward_m=0.04, yaw_deg=1.0, pitch_deg=0.5, side_m=0.005):
    return se3.make(se3.exp_so3([math.radians(pitch_deg), math.radians(yaw_deg), 0.0]), [side_m, 0.0, forward_m])


def test_flow_pnp_recovers_6dof_step(corridor):
    intr, scene = corridor
    T1 = _motion()
    c0, d0 = scene.render(np.eye(4))
    c1, d1 = scene.render(T1)
    fo = FlowOdometry(intr, OdometryConfig())
    fo.step(c0, d0, 0)
    r = fo.step(c1, d1, FRAME_NS)
    assert r.ok and r.source == "flow"
    t_err, r_err = se3.relative_error(np.eye(4), r.T_prev_cur, np.eye(4), T1)
    assert t_err < 0.004 and r_err < 0.1


def test_flow_falls_back_to_descriptors_on_a_wide_baseline(corridor):
    intr, scene = corridor
    T1 = se3.make(se3.exp_so3([0.0, math.radians(15), 0.0]), [0.1, 0.0, 0.4])
    c0, d0 = scene.render(np.eye(4))
    c1, d1 = scene.render(T1)
    fo = FlowOdometry(intr, OdometryConfig())
    fo.step(c0, d0, 0)
    r = fo.step(c1, d1, int(1e9))
    assert r.ok
    t_err, r_err = se3.relative_error(np.eye(4), r.T_prev_cur, np.eye(4), T1)
    assert t_err < 0.02 and r_err < 0.5


def test_wide_baseline_pose_is_solved_again_from_corners_retracked_from_the_orb_pose(corridor):
    # ORB alone matches a fraction of the corners on a wide baseline; re-tracking the previous
    # frame's corners from its pose (guided_retrack) solves the pose from many more
    intr, scene = corridor
    T1 = se3.make(se3.exp_so3([0.0, math.radians(15), 0.0]), [0.1, 0.0, 0.4])
    c0, d0 = scene.render(np.eye(4))
    c1, d1 = scene.render(T1)
    out = {}
    for guided in (False, True):
        fo = FlowOdometry(intr, OdometryConfig(guided_retrack=guided))
        fo.step(c0, d0, 0)
        r = fo.step(c1, d1, int(1e9))
        assert r.ok and r.source == "orb"
        out[guided] = (r.inliers, *se3.relative_error(np.eye(4), r.T_prev_cur, np.eye(4), T1))
    (n_orb, t_orb, r_orb), (n_guided, t_guided, r_guided) = out[False], out[True]
    assert n_guided > 2 * n_orb
    assert t_guided < 0.004 and r_guided < 0.05
    assert t_guided < t_orb / 2 and r_guided < r_orb / 2


def test_flow_paper_mode_forward_with_gyro(corridor):
    intr, scene = corridor
    T1 = _motion(forward_m=0.05, yaw_deg=1.0, pitch_deg=0.0, side_m=0.0)
    c0, d0 = scene.render(np.eye(4))
    c1, d1 = scene.render(T1)
    fo = FlowOdometry(intr, OdometryConfig(), mode="paper")
    fo.step(c0, d0, 0)
    r = fo.step(c1, d1, FRAME_NS, R_prev_cur_gyro=T1[:3, :3])
    assert r.ok
    assert abs(r.T_prev_cur[2, 3] - 0.05) < 0.01


def test_flow_refuses_a_textureless_view():
    intr = default_intrinsics(320, 240)
    c = np.full((240, 320, 3), 128, np.uint8)
    d = np.full((240, 320), 2.0, np.float32)
    fo = FlowOdometry(intr, OdometryConfig())
    fo.step(c, d, 0)
    r = fo.step(c, d, FRAME_NS)
    assert not r.ok


def test_flow_ignores_a_moving_body(corridor):
    intr, _ = corridor
    # a textured panel (a person-sized minority of the view) crossing in front, moving 1.5 m/s sideways, over the static corridor
    planes = room(seed=3) + [Plane((0.0, 0.0, -1.0), -2.0, 77, speed_mps=(1.5, 0.0, 0.0), extent=(-0.3, 0.3, -0.5, 0.4))]
    scene = Scene(planes, intr)
    T1 = _motion()
    c0, d0 = scene.render(np.eye(4), 0.0)
    c1, d1 = scene.render(T1, FRAME_NS * 1e-9)
    fo = FlowOdometry(intr, OdometryConfig())
    fo.step(c0, d0, 0)
    r = fo.step(c1, d1, FRAME_NS)
    assert r.ok
    t_err, r_err = se3.relative_error(np.eye(4), r.T_prev_cur, np.eye(4), T1)
    assert t_err < 0.006 and r_err < 0.15


def test_fit_finds_zoom_and_shift_metric_from_depth(corridor):
    intr, scene = corridor
    T1 = _motion(forward_m=0.05, yaw_deg=0.8, pitch_deg=-0.5, side_m=0.0)
    c0, d0 = scene.render(np.eye(4))
    c1, d1 = scene.render(T1)
    ff = FrameFit(intr, OdometryConfig())
    ff.step(c0, d0)
    r = ff.step(c1, d1, roll_rad=0.0, want_mask=True)
    assert r.ok
    assert abs(r.forward_m - 0.05) < 0.008
    assert abs(math.degrees(r.yaw_rad) - 0.8) < 0.15 and abs(math.degrees(r.pitch_rad) + 0.5) < 0.15
    assert r.mask.shape == (240, 320) and r.mask.mean() / 255 < 0.05


def test_fit_mask_marks_the_moving_object(corridor):
    intr, _ = corridor
    planes = room(seed=3) + [Plane((0.0, 0.0, -1.0), -2.5, 78, speed_mps=(1.2, 0.0, 0.0), extent=(-0.4, 0.4, -0.8, 0.6))]
    scene = Scene(planes, intr)
    T1 = _motion(forward_m=0.03, yaw_deg=0.0, pitch_deg=0.0, side_m=0.0)
    c0, d0 = scene.render(np.eye(4), 0.0)
    c1, d1 = scene.render(T1, 0.05)
    ff = FrameFit(intr, OdometryConfig())
    ff.step(c0, d0)
    r = ff.step(c1, d1, want_mask=True)
    mask = r.mask > 0
    panel = (d0 > 0) & (d0 < 2.6)  # pixels of the moving panel in the old frame
    assert mask[panel].mean() > 3 * max(mask[~panel].mean(), 0.01)


def test_xshape_wall_forward_and_rejections():
    intr = default_intrinsics(320, 240)
    wall = [Plane((0.0, 0.0, -1.0), -3.0, 5)]
    scene = Scene(wall, intr)
    xs = XShapeOdometry(intr, OdometryConfig())
    _, d0 = scene.render(np.eye(4))
    _, d1 = scene.render(se3.make(np.eye(3), [0.0, 0.0, 0.06]))
    xs.step(d0, 0)
    r = xs.step(d1, FRAME_NS, R_prev_cur_gyro=np.eye(3))
    assert r.ok and abs(r.forward_m - 0.06) < 0.005
    # the wall jumps 0.3 m in one frame (9 m/s): a dynamic body, rejected
    _, d2 = scene.render(se3.make(np.eye(3), [0.0, 0.0, 0.36]))
    r = xs.step(d2, 2 * FRAME_NS)
    assert not r.ok and "dynamic" in r.reason
    # a corridor (floor, walls far away) is not a smooth block
    _, dc = Scene(room(), intr).render(np.eye(4))
    r = XShapeOdometry(intr, OdometryConfig()).step(dc, 0)
    assert not r.ok and r.wall is None


def test_pnp_ransac_gives_the_same_pose_whatever_drew_from_opencvs_generator(corridor):
    import cv2

    intr, scene = corridor
    T1 = _motion(forward_m=0.3, yaw_deg=6.0)
    c0, d0 = scene.render(np.eye(4))
    c1, d1 = scene.render(T1)
    poses = []
    for draws in (0, 7):
        cv2.setRNGSeed(draws)
        cv2.randu(np.zeros(draws + 1), 0, 1)  # something else in the process used the generator
        fo = FlowOdometry(intr, OdometryConfig())
        fo.step(c0, d0, 0)
        poses.append(fo.step(c1, d1, FRAME_NS).T_prev_cur)
    assert np.array_equal(poses[0], poses[1])


def test_same_set_steps_do_not_jump_when_points_leave(corridor):
    """The keyframe's depth is 3 % long on the left half (a depth camera's error is partly the
    same over a region); the chain is exact on the right. When the left tracks leave (as at an
    image edge), the keyframe-relative pose jumps to the right half's answer, and the default
    step carries that jump into the chain; a step solved from one point set in both frames
    (``same_set_steps``) does not."""
    intr, scene = corridor
    poses = [se3.make(se3.exp_so3([0.0, math.radians(0.3 * i), 0.0]), [0.0, 0.0, 0.03 * i]) for i in range(8)]

    def step_errors_deg(same: bool) -> list[float]:
        fo = FlowOdometry(intr, OdometryConfig(same_set_steps=same, keyframe_min_ratio=0.0, min_points=5))
        errs = []
        for i, T in enumerate(poses):
            c, d = scene.render(T)
            if i == 0:
                d = d.copy()
                d[:, : intr.width // 2] *= 1.03
            if i == 5:
                fo._keep(fo.tracks, fo.tracks[:, 0] > intr.cx_px + 10)  # the left half leaves
            r = fo.step(c, d, i * FRAME_NS)
            if i > 0:
                assert r.ok and fo.keyframes == 1
                truth = se3.inv(poses[i - 1]) @ T
                errs.append(se3.angle_deg(r.T_prev_cur[:3, :3].T @ truth[:3, :3]))
        return errs

    default, same = step_errors_deg(False), step_errors_deg(True)
    assert default[4] > 0.2  # the jump, in the step where the points left
    assert same[4] < 0.25 * default[4]
    assert max(same[1:]) < 0.1
