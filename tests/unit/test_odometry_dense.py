"""Dense point-to-plane terms (dense.py) and the refinement that uses them."""

import math

import numpy as np

from services.odometry import dense as dn
from services.odometry import pose as se3
from services.odometry.config import OdometryConfig
from services.odometry.flow import backproject, depth_sigma_m, project, refine_with_depth
from services.odometry.synth import Scene, default_intrinsics, room



def _scene():
    intr = default_intrinsics(320, 240)
    return intr, Scene(room(seed=5), intr)


def test_surface_normals_face_the_camera_and_skip_depth_edges():
    intr, scene = _scene()
    _, d = scene.render(np.eye(4))
    surf = dn.surface(d, intr, 0.2, 15.0)
    # most of a room is smooth surface (not: the floor near the horizon, where neighbours' depths
    # differ by more than EDGE_RATIO, and the image border)
    assert surf.ok.mean() > 0.6
    n, P = surf.normals[surf.ok], surf.points[surf.ok]
    assert np.all(np.sum(n * P, axis=1) < 0)  # towards the camera
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    # the room's planes are axis-aligned in this camera: so are the normals (but at the creases)
    assert np.mean(np.max(np.abs(n), axis=1) > 0.99) > 0.9
    # a depth edge (a near box in front of the far wall) has no normal on it
    d2 = d.copy()
    d2[100:140, 150:190] = 1.0
    edge = dn.surface(d2, intr, 0.2, 15.0)
    row = edge.ok[120 // dn.TARGET_STEP_PX]
    col = 150 // dn.TARGET_STEP_PX
    assert not row[col - 1:col + 1].all()


def test_point_to_plane_is_zero_at_the_true_motion_and_grows_off_it():
    intr, scene = _scene()
    T1 = se3.make(se3.exp_so3([0.0, math.radians(3.0), 0.0]), [0.05, 0.0, 0.3])  # camera 1 in camera 0
    _, d0 = scene.render(np.eye(4))
    _, d1 = scene.render(T1)
    src = dn.source_points(d0, intr, 0.2, 15.0)
    surf = dn.surface(d1, intr, 0.2, 15.0)
    T_cur_ref = se3.inv(T1)
    r, J = dn.point_to_plane(T_cur_ref, src, surf, 0.05, depth_sigma_m)
    assert len(r) > 0.5 * len(src) and J.shape == (len(r), 6)
    # the residual is the distance to the surface over its sigma: at the truth only the grid's
    # sampling of the surface is left (well under one sigma)
    assert np.median(np.abs(r)) < 0.5
    off = se3.make(np.eye(3), [0.0, 0.0, 0.03]) @ T_cur_ref
    r_off, _ = dn.point_to_plane(off, src, surf, 0.05, depth_sigma_m)
    assert np.median(np.abs(r_off)) > 3 * np.median(np.abs(r))


def test_dense_terms_improve_a_pose_from_a_few_noisy_corners():
    # A wide baseline leaves 12 corners with 1.5 px noise. The two depth images' surfaces, at
    # the default weight, bring the pose closer to the truth than the corners alone (exact depth
    # here, but weighted with the real depth noise model: the corners still dominate).
    intr, scene = _scene()
    T1 = se3.make(se3.exp_so3([math.radians(1.0), math.radians(8.0), 0.0]), [0.1, 0.0, 0.4])
    _, d0 = scene.render(np.eye(4))
    _, d1 = scene.render(T1)
    T_cur_ref = se3.inv(T1)
    dense = (dn.source_points(d0, intr, 0.2, 15.0), dn.surface(d1, intr, 0.2, 15.0), OdometryConfig().dense_weight)
    start = se3.make(se3.exp_so3([0.0, math.radians(0.5), 0.0]), [0.03, 0.0, -0.04]) @ T_cur_ref
    errs = {"corners": [], "both": []}
    for seed in range(5):
        rng = np.random.default_rng(seed)
        uv0 = np.column_stack([rng.integers(40, 280, 60), rng.integers(40, 200, 60)]).astype(float)
        P = backproject(uv0, d0[uv0[:, 1].astype(int), uv0[:, 0].astype(int)], intr)
        uv1 = project(P @ T_cur_ref[:3, :3].T + T_cur_ref[:3, 3], intr)
        inside = (uv1[:, 0] > 5) & (uv1[:, 0] < 315) & (uv1[:, 1] > 5) & (uv1[:, 1] < 235)
        P, uv1 = P[inside][:12], uv1[inside][:12]
        uv1 = uv1 + rng.normal(0, 1.5, uv1.shape)
        no_z = np.zeros(len(P))
        for name, d in (("corners", None), ("both", dense)):
            T = refine_with_depth(start, P, uv1, no_z, intr, dense=d)
            errs[name].append(se3.relative_error(np.eye(4), se3.inv(T), np.eye(4), T1))
    t_c, r_c = np.mean(errs["corners"], axis=0)
    t_b, r_b = np.mean(errs["both"], axis=0)
    assert t_b < 0.9 * t_c and r_b < 0.7 * r_c, errs
    # and the surfaces alone (no corners) find the motion exactly: the terms are right
    T = refine_with_depth(start, np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0), intr, dense=dense)
    t, r = se3.relative_error(np.eye(4), se3.inv(T), np.eye(4), T1)
    assert t < 0.002 and r < 0.05


def test_flying_pixels_at_depth_edges_are_not_reference_points():
    # A D455 puts some pixels of a depth edge between the foreground and the background: points
    # in mid-air. On a flat wall every grid point is kept; a mid-air pixel on an edge is not.
    intr = default_intrinsics(320, 240)
    d = np.full((240, 320), 3.0, np.float32)
    s = dn.SOURCE_STEP_PX
    assert len(dn.source_points(d, intr, 0.2, 15.0)) == len(range(s // 2, 239, s)) * len(range(s // 2, 319, s))
    d[:, 164:] = 6.0  # a depth edge at column 164 ...
    u0 = s // 2 + s * 20  # = 164: a grid column
    d[:, u0] = 4.5  # ... whose edge column flies between the two
    pts = dn.source_points(d, intr, 0.2, 15.0)
    assert not np.any(np.isclose(pts[:, 2], 4.5))
    assert np.any(np.isclose(pts[:, 2], 3.0)) and np.any(np.isclose(pts[:, 2], 6.0))
