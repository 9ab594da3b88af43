"""Simulator: frames, determinism, truth, TUM."""

import numpy as np
import pytest

from services.capture.sim import D455_COLOR, SCENARIOS, Simulator
from wayguide.errors import ConfigError


def first_frames(n=3, **kw):
    sim = Simulator("corridor", seed=kw.pop("seed", 0), duration_s=n / 30.0 + 0.01, length_m=20.0, **kw)
    return sim, list(sim.frames())


def test_frame_contents():
    sim, frames = first_frames(3)
    f = frames[-1]
    assert f.color_bgr.shape == (480, 640, 3) and f.color_bgr.dtype == np.uint8
    assert f.depth_mm.shape == (480, 640) and f.depth_mm.dtype == np.uint16
    assert 0.5 < (f.depth_mm > 0).mean() < 0.99
    assert 5 <= len(f.imu) <= 8  # 200 Hz / 30 Hz
    stamp, acc, gyr = f.imu[0]
    assert len(acc) == 3 and len(gyr) == 3 and isinstance(stamp, int)
    assert [fr.seq for fr in frames] == [0, 1, 2]
    assert abs(frames[1].stamp_ns - frames[0].stamp_ns - 33_333_333) < 8_000_000
    assert set(sim.intrinsics) == {"front", "left", "right"}
    assert sim.depth_units_m == 0.001
    k = sim.intrinsics["front"]
    assert abs(k.fx_px / D455_COLOR.fx_px - 1) <= 0.0071  # imperfect calibration, bounded
    t = f.truth
    for key in ("scenario", "position_m", "orientation_xyzw", "distance_walked_m", "hazards", "vehicles", "events"):
        assert key in t
    assert t["scenario"] == "corridor"
    assert 1.5 < t["position_m"][2] < 1.75
    assert np.linalg.norm(t["orientation_xyzw"]) == pytest.approx(1.0)
    assert len(sim.trajectory_tum()) == 3


def test_deterministic_by_seed():
    _, a = first_frames(2, seed=5)
    _, b = first_frames(2, seed=5)
    _, c = first_frames(2, seed=6)
    assert np.array_equal(a[1].color_bgr, b[1].color_bgr)
    assert np.array_equal(a[1].depth_mm, b[1].depth_mm)
    assert a[1].imu == b[1].imu
    assert not np.array_equal(a[1].color_bgr, c[1].color_bgr)
    # Iterating the same simulator twice gives the same frames (noise sources are re-seeded).
    sim = Simulator("corridor", seed=5, duration_s=2 / 30.0 + 0.01, length_m=20.0)
    again = [f.depth_mm for f in sim.frames()]
    assert np.array_equal(again[1], [f.depth_mm for f in sim.frames()][1])


def test_unknown_parameter_and_scenario_are_errors():
    with pytest.raises(ConfigError):
        Simulator("corridor", seed=0, duration_s=1.0, no_such_param=1)
    with pytest.raises(ConfigError):
        Simulator("nowhere", seed=0, duration_s=1.0)


def test_level_camera_at_rest_reads_gravity():
    sim = Simulator("corridor", seed=0, duration_s=0.3, length_m=10.0, pitch_deg=0.0, pitch_var_deg=0.0,
                    head_yaw_deg=0.0, roll_deg=0.0, start_delay_s=5.0, imu_misalignment_deg=0.0)
    frames = list(sim.frames())
    acc = np.array([a for f in frames for _, a, _ in f.imu])
    assert acc.mean(axis=0) == pytest.approx([0.0, -9.81, 0.0], abs=0.1)
    assert frames[-1].truth["pitch_deg"] == pytest.approx(0.0, abs=0.5)
    assert frames[-1].truth["roll_deg"] == pytest.approx(0.0, abs=0.5)
    assert frames[-1].truth["camera_height_m"] == pytest.approx(1.75 - 0.12, abs=0.03)


def test_all_scenarios_registered():
    for name in ("corridor",):
        assert name in SCENARIOS
