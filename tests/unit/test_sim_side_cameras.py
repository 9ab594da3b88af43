"""Simulator side cameras (resolution, field of view, scaled render) and scripted crossings."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from schemas.keys import decode_for_key
from services.capture.recording import read_metadata, read_recording
from services.capture.sim import Simulator
from services.capture.sim.cli import side_names, write_recording
from services.capture.sim.render import WEBCAM, Renderer, ScaledRenderer, look_pose, webcam_intrinsics
from services.capture.sim.traffic import Road, scripted_vehicles
from services.capture.sim.world import Box, Plane, World
from wayguide.errors import ConfigError

TELE = dict(side_width=1920, side_height=1080, side_hfov_deg=30.0)


def test_side_intrinsics_default_is_the_paper_webcam_and_a_tele_lens_has_its_own():
    assert webcam_intrinsics() is WEBCAM
    k = webcam_intrinsics(1920, 1080, 30.0)
    assert (k.width, k.height) == (1920, 1080)
    assert k.hfov_deg == pytest.approx(30.0) and k.fx_px == pytest.approx(960 / math.tan(math.radians(15)))
    assert (k.cx_px, k.cy_px) == (959.5, 539.5)
    with pytest.raises(ValueError):
        webcam_intrinsics(1920, 1080, 0.0)


def test_simulator_side_cameras_use_the_configured_lens_and_report_it():
    sim = Simulator("crossing", seed=2, duration_s=1.0, calib_error_frac=0.0, **TELE)
    for cam in ("left", "right"):
        assert sim.true_intrinsics[cam] == webcam_intrinsics(1920, 1080, 30.0)
        assert sim.intrinsics[cam] == sim.true_intrinsics[cam]
    assert Simulator("crossing", seed=2, duration_s=1.0).true_intrinsics["right"] is WEBCAM
    with pytest.raises(ConfigError):
        Simulator("crossing", seed=2, duration_s=1.0, side_hfov_deg=200.0)
    with pytest.raises(ConfigError):
        Simulator("crossing", seed=2, duration_s=1.0, side_render_scale=0.0)


def test_scaled_renderer_keeps_full_size_geometry_at_a_fraction_of_the_rays():
    w = World(seed=0)
    w.add(Plane(z_m=0.0, obj="floor"))
    w.add(Box(center_m=(0.0, 20.0, 0.75), size_m=(1.8, 4.5, 1.5), obj="car"))
    k = webcam_intrinsics(960, 540, 30.0)
    T = look_pose(0.0, 0.0, 1.6, 90.0)
    full = Renderer(w, k, color_noise=False)
    half = ScaledRenderer(w, k, 0.25, color_noise=False)
    img_f, _, lab_f = full.render(T)
    img_h, depth_h, lab_h = half.render(T)
    assert img_h.shape == img_f.shape and lab_h.shape == lab_f.shape and depth_h.shape == lab_f.shape
    car = 2  # label of the box (index + 1)
    n_full, n_half = int((lab_f == car).sum()), int((lab_h == car).sum())
    assert n_full > 1000 and n_half == pytest.approx(n_full, rel=0.15)
    ys, xs = np.nonzero(lab_f == car)
    box = [float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())]
    prims = [p for p in w.prims if p.obj == "car"]
    assert half.silhouette_px(T, prims, box) == pytest.approx(full.silhouette_px(T, prims, box), rel=0.15)


def test_scripted_one_way_crossing_traffic_arrives_when_told():
    road = Road(y_near_m=3.0, lanes=2, lane_width_m=3.5, one_way_direction=-1, one_way=True)
    assert road.lane_direction(0) == road.lane_direction(1) == -1
    vs = scripted_vehicles(road, [{"class": "car", "lane": 0, "arrive_s": 9.0, "speed_kmh": 20.0}])
    v = vs[0]
    front_x = v.x_at(9.0) + v.direction * v.length_m / 2
    assert front_x == pytest.approx(0.0) and v.speed_mps == pytest.approx(20 / 3.6)
    with pytest.raises(ValueError):
        scripted_vehicles(road, [{"class": "tram", "arrive_s": 1.0}])
    sim = Simulator("crossing", seed=1, duration_s=10.0, fps=5.0, lanes=2, lane_width_m=3.5, one_way=True,
                    direction="from_right", kerb_distance_m=3.0,
                    vehicles=[{"class": "car", "lane": 0, "arrive_s": 4.0, "speed_kmh": 20.0}])
    info = sim.scene.info
    assert info["road_width_m"] == pytest.approx(7.0) and info["traffic_from"] == "right" and info["one_way"]
    with pytest.raises(ConfigError):
        Simulator("crossing", seed=1, duration_s=1.0, direction="sideways")


def test_recording_with_one_tele_side_camera_carries_its_camerainfo(tmp_path):
    assert side_names(True) == ("left", "right") and side_names("right") == ("right",) and side_names(False) == ()
    with pytest.raises(ConfigError):
        side_names("back")
    path = write_recording("crossing", 1, 0.2, tmp_path, side_cameras="right", compress=True, fps=10.0,
                           side_render_scale=0.25, calib_error_frac=0.0, **TELE)
    counts, last = Counter(), {}
    for rec in read_recording(path):
        suffix = rec.key.split("/", 2)[2]
        counts[suffix] += 1
        last[suffix] = decode_for_key(rec.key, rec.payload)
    assert counts["camera/right/color"] == counts["camera/front/color"] == 2
    assert counts["camera/left/color"] == 0 and counts["camera/left/info"] == 0
    info = last["camera/right/info"]
    assert (info.width, info.height) == (1920, 1080) and info.fx_px == pytest.approx(3582.7, abs=0.1)
    img = last["camera/right/color"]
    assert (img.width, img.height) == (1920, 1080)
    assert read_metadata(path)["side_cameras"] == "right"
    boxes = [v["boxes_px"]["right"] for v in last["sim/truth"].vehicles]
    assert all(b is None or (0 <= b[0] <= b[2] <= 1920 and 0 <= b[1] <= b[3] <= 1080) for b in boxes)


def test_capture_passes_sim_parameters_to_its_sim_source():
    from services.capture.config import CaptureConfig
    from services.capture.sources.sim import SimSource

    cfg = CaptureConfig(source="sim", scenario="crossing", sim_params=["side_width=1920", "side_height=1080",
                                                                      "side_hfov_deg=30", "direction=from_right"])
    cfg.validate()
    params = cfg.sim_param_values()
    assert params == {"side_width": 1920, "side_height": 1080, "side_hfov_deg": 30, "direction": "from_right"}
    src = SimSource("crossing", 1, 0.2, realtime=False, render_sides=("right",), params={**params, "fps": 10.0,
                                                                                        "side_render_scale": 0.25})
    src.open()
    assert (src.intrinsics["right"].width, src.intrinsics["right"].height) == (1920, 1080)
    frame = src.read()
    assert frame.side["right"].shape == (1080, 1920, 3)
    src.close()
    with pytest.raises(ConfigError):
        CaptureConfig(source="sim", sim_params=["side_width"]).validate()
