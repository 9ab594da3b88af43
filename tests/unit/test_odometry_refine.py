"""The refinement's account of the keyframe depth noise (flow.refine_with_depth, ref_sigma_m)."""

import math

import numpy as np

from services.odometry import pose as se3
from services.odometry.flow import depth_sigma_m, project, refine_with_depth, whiten_rank_one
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
