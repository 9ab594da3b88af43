"""Attitude, expected floor depth against an analytic plane, floor fit, calibration."""

import math

import numpy as np
import pytest

from services.obstacles import calibration as cal
from services.obstacles.attitude import AttitudeEstimator, angles_from_up, up_from_angles
from services.obstacles.floor import expected_floor_depth, fit_floor, floor_tolerance_m, ransac_floor, row_table
from services.obstacles.synth import D455_640, Scene, accel_at_rest, camera_pose, render_depth, up_in_camera
from wayguide.errors import InputError


@pytest.mark.parametrize("pitch,roll", [(0, 0), (30, 0), (45, 10), (60, -15), (-5, 5)])
def test_angles_round_trip_and_pose_convention(pitch, roll):
    up = up_from_angles(pitch, roll)
    assert np.linalg.norm(up) == pytest.approx(1.0)
    assert angles_from_up(up) == pytest.approx((pitch, roll), abs=1e-9)
    # The synthetic camera pose uses the same convention as the service.
    assert angles_from_up(up_in_camera(camera_pose(0, 0, 1.6, 20, pitch, roll))) == pytest.approx((pitch, roll), abs=1e-9)


def test_level_camera_reads_minus_g_on_y():
    a = accel_at_rest(camera_pose(0, 0, 1.6, 0, 0, 0))
    assert a == pytest.approx([0, -9.80665, 0], abs=1e-9)


@pytest.mark.parametrize("pitch,roll,h", [(30, 0, 1.6), (40, 8, 1.5), (20, -12, 1.7)])
def test_expected_floor_depth_matches_a_rendered_plane(pitch, roll, h):
    T = camera_pose(0.3, -1.0, h, 15, pitch, roll)
    truth = render_depth(Scene(), T)
    expected = expected_floor_depth(D455_640, up_in_camera(T), h)
    both = (truth > 0) & (truth < 20)
    assert both.sum() > 50_000
    assert np.mean((truth > 0) == (expected > 0)) > 0.999  # same horizon (to a pixel)
    np.testing.assert_allclose(expected[both], truth[both], rtol=1e-4)


def test_row_table_is_the_no_roll_special_case():
    up = up_from_angles(35, 0)
    full = expected_floor_depth(D455_640, up, 1.6)
    rows = row_table(D455_640, 35, 1.6)
    np.testing.assert_allclose(full, np.repeat(rows[:, None], D455_640.width, axis=1), rtol=1e-5)
    # With roll it is not (why the service uses the full model).
    assert not np.allclose(expected_floor_depth(D455_640, up_from_angles(35, 8), 1.6)[400], rows[400], rtol=1e-2)


def test_tolerance_grows_with_distance():
    t = floor_tolerance_m(np.array([0.5, 1.0, 2.0, 4.0]), 0.035, 0.008, 0.003)
    assert np.all(np.diff(t) > 0)


def _floor_points(pitch, roll, h, noise=0.005, seed=0):
    T = camera_pose(0, 0, h, 0, pitch, roll)
    d = render_depth(Scene(), T)[::8, ::8]
    ys, xs = np.nonzero((d > 0.4) & (d < 4))
    z = d[ys, xs] + np.random.default_rng(seed).normal(0, noise, len(ys))
    g = D455_640
    p = np.stack([(xs * 8 - g.cx_px) / g.fx_px * z, (ys * 8 - g.cy_px) / g.fy_px * z, z], axis=1)
    return p, up_in_camera(T)


def test_fit_corrects_a_few_degrees_of_imu_error():
    pts, up_true = _floor_points(35, 6, 1.6)
    prior = up_from_angles(35 + 3.0, 6 - 2.0)
    horiz = np.linalg.norm(pts - np.outer(pts @ prior, prior), axis=1)
    tol = lambda d: floor_tolerance_m(d, 0.035, 0.008, 0.003)  # noqa: E731
    fit = fit_floor(pts, horiz, prior, 1.62, tol, 6.0, 0.1, True, band_m=0.06 + 0.06 * horiz + tol(horiz))
    assert fit is not None and fit.source == "imu+depth"
    assert math.degrees(math.acos(min(1.0, float(fit.up @ up_true)))) < 0.3
    assert fit.height_m == pytest.approx(1.6, abs=0.01)


