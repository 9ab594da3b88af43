"""Online intrinsics self-calibration (services/odometry/selfcal.py) on synthetic keyframe pairs."""

from __future__ import annotations

import numpy as np

from services.odometry import flow
from services.odometry import pose as se3
from services.odometry.selfcal import MAX_OFFSET_FRAC, MIN_POINTS, PRIOR_SIGMA_FRAC, IntrinsicsCalibrator
from wayguide.geometry import Intrinsics

TRUE = Intrinsics(640, 480, 382.0, 381.0, 320.5, 238.0)
#: the reported calibration: fx -0.6 %, fy +0.5 %, cx +2.2 px, cy -1.6 px (the simulator's range)
REPORTED = Intrinsics(640, 480, 382.0 * 0.994, 381.0 * 1.005, 322.7, 236.4)


def _pair(rng, calib_intr: Intrinsics, rot_deg: float):
    """Points seen by a keyframe (true camera), a second view after a head turn and a step; the
    pose solved as the flow does, with the intrinsics believed now."""
    n = 200
    uv_kf = np.column_stack([rng.uniform(20, 620, n), rng.uniform(20, 460, n)])
    z_kf = rng.uniform(1.5, 7.0, n)
    P_true = np.column_stack([(uv_kf[:, 0] - TRUE.cx_px) * z_kf / TRUE.fx_px,
                              (uv_kf[:, 1] - TRUE.cy_px) * z_kf / TRUE.fy_px, z_kf])
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    T_cur_kf = se3.make(se3.exp_so3(axis * np.radians(rot_deg)), [rng.normal(0, 0.03), rng.normal(0, 0.02), -0.4])
    X = P_true @ T_cur_kf[:3, :3].T + T_cur_kf[:3, 3]
    p_now = flow.project(X, TRUE) + rng.normal(0, 0.1, (n, 2))
    z_now = X[:, 2] + rng.normal(0, 1, n) * flow.depth_sigma_m(X[:, 2]) * 0.3
    z_kf_meas = z_kf + rng.normal(0, 1, n) * flow.depth_sigma_m(z_kf) * 0.3
    sig_kf = flow.depth_sigma_m(z_kf_meas)
    P_believed = flow.backproject(uv_kf, z_kf_meas, calib_intr)
    T_solved = flow.refine_with_depth(T_cur_kf, P_believed, p_now, z_now, calib_intr, iterations=10,
                                      ref_sigma_m=sig_kf)
    return T_solved, uv_kf, z_kf_meas, sig_kf, p_now, z_now, flow.depth_sigma_m(z_now)


def _err(intr: Intrinsics) -> np.ndarray:
    return np.array([intr.fx_px - TRUE.fx_px, intr.fy_px - TRUE.fy_px, intr.cx_px - TRUE.cx_px, intr.cy_px - TRUE.cy_px])


def test_turning_pairs_pull_the_intrinsics_toward_the_truth():
    rng = np.random.default_rng(7)
    cal = IntrinsicsCalibrator(REPORTED)
    for _ in range(120):
        assert cal.add_pair(*_pair(rng, cal.intrinsics(), rot_deg=4.0))
    before, after = np.abs(_err(REPORTED)), np.abs(_err(cal.intrinsics()))
    assert np.all(after < 0.5 * before), (before, after)
    assert cal.summary()["pairs"] == 120


def test_forward_only_pairs_carry_no_information():
    """Pure forward motion cannot tell a sheared scene from the true one: the pairs' normal
    equations hold (almost) nothing on the intrinsics, so the estimate stays the reported one and
    its sigma the prior's (a model error that made noise look like information would fail)."""
    rng = np.random.default_rng(8)
    cal = IntrinsicsCalibrator(REPORTED)
    for _ in range(60):
        cal.add_pair(*_pair(rng, cal.intrinsics(), rot_deg=0.0))
    prior_sigma = PRIOR_SIGMA_FRAC * 0.5 * (REPORTED.fx_px + REPORTED.fy_px)
    assert np.allclose(cal.summary()["sigma_px"], prior_sigma, rtol=0.01), cal.summary()
    assert np.all(np.abs(cal.offset_px()) < 0.05 * prior_sigma), cal.offset_px()


