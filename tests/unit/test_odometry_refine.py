"""The refinement's account of the keyframe depth noise (flow.refine_with_depth, ref_sigma_m)."""

import math

import numpy as np

from services.odometry import pose as se3
from services.odometry.flow import depth_sigma_m, project, refine_with_depth, translation_ransac, whiten_rank_one
from services.odometry.synth import default_intrinsics


def test_rank_one_whitening_is_the_mahalanobis_norm():
    rng = np.random.default_rng(3)
    a, r, J = rng.normal(size=(20, 3)), rng.normal(size=(20, 3)), rng.normal(size=(20, 3, 6))
    a[0] = 0.0  # no shared error: unchanged
    r_w, J_w = whiten_rank_one(r, J, a)
    for i in range(20):
        S = np.eye(3) + np.outer(a[i], a[i])
        assert math.isclose(r_w[i] @ r_w[i], r[i] @ np.linalg.solve(S, r[i]), rel_tol=1e-9)
        assert np.allclose(J_w[i].T @ J_w[i], J[i].T @ np.linalg.solve(S, J[i]))
    assert np.allclose(r_w[0], r[0])


def _trial(rng, intr):
    """A street-like view (near points on the left, far ones on the right), the keyframe depths
    measured once with the D455's noise, a 1.5 m step forward with a small turn."""
    n = 150
    near = np.column_stack([rng.uniform(-3, -1, n // 2), rng.uniform(-1.5, 1.5, n // 2), rng.uniform(2, 6, n // 2)])
    far = np.column_stack([rng.uniform(0.5, 6, n // 2), rng.uniform(-1.5, 1.5, n // 2), rng.uniform(6, 12, n // 2)])
    P_true = np.vstack([near, far])
    T_true = se3.make(se3.exp_so3(np.array([0.0, math.radians(3), 0.0])), np.array([0.05, 0.0, -1.5]))
    X = P_true @ T_true[:3, :3].T + T_true[:3, 3]
    keep = X[:, 2] > 0.5
    P_true, X = P_true[keep], X[keep]
    p = project(X, intr) + rng.normal(0, 0.5, (len(X), 2))
    z_ref = P_true[:, 2] + rng.normal(0, 1, len(X)) * depth_sigma_m(P_true[:, 2])
    P = P_true * (z_ref / P_true[:, 2])[:, None]
    z_now = X[:, 2] + rng.normal(0, 1, len(X)) * depth_sigma_m(X[:, 2])
    errs = []
    for sigma in (None, depth_sigma_m(P[:, 2])):
        T = refine_with_depth(np.eye(4), P, p, z_now, intr, iterations=10, ref_sigma_m=sigma)
        dT = se3.inv(T_true) @ T
        errs.append((np.linalg.norm(dT[:3, 3]), np.linalg.norm(se3.log_so3(dT[:3, :3]))))
    return errs


def test_accounting_for_the_keyframe_depth_noise_makes_the_step_more_accurate():
    intr = default_intrinsics(640, 480)
    rng = np.random.default_rng(11)
    trials = np.array([_trial(rng, intr) for _ in range(40)])  # trials x (without, with) x (trans, rot)
    rms = np.sqrt(np.mean(trials**2, axis=0))
    (t_without, r_without), (t_with, r_with) = rms
    assert t_with < 0.9 * t_without, rms
    assert r_with < 0.9 * r_without, rms


def _street_pair(rng, intr, depth_noise_scale):
    """Exact tracks of a lopsided street (a near facade on the left, a far one on the right, the
    ground), the camera pitched down 12 deg, 0.5 m forward and a small turn; the keyframe depths
    measured once with ``depth_noise_scale`` times the D455's noise."""
    n = 600
    left = np.column_stack([np.full(n // 2, -2.5), rng.uniform(-2, 1.6, n // 2), rng.uniform(1, 9, n // 2)])
    right = np.column_stack([np.full(n // 6, 4.0), rng.uniform(-2, 1.6, n // 6), rng.uniform(2, 9, n // 6)])
    ground = np.column_stack([rng.uniform(-2.5, 4, n // 3), np.full(n // 3, 1.6), rng.uniform(1, 9, n // 3)])
    R_pitch = se3.exp_so3(np.array([-math.radians(12.0), 0.0, 0.0]))
    P_true = np.vstack([left, right, ground]) @ R_pitch.T
    T_true = se3.make(se3.exp_so3(np.array([0.0, math.radians(0.5), 0.0])), -(R_pitch @ np.array([0.0, 0.0, 0.5])))
    X = P_true @ T_true[:3, :3].T + T_true[:3, 3]
    uv0, uv1 = project(P_true, intr), project(X, intr)
    inside = np.all((uv0 > 0) & (uv0 < [intr.width, intr.height]) & (uv1 > 0) & (uv1 < [intr.width, intr.height]), axis=1)
    keep = inside & (P_true[:, 2] > 0.5) & (P_true[:, 2] < 8.0) & (X[:, 2] > 0.5)
    P_true, uv1 = P_true[keep], uv1[keep]
    z_ref = P_true[:, 2] + rng.normal(0, 1, len(P_true)) * depth_noise_scale * depth_sigma_m(P_true[:, 2])
    return P_true * (z_ref / P_true[:, 2])[:, None], uv1, T_true


def test_joint_depth_halves_the_heading_bias_of_noisy_keyframe_depth():
    """Zero-mean depth noise on a lopsided scene turns the step the same way every time (errors in
    variables): the pose fitted to points all a little off in depth. Estimating each depth with
    the pose (joint_depth) removes much of it; the marginalised form keeps it."""
    intr = default_intrinsics(640, 480)
    rng = np.random.default_rng(5)
    yaw = []
    for _ in range(150):
        P, uv1, T_true = _street_pair(rng, intr, 3.0)
        no_z, sig = np.zeros(len(P)), depth_sigma_m(P[:, 2])
        row = []
        for joint in (False, True):
            T = refine_with_depth(T_true, P, uv1, no_z, intr, 10, ref_sigma_m=sig, joint_depth=joint,
                                  pixel_sigma_px=0.5, depth_noise_scale=3.0)
            row.append(math.degrees(se3.log_so3(T[:3, :3] @ T_true[:3, :3].T)[1]))
        yaw.append(row)
    yaw = np.array(yaw)
    bias, se = yaw.mean(0), yaw.std(0) / math.sqrt(len(yaw))
    assert bias[0] < -5 * se[0], (bias, se)  # the marginalised form: a steady turn
    assert abs(bias[1]) < 0.7 * abs(bias[0]), (bias, se)


def test_joint_depth_starts_as_the_marginalised_form():
    """Its first iteration (every depth at its measured value) is the rank-one whitening's step."""
    intr = default_intrinsics(640, 480)
    rng = np.random.default_rng(2)
    P, uv1, T_true = _street_pair(rng, intr, 1.0)
    start = se3.exp_se3(np.array([0.002, -0.001, 0.003, 0.0005, -0.0003, 0.0002])) @ T_true
    sig = depth_sigma_m(P[:, 2])
    z_now = (P @ T_true[:3, :3].T + T_true[:3, 3])[:, 2]
    a, b = (refine_with_depth(start, P, uv1, z_now, intr, 1, ref_sigma_m=sig, joint_depth=j) for j in (False, True))
    assert np.allclose(a, b, atol=1e-9)
    # ... and it then moves on to its own solution
    c, d = (refine_with_depth(start, P, uv1, z_now, intr, 10, ref_sigma_m=sig, joint_depth=j) for j in (False, True))
    assert not np.allclose(c, d, atol=1e-9)


def test_with_the_rotation_known_the_world_outvotes_a_body_coming_towards_the_walker():
    """translation_ransac (gyro_rotation_consensus): 35 % of the points are on a body walking
    towards the camera at 1 m/s (3.3 cm per frame) and close, 65 % on the world. With the
    rotation given, the largest consensus of the translation is the world's."""
    intr = default_intrinsics(640, 480)
    rng = np.random.default_rng(4)
    world = np.column_stack([rng.uniform(-4, 4, 260), rng.uniform(-1.5, 1.6, 260), rng.uniform(3, 8, 260)])
    body = np.column_stack([rng.uniform(-0.3, 0.3, 140), rng.uniform(-0.8, 0.6, 140), rng.uniform(1.4, 1.7, 140)])
    P = np.vstack([world, body])
    T = se3.make(se3.exp_so3(np.array([0.003, -0.004, 0.002])), np.array([0.004, -0.003, -0.037]))
    X = P @ T[:3, :3].T + T[:3, 3]
    X[260:, 2] -= 0.033  # the body's own step towards the camera
    p = project(X, intr) + rng.normal(0, 0.3, (len(P), 2))
    T_est, inl = translation_ransac(P, p, T[:3, :3], intr, 2.0)
    assert inl[:260].mean() > 0.95, inl[:260].mean()
    # the body's points that its own step moves more than the threshold are out (those near the
    # centre of the view it hardly moves, and they stay in)
    X_static = P[260:] @ T[:3, :3].T + T[:3, 3]
    moved_px = np.linalg.norm(project(X, intr)[260:] - project(X_static, intr), axis=1)
    assert not inl[260:][moved_px > 3.0].any()
    # the world's step, not the body's (3.3 cm off it); the body's points still in pull it a few
    # mm, which the refinement's depth terms and robust weights take on from here
    assert np.linalg.norm(T_est[:3, 3] - T[:3, 3]) < 0.01, T_est[:3, 3]
    assert np.allclose(T_est[:3, :3], T[:3, :3])
