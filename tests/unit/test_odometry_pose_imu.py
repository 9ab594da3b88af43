"""SE(3) helpers and IMU attitude: round trips and known rotations."""

import math

import numpy as np

from services.odometry import pose as se3
from services.odometry.imu import AttitudeFilter, align_tilt, integrate_gyro, tilt_from_accel, tilt_error_deg

G = 9.81


def test_quaternion_round_trip_and_tum(tmp_path):
    rng = np.random.default_rng(1)
    for _ in range(20):
        R = se3.exp_so3(rng.normal(0, 1.0, 3))
        assert np.allclose(se3.R_from_quat(se3.quat_from_R(R)), R, atol=1e-9)
        assert np.allclose(se3.exp_so3(se3.log_so3(R)), R, atol=1e-9)
    T = se3.make(se3.exp_so3([0.1, 0.2, 0.3]), [1.0, 2.0, 3.0])
    assert np.allclose(se3.inv(T) @ T, np.eye(4))
    path = se3.write_tum(tmp_path / "t.txt", [1.5], [T])
    vals = [float(v) for v in path.read_text().splitlines()[1].split()]
    assert vals[0] == 1.5 and np.allclose(se3.from_tum(vals[1:]), T, atol=1e-6)


def test_heading_turns_right_positive():
    R = se3.exp_so3([0.0, math.radians(30), 0.0])  # yaw about camera y (down): forward turns to +x (right)
    assert abs(se3.heading_deg(R) - 30.0) < 1e-6


def test_tilt_from_accel_level_and_pitched():
    assert np.allclose(tilt_from_accel([0.0, -G, 0.0]), np.eye(3), atol=1e-9)
    pitch = math.radians(-12)  # looking down 12 degrees
    R_true = se3.exp_so3([pitch, 0.0, 0.0])  # camera-to-world
    accel_c = R_true.T @ np.array([0.0, -G, 0.0])  # specific force (up) seen in the camera
    R = tilt_from_accel(accel_c)
    assert tilt_error_deg(R, R_true) < 1e-6
    assert abs(se3.heading_deg(R)) < 1e-6


def test_integrate_gyro_constant_rate():
    rate = 0.5  # rad/s about y
    samples = [(int(i * 5e6), (0.0, rate, 0.0)) for i in range(201)]  # 1 s at 200 Hz
    R = integrate_gyro(samples, 0, int(1e9))
    assert abs(se3.angle_deg(R) - math.degrees(0.5)) < 0.05


def test_attitude_filter_pulls_tilt_and_learns_bias():
    f = AttitudeFilter(gain_per_s=2.0)
    bias = np.array([0.01, -0.02, 0.005])
    pitch = math.radians(-10)
    R_true = se3.exp_so3([pitch, 0.0, 0.0])
    accel = R_true.T @ np.array([0.0, -G, 0.0])
    samples = [(int(i * 5e6), tuple(accel), tuple(bias)) for i in range(2000)]  # 10 s still
    f.update(samples)
    st = f.state()
    assert st.still
    assert tilt_error_deg(st.R_w_c, R_true) < 0.5
    assert np.linalg.norm(f.bias - bias) < 0.005


def test_align_tilt_keeps_heading():
    R_vis = se3.exp_so3([0.0, 0.5, 0.0]) @ se3.exp_so3([0.05, 0.0, 0.0])
    R_imu = se3.exp_so3([0.0, 0.3, 0.0])  # level, other yaw
    R = align_tilt(R_vis, R_imu, 1.0)
    assert tilt_error_deg(R, R_imu) < 1e-6
    assert abs(se3.heading_deg(R) - se3.heading_deg(R_vis)) < 0.5


def test_gravity_aligner_levels_a_tilted_visual_world_despite_acceleration():
    from services.odometry.imu import GravityAligner

    dt = 1 / 30
    al = GravityAligner(window_s=2.0, correct_s=1.0)
    R_err = se3.exp_so3([math.radians(2.0), 0.0, math.radians(-1.0)])  # the visual world is tilted
    p_true, v_true, p_est = np.zeros(3), np.zeros(3), np.zeros(3)
    worst_after = 0.0
    for k in range(240):  # 8 s: stand 1 s, accelerate 1.5 m/s^2 for 1 s, walk
        t = k * dt
        a_true = np.array([0.0, 0.0, 1.5]) if 1.0 <= t < 2.0 else np.zeros(3)
        v_new = v_true + a_true * dt
        step = (v_true + v_new) / 2 * dt
        v_true = v_new
        p_true = p_true + step
        p_est = p_est + R_err @ step
        f_c = a_true - np.array([0.0, G, 0.0])  # level camera: specific force in camera = world
        Rc = al.update(R_err, p_est, [f_c] * 6, dt)
        R_err = Rc @ R_err
        if t > 5.0:
            worst_after = max(worst_after, se3.angle_deg(R_err))
    assert worst_after < 0.3


def test_standing_detector_tells_walking_from_standing():
    from services.odometry.imu import StandingDetector

    det = StandingDetector(0.5)
    rng = np.random.default_rng(0)
    stand = [(int(i * 5e6), (0.0, -G + rng.normal(0, 0.02), 0.0), (0.0, 0.05, 0.0)) for i in range(200)]
    assert det.update(stand)
    walk = [(int((200 + i) * 5e6), (0.0, -G + 2.5 * math.sin(2 * math.pi * 1.9 * i / 200), 0.3), None)
            for i in range(200)]
    assert not det.update(walk)