def test_the_estimate_is_within_its_sigma_of_the_truth():
    """Small head turns (1 deg per pair): little is learnt, and what the calibrator says it knows
    holds: each of fx, fy, cx, cy within 3 of its own sigmas of the truth, over 6 seeds."""
    for seed in range(6):
        rng = np.random.default_rng(100 + seed)
        cal = IntrinsicsCalibrator(REPORTED)
        for _ in range(60):
            cal.add_pair(*_pair(rng, cal.intrinsics(), rot_deg=1.0))
        sigma = np.array(cal.summary()["sigma_px"])
        assert np.all(np.abs(_err(cal.intrinsics())) < 3 * sigma), (seed, _err(cal.intrinsics()), sigma)


def test_estimate_is_bounded_and_small_pairs_are_refused():
    rng = np.random.default_rng(9)
    far_off = Intrinsics(640, 480, 382.0 * 0.9, 381.0 * 1.1, 340.0, 220.0)
    cal = IntrinsicsCalibrator(far_off)
    for _ in range(80):
        cal.add_pair(*_pair(rng, cal.intrinsics(), rot_deg=5.0))
    assert np.all(np.abs(cal.offset_px()) <= MAX_OFFSET_FRAC * 0.5 * (far_off.fx_px + far_off.fy_px) + 1e-9)
    T, uv, z, s, p, zn, sn = _pair(rng, cal.intrinsics(), 4.0)
    m = MIN_POINTS - 1
    assert not cal.add_pair(T, uv[:m], z[:m], s[:m], p[:m], zn[:m], sn[:m])


def test_flow_with_self_calibration_learns_a_misstated_camera_on_a_swaying_walk():
    """The flow's keyframe pairs feed the calibrator: a corridor walk with the head swaying,
    rendered with the true camera, tracked with one whose principal point is 2 px off and focal
    length 1 % short. fx, cx and cy move toward the truth (fy, which the 3 deg nod informs less
    than the 5 deg sway informs fx, is not checked: after 6 pairs it has barely moved)."""
    import math

    from services.odometry.config import OdometryConfig
    from services.odometry.flow import FlowOdometry
    from services.odometry.synth import Scene, default_intrinsics, room

    true = default_intrinsics(320, 240)
    scene = Scene(room(seed=5, front_m=14.0), true)
    told = Intrinsics(320, 240, true.fx_px * 0.99, true.fy_px * 0.99, true.cx_px + 2.0, true.cy_px - 1.5)
    fo = FlowOdometry(told, OdometryConfig(self_calibrate=True))
    for i in range(150):
        t = i / 30.0
        R = se3.exp_so3([math.radians(3.0 * math.sin(2 * math.pi * 0.9 * t)),
                         math.radians(5.0 * math.sin(2 * math.pi * 0.5 * t)), 0.0])
        c, d = scene.render(se3.make(R, [0.05 * math.sin(2 * math.pi * 0.5 * t), 0.0, 0.04 * i]))
        fo.step(c, d, int(i * 33_333_333))
    assert fo.calib.pairs >= 5
    err_told = np.array([told.fx_px - true.fx_px, told.cx_px - true.cx_px, told.cy_px - true.cy_px])
    est = fo.intr
    err_est = np.array([est.fx_px - true.fx_px, est.cx_px - true.cx_px, est.cy_px - true.cy_px])
    assert np.all(np.abs(err_est) < np.abs(err_told)), (err_told, err_est, fo.calib.summary())
    assert np.linalg.norm(err_est) < 0.7 * np.linalg.norm(err_told)


def test_self_calibration_refuses_carried_points():
    import pytest

    from services.odometry.config import OdometryConfig
    from wayguide.errors import ConfigError

    with pytest.raises(ConfigError, match="self_calibrate and carry_points"):
        OdometryConfig(self_calibrate=True, carry_points=True).validate()
