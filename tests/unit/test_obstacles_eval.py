"""The evaluator on the real RealSense frame (no IMU): it runs, says what it cannot see, draws."""

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.obstacles import evaluate
from services.obstacles.config import ObstaclesConfig
from services.obstacles.detector import ObstacleDetector
from services.obstacles.overlay import write_overlay
from services.obstacles.synth import D455_640, Scene, camera_pose, render_depth
from services.obstacles.attitude import Attitude
from services.obstacles.synth import up_in_camera

REPO = Path(__file__).resolve().parents[2]
SHARED = Path(os.environ.get("WAYGUIDE_SHARED_DIR", REPO.parent / "shared"))
BAG = SHARED / "data" / "realsense" / "single_depth_color_640x480.bag"


@pytest.mark.skipif(not BAG.is_file(), reason="shared data not present on this machine")
def test_real_bag_runs_and_writes_an_overlay(tmp_path):
    out_json, png = tmp_path / "ob.json", tmp_path / "ob.png"
    rc = evaluate.main([str(BAG), "--json", str(out_json), "--overlay-out", str(png)])
    assert rc == 0
    res = json.loads(out_json.read_text())
    assert res["frames"] == 1
    last = res["last_frame"]
    # A bag has no IMU; this frame shows walls and no floor: the service says so, never "clear".
    assert last["status"] == "no_imu"
    assert not last["floor_visible"] and last["clear_ahead_m"] is None
    img = cv2.imread(str(png))
    assert img is not None and img.shape == (480, 640, 3)


def test_overlay_draws_floor_and_hazard(tmp_path):
    T = camera_pose(0, 0, 1.6, 0, 35, 0)
    depth = render_depth(Scene(boxes=[(-0.3, 0.3, 1.8, 2.1, 0, 0.5)]), T)
    det = ObstacleDetector(ObstaclesConfig(), D455_640, 1.6, True)
    for k in range(3):
        res = det.process(depth, k, Attitude(up_in_camera(T), False, 0.0))
    gray = np.full((480, 640, 3), 128, np.uint8)
    p = write_overlay(gray, res, tmp_path / "o.png")
    img = cv2.imread(str(p))
    assert (img[400, 320] != 128).any()  # floor tinted
    assert img[:, :, 2].max() > 200  # red obstacle outline / tint present
