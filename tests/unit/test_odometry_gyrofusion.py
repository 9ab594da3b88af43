"""Online gyro bias from the visual rotation and the gyro check of visual steps (gyrofusion.py)."""

import math

import numpy as np

from services.odometry.gyrofusion import GyroBiasFusion, visual_rotation_sigma_rad
from services.odometry.pose import angle_deg, exp_so3

DT_S = 1.0 / 30
VISUAL_SIGMA_RAD = 3e-4


def _walk(n_frames, bias, seed=0, outlier_every=0):
    """Head motion of a walker (step-rate nod and roll, slow turns): per frame (true step, gyro
    step with ``bias`` and white noise, visual step with white noise, some of them wrong)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_frames):
        t = k * DT_S
        w = np.array([0.05 * math.sin(2 * math.pi * 1.9 * t), 0.3 * math.sin(2 * math.pi * 0.2 * t),
                      0.03 * math.sin(2 * math.pi * 0.95 * t)])
        R_true = exp_so3(w * DT_S)
        R_gyro = exp_so3((w + bias + rng.normal(0, 2e-4 / math.sqrt(DT_S), 3)) * DT_S)
        R_vis = R_true @ exp_so3(rng.normal(0, VISUAL_SIGMA_RAD, 3))
        if outlier_every and k % outlier_every == outlier_every - 1:
            R_vis = R_true @ exp_so3(np.array([0.0, 0.02, 0.0]))  # a dynamic body fooled this frame's PnP
        out.append((R_true, R_gyro, R_vis))
    return out


def _run(frames, check=True):
    f = GyroBiasFusion()
    R_est, R_true = np.eye(3), np.eye(3)
    for Rt, Rg, Rv in frames:
        f.predict(DT_S)
        Rc = f.corrected(Rg, np.zeros(3), DT_S)
        R, _ = f.fuse(Rc, Rv, VISUAL_SIGMA_RAD, DT_S) if check else (Rv, True)
        R_est, R_true = R_est @ R, R_true @ Rt
    return f, angle_deg(R_true.T @ R_est)


def test_bias_is_learnt_while_walking():
    bias = np.array([0.004, -0.006, 0.003])
    f, _ = _run(_walk(40 * 30, bias))
    assert np.linalg.norm(f.bias - bias) < 1.5e-3, f.bias  # from 7.8e-3 unknown at the start
    assert f.bias_sigma_radps() < 1e-3
    assert f.rejected <= 3  # good visual steps pass the gate


def test_a_visual_rotation_off_the_gyro_is_replaced_and_the_heading_holds():
    bias = np.array([0.0, 0.004, 0.0])
    frames = _walk(30 * 30, bias, outlier_every=45)
    n_bad = len(frames) // 45
    f, err_checked = _run(frames)
    _, err_unchecked = _run(frames, check=False)
    assert f.rejected >= n_bad - 2
    assert err_unchecked > 0.8 * n_bad * math.degrees(0.02)  # each bad frame turned the rest of the walk
    # what is left is the visual noise's own random walk (sigma * sqrt(n) ~ 0.5 deg here)
    floor_deg = math.degrees(VISUAL_SIGMA_RAD * math.sqrt(len(frames)))
    assert err_checked < 2.0 * floor_deg, (err_checked, floor_deg)


def test_without_a_visual_rotation_the_gyro_is_used_as_is():
    f = GyroBiasFusion()
    f.predict(DT_S)
    Rg = exp_so3(np.array([0.0, 0.01, 0.0]))
    Rc = f.corrected(Rg, np.zeros(3), DT_S)
    R, passed = f.fuse(Rc, None, VISUAL_SIGMA_RAD, DT_S)
    assert not passed and np.allclose(R, Rg)


def test_visual_sigma_falls_with_inliers():
    assert visual_rotation_sigma_rad(100, 380.0) < visual_rotation_sigma_rad(20, 380.0)
    assert visual_rotation_sigma_rad(0, 380.0) > 0
