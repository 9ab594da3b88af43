"""wayguide sim: the recording written is complete and readable."""

import json
from collections import Counter

import numpy as np

from schemas import images
from schemas.keys import decode_for_key
from services.capture.recording import read_metadata, read_recording
from services.capture.sim.cli import main, write_recording


def test_write_recording_is_readable(tmp_path):
    path = write_recording("corridor", 3, 0.1, tmp_path, side_cameras=True, length_m=15.0)
    assert path == tmp_path / "corridor_3.mcap"
    counts = Counter()
    last = {}
    stamps = []
    for rec in read_recording(path):
        counts[rec.key.split("/", 2)[2]] += 1
        last[rec.key.split("/", 2)[2]] = decode_for_key(rec.key, rec.payload)
        if rec.key.endswith("front/color"):
            stamps.append(rec.log_time_ns)
    n = 3
    for suffix in ("camera/front/color", "camera/front/depth", "camera/front/info", "camera/front/imu",
                   "camera/left/color", "camera/left/info", "camera/right/color", "camera/right/info", "sim/truth"):
        assert counts[suffix] == n, suffix
    depth = images.depth_array(last["camera/front/depth"])
    assert depth.shape == (480, 640) and depth.dtype == np.uint16 and depth.max() > 0
    assert last["camera/front/info"].depth_units_m == 0.001
    assert len(last["camera/front/imu"].stamps_ns) >= 5
    truth = last["sim/truth"]
    assert truth.scenario == "corridor" and truth.header.seq == n - 1
    assert stamps == sorted(stamps) and stamps[-1] == last["camera/front/color"].header.stamp_ns
    gt = (tmp_path / "groundtruth.txt").read_text().splitlines()
    assert len([line for line in gt if not line.startswith("#")]) == n
    lines = (tmp_path / "truth.jsonl").read_text().splitlines()
    assert len(lines) == n and json.loads(lines[0])["seq"] == 0
    cfg = json.loads((tmp_path / "corridor_3.config.json").read_text())
    assert cfg["sim"]["seed"] == 3 and cfg["scenario_params"]["length_m"] == 15.0
    assert read_metadata(path)["scenario"] == "corridor"


def test_cli_main(tmp_path, capsys):
    rc = main(["--scenario", "corridor", "--seed", "1", "--duration", "0.1", "--out", str(tmp_path),
               "--param", "length_m=12"])
    assert rc == 0
    assert (tmp_path / "corridor_1.mcap").is_file()
    assert main(["--scenario", "corridor", "--duration", "0.1", "--out", str(tmp_path), "--param", "nope=1"]) == 1
    assert main(["--scenario", "corridor", "--seed", "2", "--duration", "0.07", "--out", str(tmp_path), "--compress",
                 "--param", "length_m=12"]) == 0
    recs = [r for r in read_recording(tmp_path / "corridor_2.mcap") if r.key.endswith("front/depth")]
    msg = decode_for_key(recs[0].key, recs[0].payload)
    assert msg.encoding == "png" and images.depth_array(msg).shape == (480, 640)
