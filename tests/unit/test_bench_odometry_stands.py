"""bench/odometry_stands.py's split: a heading error gained while standing, found there."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
import odometry_stands  # noqa: E402

from services.odometry import pose as se3  # noqa: E402

RATE_HZ = 10.0
#: camera axes (x right, y down, z forward) in a z-up world, facing the world's +x
R_WORLD_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _walk_stand_walk(yaw_gain_rad: float) -> dict:
    """10 m at 1 m/s along x, 10 s standing, 10 m more; the estimate gains ``yaw_gain_rad`` of
    heading error evenly over the middle of the stand, and is exact otherwise."""
    t = np.arange(0.0, 30.0, 1.0 / RATE_HZ)
    x = np.clip(t, 0.0, 10.0) + np.clip(t - 20.0, 0.0, 10.0)
    psi = yaw_gain_rad * np.clip((t - 12.0) / 6.0, 0.0, 1.0)
    stand_at = np.array([10.0, 0.0, 1.6])
    G, T = [], []
    for xi, pi in zip(x, psi):
        p = np.array([xi, 0.0, 1.6])
        G.append(se3.make(R_WORLD_CAM, p))
        Rz = se3.exp_so3([0.0, 0.0, pi])
        p_est = p if xi <= 10.0 else stand_at + Rz @ (p - stand_at)  # the rest of the walk turned
        T.append(se3.make(Rz @ R_WORLD_CAM, p_est))
    return {"T": np.array(T), "G": np.array(G), "t_s": t, "dist_m": x, "keyframes": np.arange(len(t)) // 10}


def test_a_heading_error_gained_while_standing_is_put_to_the_stand_with_its_lateral_effect():
    res = odometry_stands.split(_walk_stand_walk(0.01))
    assert res["gt_distance_m"] == pytest.approx(20.0, abs=0.2)
    assert res["final_yaw_error_deg"] == pytest.approx(np.degrees(0.01), rel=1e-6)
    assert res["parts"]["standing"]["yaw_error_gain_deg"] == pytest.approx(np.degrees(0.01), rel=1e-6)
    assert res["parts"]["walking"]["yaw_error_gain_deg"] == pytest.approx(0.0, abs=1e-9)
    # 0.01 rad over the 10 m still to walk: 0.1 m sideways at the end, which is the final error
    assert res["parts"]["standing"]["lateral_effect_at_end_m"] == pytest.approx(0.1, rel=0.02)
    assert res["final_horizontal_error_m"] == pytest.approx(0.1, rel=0.02)
    kinds = [s["kind"] for s in res["segments"]]
    assert kinds == ["walk", "stand", "walk"]
    assert res["segments"][1]["yaw_error_gain_mdeg"] == pytest.approx(np.degrees(0.01) * 1e3, rel=1e-6)


def test_an_exact_estimate_gains_nothing_anywhere():
    res = odometry_stands.split(_walk_stand_walk(0.0))
    assert res["final_horizontal_error_m"] == pytest.approx(0.0, abs=1e-9)
    for part in res["parts"].values():
        assert part["yaw_error_gain_deg"] == pytest.approx(0.0, abs=1e-9)


def test_the_trace_reads_the_heading_error_whatever_the_start_pose():
    """The yaw error (bench/odometry_stand_trace.py reads the flow's own chain with it) of an
    estimate in its own frame (a chain that starts at the identity) against the truth, the start
    aligned."""
    walk = _walk_stand_walk(0.01)
    chain = np.array([se3.inv(walk["T"][0]) @ T for T in walk["T"]])  # the same estimate in another frame
    err = odometry_stands.yaw_error_rad(chain, walk["G"])
    assert err[0] == pytest.approx(0.0, abs=1e-9)
    assert err[-1] == pytest.approx(0.01, rel=1e-6)
    np.testing.assert_allclose(err, odometry_stands.yaw_error_rad(walk["T"], walk["G"]), atol=1e-9)
