"""Ray caster and D455 depth model of the simulator."""

import math

import numpy as np
import pytest

from services.capture.sim.render import D455_COLOR, DepthNoise, Intrinsics, Renderer
from services.capture.sim.world import Box, Cylinder, Plane, World

R_FLU_OPT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def camera_pose(x, y, z, heading_deg=90.0, pitch_deg=0.0):
    """Camera-to-world for a camera at (x, y, z) looking along heading, pitched (+ = up)."""
    ps, th = math.radians(heading_deg), math.radians(pitch_deg)
    Rz = np.array([[math.cos(ps), -math.sin(ps), 0], [math.sin(ps), math.cos(ps), 0], [0, 0, 1]])
    Ry = np.array([[math.cos(-th), 0, math.sin(-th)], [0, 1, 0], [-math.sin(-th), 0, math.cos(-th)]])
    T = np.eye(4)
    T[:3, :3] = Rz @ Ry @ R_FLU_OPT
    T[:3, 3] = (x, y, z)
    return T


def test_floor_depth_matches_geometry():
    w = World(seed=0)
    w.add(Plane(z_m=0.0, obj="floor"))
    r = Renderer(w, D455_COLOR, color_noise=False)
    h, pitch = 1.6, -20.0
    _, depth, labels = r.render(camera_pose(0, 0, h, 90, pitch))
    k = D455_COLOR
    th = math.radians(-pitch)
    for v in (250, 300, 400, 479):
        for u in (0, 320, 639):
            yn = (v - k.cy_px) / k.fy_px
            expected = h / (math.sin(th) + math.cos(th) * yn)
            assert depth[v, u] == pytest.approx(expected, rel=1e-4)
            assert labels[v, u] == 1
    # Above the horizon nothing is hit.
    assert depth[0, 320] == 0 and labels[0, 320] == 0


def test_box_and_cylinder_depth_and_occlusion():
    w = World(seed=0)
    w.add(Plane(z_m=0.0, obj="floor"))
    w.add(Box(center_m=(0.0, 5.0, 1.0), size_m=(1.0, 0.4, 2.0), obj="box"))  # front face at y = 4.8
    w.add(Cylinder(center_m=(0.0, 3.0), radius_m=0.1, z0_m=0.0, z1_m=1.2, obj="pole"))  # in front of the box
    r = Renderer(w, D455_COLOR, color_noise=False)
    _, depth, labels = r.render(camera_pose(0, 0, 1.5, 90, 0))
    k = D455_COLOR
    cy = int(round(k.cy_px))
    # Pixel looking at the box above the pole (z = 1.5 m on the optical axis).
    u_c = int(round(k.cx_px))
    assert depth[cy, u_c] == pytest.approx(4.8, abs=1e-3)
    assert w.prims[labels[cy, u_c] - 1].obj == "box"
    # Pole: a ray at height ~1.0 m hits the cylinder front at y = 2.9 (depth 2.9).
    v_pole = int(round(k.cy_px + k.fy_px * 0.5 / 2.9))
    assert depth[v_pole, u_c] == pytest.approx(2.9, abs=0.01)
    assert w.prims[labels[v_pole, u_c] - 1].obj == "pole"
    # Box off to the side covers the columns its width projects to.
    cols = np.nonzero(labels[cy] == 2)[0]
    assert cols.min() == pytest.approx(k.cx_px - k.fx_px * 0.5 / 4.8, abs=1.5)
    assert cols.max() == pytest.approx(k.cx_px + k.fx_px * 0.5 / 4.8, abs=1.5)


def test_yawed_box_hit():
    w = World(seed=0)
    w.add(Box(center_m=(0.0, 4.0, 1.5), size_m=(1.0, 1.0, 1.0), yaw_deg=45.0, obj="b"))
    r = Renderer(w, D455_COLOR, color_noise=False)
    _, depth, _ = r.render(camera_pose(0, 0, 1.5, 90, 0))
    k = D455_COLOR
    # The 45-degree box presents its edge: nearest point at 4 - sqrt(2)/2.
    assert depth[int(round(k.cy_px)), int(round(k.cx_px))] == pytest.approx(4.0 - math.sqrt(0.5), abs=5e-3)


