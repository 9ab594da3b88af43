"""Heading from walls (services/odometry/walls.py): plane directions from depth, the landmark filter."""

import math

import numpy as np

from services.odometry import pose as se3
from services.odometry import walls as W
from services.odometry.config import OdometryConfig
from services.odometry.flow import depth_sigma_m
from services.odometry.fusion import Odometer
from services.odometry.synth import Scene, default_intrinsics, room

FRAME_NS = 33_333_333
G = 9.81


def _imu(k, n=6):
    """Six IMU samples per frame of a level, still-rotating (no rotation) walker: gravity only."""
    t0 = k * FRAME_NS
    return [(t0 - FRAME_NS + (i + 1) * FRAME_NS // n, (0.0, -G, 0.0), (0.0, 0.0, 0.0)) for i in range(n)]

INTR = default_intrinsics(640, 480)


def _rot_x(deg):
    a = math.radians(deg)
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def _depth_of_planes(planes, R_w_c, noise_seed=None):
    """Depth seen by a camera at the origin (attitude R_w_c) of world planes n . X = -d (n toward
    the camera), with D455-like noise sigma(z) when ``noise_seed`` is given."""
    v, u = np.mgrid[0:INTR.height, 0:INTR.width].astype(np.float64)
    rays = np.dstack([(u - INTR.cx_px) / INTR.fx_px, (v - INTR.cy_px) / INTR.fy_px, np.ones_like(u)])
    z = np.full(u.shape, np.inf)
    for n_w, d in planes:
        n_c = R_w_c.T @ np.asarray(n_w, float)
        nr = rays @ n_c
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(nr < -1e-9, -d / nr, np.inf)
        z = np.minimum(z, t)
    z[~np.isfinite(z) | (z > 8.0)] = 0.0
    if noise_seed is not None:
        rng = np.random.default_rng(noise_seed)
        z = np.where(z > 0, z + rng.standard_normal(z.shape) * depth_sigma_m(z), 0.0)
    return z.astype(np.float32)


def _wall(azimuth_deg, d_m):
    """A vertical wall whose normal (toward the camera) has world azimuth ``azimuth_deg`` + 180."""
    a = math.radians(azimuth_deg + 180.0)
    return (math.sin(a), 0.0, math.cos(a)), d_m


FLOOR = ((0.0, -1.0, 0.0), 1.6)  # world y is down: the floor 1.6 m below, its normal up


def test_a_wall_direction_is_measured_to_a_tenth_of_a_degree_through_depth_noise_and_a_pitched_camera():
    R = _rot_x(-15.0)  # looking 15 degrees down
    for az in (0.0, 23.0, 55.0, -35.0):  # where the wall is, from straight ahead (all in view)
        depth = _depth_of_planes([_wall(az, 2.5), FLOOR], R, noise_seed=int(abs(az)))
        found = W.vertical_plane_directions(depth, INTR, R, 0.3, 8.0, depth_sigma_m)
        assert found, az
        err = abs(W.wrap180(found[0].azimuth_deg - az))
        assert err < 0.15, (az, found)


def test_two_walls_at_a_corner_are_two_directions_and_the_floor_is_none():
    R = np.eye(3)
    depth = _depth_of_planes([_wall(-40.0, 2.0), _wall(50.0, 2.0), FLOOR], R, noise_seed=1)
    found = sorted(p.azimuth_deg for p in W.vertical_plane_directions(depth, INTR, R, 0.3, 8.0, depth_sigma_m))
    assert len(found) == 2 and abs(found[0] - 50.0) < 0.2 and abs(found[1] - 140.0) < 0.2, found
    only_floor = _depth_of_planes([FLOOR], R, noise_seed=2)
    assert W.vertical_plane_directions(only_floor, INTR, R, 0.3, 8.0, depth_sigma_m) == []


def _run_filter(frames, wall_az, drift_deg_per_frame, noise_deg=0.2, seed=0, extra=None):
    """A walker whose heading estimate drifts by ``drift_deg_per_frame``; every frame the wall(s)
    are measured with the current (drifted, corrected) heading. Returns the heading errors."""
    rng = np.random.default_rng(seed)
    f = W.WallHeading()
    err = 0.0
    errs = []
    for k in range(frames):
        err += drift_deg_per_frame
        planes = [W.PlaneDirection((a + err + rng.normal(0, noise_deg)) % 180.0, noise_deg, 500, 0.5) for a in wall_az]
        if extra is not None:
            planes += extra(k, err)
        corr, _ = f.update(planes, 0.045, 0.0)
        err += corr
        errs.append(err)
    return np.asarray(errs), f


def test_the_heading_is_held_to_a_wall_against_a_drifting_chain():
    drift = 0.01  # deg per frame: 9 degrees over 30 s, far worse than the chain
    errs, f = _run_filter(900, [30.0], drift)
    assert len(f.landmarks) == 1
    assert abs(errs[-1]) < 0.5 and np.max(np.abs(errs[300:])) < 0.6  # uncorrected: 9 degrees
    calm, _ = _run_filter(900, [30.0], 0.0, seed=1)
    assert np.max(np.abs(calm)) < 0.15  # a steady heading is not pushed around by the noise


def test_a_new_wall_at_another_angle_is_a_landmark_of_its_own_and_does_not_turn_the_heading():
    # a facade at 30 deg; from frame 300 also a wall at 34 deg (not parallel: a kink, a building
    # set at an angle): it must become its own landmark, not pull the heading 4 degrees
    def other(k, err):
        return [W.PlaneDirection((34.0 + err) % 180.0, 0.1, 500, 0.5)] if k >= 300 else []

    errs, f = _run_filter(900, [30.0], 0.0, extra=other)
    assert sorted(round(a) for a in f.landmarks) == [30, 34]
    assert np.max(np.abs(errs)) < 0.2


def test_a_direction_seen_only_a_few_frames_is_no_landmark():
    def passing(k, err):  # a planar body in view for a third of a second every 2 s
        return [W.PlaneDirection((75.0 + err) % 180.0, 0.1, 500, 0.5)] if k % 60 < 10 else []

    errs, f = _run_filter(600, [], 0.005, extra=passing)
    assert f.landmarks == [] and f.corrected_frames == 0
    assert abs(errs[-1] - 600 * 0.005) < 1e-9  # nothing corrected


DRIFT_DEG_PER_FRAME = 0.02


def test_odometer_holds_a_drifting_heading_to_the_corridor_walls():
    """The integration: in a synthetic corridor, after the walls became landmarks, the pose's
    heading is pushed 0.02 deg per frame (a chain far worse than the real one: 1.8 deg over 90
    frames); auto keeps taking it back out."""
    intr = default_intrinsics(320, 240)
    scene = Scene(room(seed=3, front_m=30.0), intr)
    with_walls = _walk_with_drift(scene, intr, OdometryConfig(wall_heading=True))
    assert abs(with_walls.heading_deg) < 0.4, with_walls.heading_deg
    assert "heading held by walls" in with_walls.reason
    without = _walk_with_drift(scene, intr, OdometryConfig(wall_heading=False))
    assert without.heading_deg > 1.4  # without it the drift stays


def _walk_with_drift(scene, intr, cfg):
    odo = Odometer(intr, cfg, "auto")
    est = None
    for k in range(150):
        color, depth = scene.render(se3.make(np.eye(3), np.array([0.0, 0.0, 0.04 * k])))  # 1.2 m/s
        if k == 60 and cfg.wall_heading:
            assert len(odo.walls.landmarks) >= 1
        if k >= 60:
            odo.T_w_c[:3, :3] = W.yaw_about_vertical(DRIFT_DEG_PER_FRAME) @ odo.T_w_c[:3, :3]
        est = odo.process(color, depth, k * FRAME_NS, _imu(k))
    return est


def test_off_by_default():
    """Facades set at a few degrees to one another drag the heading (bench: odometry_walls_bent),
    so the walls are an option until that is solved."""
    assert OdometryConfig().wall_heading is False


def test_without_an_imu_there_is_no_vertical_and_no_wall_heading():
    intr = default_intrinsics(320, 240)
    scene = Scene(room(seed=4), intr)
    odo = Odometer(intr, OdometryConfig(wall_heading=True), "auto")
    for k in range(30):
        color, depth = scene.render(se3.make(np.eye(3), np.array([0.0, 0.0, 0.04 * k])))
        est = odo.process(color, depth, k * FRAME_NS, ())
    assert odo.walls.frame == 0 and "walls" not in est.reason
