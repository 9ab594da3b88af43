"""Offline inputs and the evaluation command on the real slambook2 TUM-layout frames."""

import json
from pathlib import Path

import numpy as np
import pytest

from services.odometry.evaluate import main
from services.odometry.inputs import TumFolder, open_input
from wayguide.errors import InputError

REPO = Path(__file__).resolve().parents[2]
SLAMBOOK = REPO.parent / "shared" / "data" / "rgbd" / "slambook2-ch5"


def _shared(path: Path) -> Path:
    import os

    base = os.environ.get("WAYGUIDE_SHARED_DIR")
    return Path(base) / path.relative_to(REPO.parent / "shared") if base else path


@pytest.fixture(scope="module")
def slambook():
    p = _shared(SLAMBOOK)
    assert p.is_dir(), f"expected the shared slambook2 frames at {p}"
    return p


def test_tum_folder_reads_frames_truth_and_calibration(slambook):
    src = TumFolder(slambook)
    assert (src.intrinsics.fx_px, src.intrinsics.cy_px) == (518.0, 253.5)
    frames = list(src.frames())
    assert len(frames) == 5
    f = frames[0]
    assert f.color_bgr.shape == (480, 640, 3) and f.depth_m.dtype == np.float32
    valid = f.depth_m[f.depth_m > 0]
    assert 0.3 < float(np.median(valid)) < 10.0  # metres, 5000 units per metre
    assert all(fr.truth is not None for fr in frames)


def test_open_input_errors_are_clear(tmp_path):
    with pytest.raises(InputError, match="rgb.txt"):
        open_input(str(tmp_path))
    with pytest.raises(InputError, match="expected a TUM folder"):
        open_input(str(tmp_path / "x.avi"))


def test_eval_writes_trajectory_and_metrics(slambook, tmp_path, capsys):
    out, traj = tmp_path / "m.json", tmp_path / "t.txt"
    rc = main([str(slambook), "--method", "flow", "--json", str(out), "--traj", str(traj)])
    assert rc == 0
    m = json.loads(out.read_text())
    for key in ("ate_m", "rpe_trans_m", "rpe_rot_deg", "drift_pct", "distance_error_pct", "fps",
                "ms_per_frame_median", "ms_per_frame_p99", "methods_chosen"):
        assert key in m
    lines = [l for l in traj.read_text().splitlines() if not l.startswith("#")]
    assert [float(l.split()[0]) for l in lines] == [1.0, 2.0, 3.0, 4.0, 5.0]
    # every consecutive pair tracked: 0.2-0.7 m and up to 25 degrees apart; a lost pair is ~0.4 m / 25 deg off
    assert m["rpe_trans_max_m"] < 0.1 and m["rpe_rot_max_deg"] < 2.0
    assert "pair" in capsys.readouterr().out


def test_eval_bad_input_is_one_line_error(tmp_path, capsys):
    assert main([str(tmp_path / "missing.mcap")]) == 1
    assert "expected an existing .mcap" in capsys.readouterr().err


def test_eval_on_a_recording_of_a_simulated_walk(tmp_path):
    from services.capture.sim.cli import write_recording

    rec = write_recording("corridor", 5, 0.35, tmp_path / "rec")
    out = tmp_path / "m.json"
    assert main([str(rec), "--method", "auto", "--json", str(out), "--traj", str(tmp_path / "t.txt")]) == 0
    m = json.loads(out.read_text())
    assert m["frames"] >= 8 and m["frames_with_truth"] == m["frames"]
    assert m["methods_chosen"].get("flow", 0) >= m["frames"] - 2
    assert m["rpe_trans_m"] < 0.01  # a standing start: millimetres per frame


def test_realsense_bag_playback():
    bag = _shared(REPO.parent / "shared" / "data" / "realsense" / "single_depth_color_640x480.bag")
    src = open_input(str(bag))
    frames = list(src.frames())
    assert frames and frames[0].color_bgr.shape == (480, 640, 3)
    assert src.intrinsics.fx_px > 500 and 0.3 < float(np.median(frames[0].depth_m[frames[0].depth_m > 0])) < 10


def test_realsense_db3_gives_every_frame_with_its_imu_samples(tmp_path):
    """The pipeline playback used before dropped frame 0 and kept one motion sample per frameset."""
    from services.capture.sources.rs_synthetic import SyntheticSpec, write_synthetic_db3

    n = 8
    db3 = write_synthetic_db3(tmp_path / "walk.db3", SyntheticSpec(frames=n))
    src = open_input(str(db3))
    frames = list(src.frames())
    assert [f.seq for f in frames] == list(range(n))
    # the synthetic depth is a plane at 1500 + i mm; metres after the units
    assert abs(float(np.median(frames[3].depth_m[frames[3].depth_m > 0])) - 1.503) < 0.002
    # 200 Hz IMU against 30 Hz frames: several samples per frame, not one
    assert sum(len(f.imu) for f in frames[1:]) >= 5 * (n - 1)
    assert all(s <= f.stamp_ns + 10_000_000 for f in frames for s, _, _ in f.imu)