def test_color_has_texture_and_blank_is_poor():
    w = World(seed=3)
    w.add(Box(center_m=(-0.5, 3.0, 1.5), size_m=(1.0, 0.2, 3.0), material="wall_noise"))
    w.add(Box(center_m=(0.5, 3.0, 1.5), size_m=(1.0, 0.2, 3.0), material="wall_blank"))
    r = Renderer(w, D455_COLOR, color_noise=False)
    color, _, _ = r.render(camera_pose(0, 0, 1.5, 90, 0))
    gray = color.mean(axis=2)
    left = gray[200:280, 200:300]
    right = gray[200:280, 340:440]
    gl = np.abs(np.diff(left, axis=1)).mean()
    gr = np.abs(np.diff(right, axis=1)).mean()
    assert gl > 4 * gr


def _wall(z):
    return np.full((480, 640), z, np.float32)


def test_depth_noise_grows_with_z_squared():
    noise = DepthNoise(seed=1, speckle_frac=0, blob_frac=0, flying_frac=0)
    stds = {}
    for z in (1.0, 2.0, 4.0):
        out = noise.apply(_wall(z)).astype(np.float64) / 1000.0
        valid = out > 0
        stds[z] = np.std(out[valid] - z)
        expected = z * z * 0.08 / (D455_COLOR.fx_px * 0.095)
        assert stds[z] == pytest.approx(expected, rel=0.2)
    assert stds[4.0] / stds[2.0] == pytest.approx(4.0, rel=0.25)
    # D455 spec: < 2 % RMS at 4 m.
    assert stds[4.0] / 4.0 < 0.02


def test_depth_range_limits_band_and_holes():
    noise = DepthNoise(seed=2)
    assert not noise.apply(_wall(0.3)).any()  # below min-z
    assert not noise.apply(_wall(12.0)).any()  # beyond max range
    out = noise.apply(_wall(1.0))
    band = int(D455_COLOR.fx_px * 0.095 / 1.0)
    assert not out[:, : band - 1].any()  # left invalid band
    assert (out[:, band + 2 :] > 0).mean() > 0.9
    assert 0.001 < (out[:, band + 2 :] == 0).mean() < 0.1  # some holes
    assert out.dtype == np.uint16


def test_depth_occlusion_shadow_left_of_foreground():
    z = _wall(4.0)
    z[:, 300:400] = 1.0  # foreground slab
    out = DepthNoise(seed=0, speckle_frac=0, blob_frac=0, flying_frac=0).apply(z)
    shadow = int(D455_COLOR.fx_px * 0.095 * (1 / 1.0 - 1 / 4.0))  # ~27 px left of the edge
    assert not out[:, 300 - shadow + 2 : 298].any()
    assert (out[:, 200 : 300 - shadow - 2] > 0).mean() > 0.95
    assert (out[:, 310:390] > 0).mean() > 0.95


def test_look_pose_pitch_and_roll_signs():
    from services.capture.sim.render import look_pose

    T = look_pose(0, 0, 1.6, 90.0, pitch_deg=-20.0, roll_deg=5.0)
    assert T[:3, 2] @ np.array([0, 1.0, 0]) > 0.9  # looks north
    assert T[2, 2] == pytest.approx(-math.sin(math.radians(20.0)))  # optical axis points down
    # Right side down (roll about the pitched optical axis).
    assert T[2, 0] == pytest.approx(-math.sin(math.radians(5.0)) * math.cos(math.radians(20.0)), abs=1e-9)
    assert np.allclose(look_pose(0, 0, 1.6, 90.0, -20.0), camera_pose(0, 0, 1.6, 90.0, -20.0))


def test_intrinsics_fov():
    assert 75 < D455_COLOR.hfov_deg < 90
    k = Intrinsics(640, 480, 554.3, 554.3, 319.5, 239.5)
    assert k.hfov_deg == pytest.approx(60.0, abs=0.1)