def test_ransac_finds_the_floor_without_imu():
    pts, up_true = _floor_points(40, -5, 1.55)
    fit = ransac_floor(pts, None, lambda d: 0.03 + 0.01 * d)
    assert fit is not None and fit.source == "depth"
    assert math.degrees(math.acos(min(1.0, float(fit.up @ up_true)))) < 0.5
    assert fit.height_m == pytest.approx(1.55, abs=0.02)


def test_attitude_filter_tracks_gravity_and_goes_stale():
    T = camera_pose(0, 0, 1.6, 0, 30, 5)
    a = accel_at_rest(T)
    est = AttitudeEstimator(0.5, 0.3)
    assert est.at(0).up is None and not est.at(0).valid
    rng = np.random.default_rng(1)
    stamps = [int(i * 5e6) for i in range(200)]
    # Gait-like head acceleration (1.5 m/s^2 at 2 Hz forward) + noise: filtered out.
    acc = [a + np.array([0, 0, 1.5 * math.sin(2 * math.pi * 2 * i * 0.005)]) + rng.normal(0, 0.05, 3) for i in range(200)]
    est.update(stamps, acc, [[0, 0, 0]] * 200)
    att = est.at(stamps[-1] + int(10e6))
    assert att.valid
    p, r = att.angles_deg()
    assert p == pytest.approx(30, abs=2.0) and r == pytest.approx(5, abs=1.0)
    assert est.at(stamps[-1] + int(0.5e9)).stale


def test_attitude_rejects_garbage_samples():
    est = AttitudeEstimator()
    est.update([1, 2, 3], [[0, 0, 0], [float("nan"), 0, 0], [0, -9.8, 0]], [[0, 0, 0]] * 3)
    assert est.rejected == 2 and est.at(3).valid


def test_calibration_looking_down_with_and_without_imu(tmp_path):
    T = camera_pose(0, 0, 1.62, 0, 82, 3)
    depth = render_depth(Scene(), T)
    with_imu = cal.calibrate_looking_down(depth, D455_640, up_in_camera(T))
    assert with_imu.ok and with_imu.camera_height_m == pytest.approx(1.62, abs=0.01)
    no_imu = cal.calibrate_looking_down(depth, D455_640, None)
    assert no_imu.ok and no_imu.camera_height_m == pytest.approx(1.62, abs=0.02)
    store = cal.HeightStore(tmp_path)
    saved = store.store_result("alice", with_imu)
    assert store.load("alice").camera_height_m == saved.camera_height_m
    assert store.load("bob") is None
    with pytest.raises(InputError):
        store.path("../etc/passwd")


def test_calibration_rejects_bad_frames():
    T = camera_pose(0, 0, 1.6, 0, 82, 0)
    depth = render_depth(Scene(), T)
    blocked = depth.copy()
    blocked[:, :400] = 0  # a hand over most of the sensor
    r = cal.calibrate_looking_down(blocked, D455_640, up_in_camera(T))
    assert not r.ok and "floor depth" in r.reason
    ahead = camera_pose(0, 0, 1.6, 0, 20, 0)
    r2 = cal.calibrate_looking_down(render_depth(Scene(), ahead), D455_640, up_in_camera(ahead))
    assert not r2.ok
    box = render_depth(Scene(boxes=[(-0.4, 0.4, -0.2, 0.6, 0, 0.7)]), T)
    r3 = cal.calibrate_looking_down(box, D455_640, up_in_camera(T))
    # A box in the way: the robust plane fit still finds the floor under it (the paper averages
    # and needs the view clear; this does not).
    assert r3.ok and r3.camera_height_m == pytest.approx(1.6, abs=0.01)


def test_calibration_refresh_is_slow_and_bounded():
    assert cal.refresh(1.60, 1.62) == pytest.approx(1.6004)
    assert cal.refresh(1.60, 1.80) == 1.60  # a curb or a ramp is not the floor


def test_corrupt_calibration_file_is_ignored(tmp_path):
    (tmp_path / "carol.json").write_text("{not json")
    assert cal.HeightStore(tmp_path).load("carol") is None
