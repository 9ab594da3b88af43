"""Walker trajectory and IMU synthesis."""

import math

import numpy as np
import pytest

from services.capture.sim.motion import GRAVITY_MPS2, GaitParams, Leg, Walker


def still_gait(**kw):
    base = dict(pitch_deg=0.0, pitch_var_deg=0.0, head_yaw_deg=0.0, roll_deg=0.0, gait_pitch_deg=0.0,
                gait_roll_deg=0.0, gait_yaw_deg=0.0)
    base.update(kw)
    return GaitParams(**base)


def test_imu_at_rest_reads_gravity_level_camera():
    w = Walker([Leg("stop", duration_s=5.0)], 4.0, still_gait(), seed=0)
    ts = np.arange(0.5, 3.5, 0.005)
    acc, gyr = w.imu_true(ts)
    mean = acc.mean(axis=0)
    # Standing people sway a little: a few mm/s^2 at most.
    assert mean == pytest.approx([0.0, -GRAVITY_MPS2, 0.0], abs=0.05)
    assert np.abs(gyr).max() < 0.05


def test_walk_distance_speed_and_bob():
    g = GaitParams(speed_mps=1.2)
    w = Walker([Leg("walk", 20.0)], 25.0, g, seed=1, start_delay_s=1.0)
    assert w.sample("s", 24.0) == pytest.approx(20.0, abs=1e-3)
    assert w.sample("speed", 10.0) == pytest.approx(1.2, abs=1e-6)
    sel = (w.t > 5) & (w.t < 12)
    z = w.p_wc[sel, 2]
    assert 0.025 < z.max() - z.min() < 0.09  # bob (3-5 cm) + head pitch motion
    assert w.p_wc[-1, 1] == pytest.approx(20.0, abs=0.2)  # walked north


def _integrate_gyro(w, t0, t1):
    ts = np.arange(t0, t1, 0.005)
    _, gyr = w.imu_true(ts)
    R = np.eye(3)
    for g in gyr:
        th = np.linalg.norm(g) * 0.005
        if th < 1e-12:
            continue
        k = g / np.linalg.norm(g)
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R = R @ (np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K)
    return ts, R


@pytest.mark.parametrize("legs", [
    [Leg("walk", 3.0), Leg("turn", angle_deg=90.0), Leg("walk", 3.0)],
    [Leg("walk", 2.0), Leg("pivot", angle_deg=-90.0, duration_s=2.0), Leg("walk", 2.0)],
])
def test_gyro_integrates_to_true_rotation_over_a_turn(legs):
    w = Walker(legs, 12.0, GaitParams(), seed=2)
    ts, R_int = _integrate_gyro(w, 0.5, 11.0)
    R0 = w.pose(ts[0])[:3, :3]
    R1 = w.pose(ts[-1] + 0.005)[:3, :3]
    R_true = R0.T @ R1
    err = np.degrees(np.arccos(np.clip((np.trace(R_int.T @ R_true) - 1) / 2, -1, 1)))
    assert err < 0.5
    dpsi = math.degrees(w.heading[-1] - w.heading[0])
    assert abs(dpsi) == pytest.approx(90.0, abs=1e-3)
