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


def test_mcap_recording_is_scored_against_sim_truth(tmp_path):
    from schemas import images as im
    from schemas.messages import CameraInfo, ImuBatch, SimTruth
    from services.capture.recording import RecordingWriter
    from services.obstacles.synth import accel_at_rest
    from wayguide.node import header

    T = camera_pose(0, 0, 1.6, 0, 35, 2)
    raw = np.round(render_depth(Scene(boxes=[(-0.2, 0.2, 2.0, 2.3, 0, 0.4)]), T) * 1000).astype(np.uint16)
    g = D455_640
    path = tmp_path / "walk.mcap"
    w = RecordingWriter(path)
    a = accel_at_rest(T).tolist()
    truth = [{"id": "box0", "kind": "obstacle", "subtype": "box", "distance_m": 2.0, "range_m": 2.0,
              "bearing_deg": 0.0, "height_m": 0.4, "ahead_m": 2.0, "in_view": True}]
    for k in range(5):
        stamp = 1_000_000_000 + k * 33_333_333
        dev = "wayguide/wg0/"
        # Recorded in the simulator's order: depth before the frame's info and IMU.
        w.write(dev + "camera/front/depth", im.depth_msg(header(k, "camera_front", stamp), raw, 0.001).encode(), stamp)
        w.write(dev + "camera/front/info", CameraInfo(header(k, "camera_front", stamp), "front", g.width, g.height,
                                                      g.fx_px, g.fy_px, g.cx_px, g.cy_px).encode(), stamp)
        w.write(dev + "camera/front/imu", ImuBatch(header(k, "imu", stamp), [stamp], [a], [[0.0, 0, 0]]).encode(), stamp)
        w.write(dev + "sim/truth", SimTruth(header(k, "world", stamp), "test", [0, 0, 1.6], [0, 0, 0, 1], 0.0,
                                            truth).encode(), stamp)
    w.close()
    out, _ = evaluate.evaluate(str(path), ObstaclesConfig(), camera_height_m=1.6)
    assert out["frames"] == 5  # the first depth frame waits for the camera info recorded after it
    assert out["frames_expected"]["box"] == 5
    assert out["recall"]["box"] == 80.0  # the tracker raises it on its second frame
    assert out["distance_error_median_m"]["box"] < 0.05
    assert "ms_per_frame_median" in out and "false_hazard_frames_pct" in out


def test_scorer_counts_a_passing_car_as_real_and_scores_edges_out_of_view_apart():
    from schemas.messages import Hazard
    from services.obstacles.detector import FrameResult

    def frame(hazards):
        return FrameResult(0, "ok", "", True, None, np.zeros((2, 2), np.uint8), [], hazards, 3.0)

    sc = evaluate.Scorer()
    # A car crossing 1.0-2.8 m in front of a walker at the origin facing +y (heading 90 deg).
    car = {"id": "car0", "position_m": [0.0, 1.9, 0.0], "length_m": 4.2, "width_m": 1.8,
           "visible_px": {"front": 150000}}
    sc.add(frame([Hazard("ahead", "obstacle", 1.02, 0.0, 1.4, 0.9, 3)]), [], 1, [car], (0.0, 0.0), 90.0)
    # A kerb 1.0 m ahead whose edge is below the view (the lowest row meets the ground at 1.5 m).
    kerb = {"id": "kerb", "kind": "drop_off", "subtype": "curb", "range_m": 1.0, "ahead_m": 1.0, "in_view": True}
    sc.add(frame([]), [kerb], 2, bottom_view_m=1.5)
    kerb2 = dict(kerb, range_m=2.0, ahead_m=2.0)
    sc.add(frame([Hazard("ahead", "drop_off", 2.03, 0.0, -0.12, 0.9, 3)]), [kerb2], 3, bottom_view_m=1.5)
    out = sc.summary()
    assert out["clear_frames"] == 0  # the car is there: not a false alarm on clear floor
    assert out["recall"]["vehicle"] == 100.0 and out["precision"]["ahead"] == 100.0
    assert out["recall"]["curb"] == 50.0 and out["recall_edge_in_view"]["curb"] == 100.0


def test_bottom_of_view_meets_the_ground_where_the_geometry_says():
    import math

    from services.obstacles.floor import Intrinsics

    from wayguide.geometry import quat_from_R

    intr = Intrinsics(640, 480, 386.0, 386.0, 320.0, 240.0)
    T = camera_pose(0, 0, 1.6, 0.0, 10.0, 0.0)  # facing +y (heading 90 deg), 10 deg down
    q = quat_from_R(T[:3, :3])
    lowest = 10.0 + math.degrees(math.atan((480 - 1 - 240) / 386.0))
    assert evaluate.bottom_view_ground_m(q, 1.6, intr) == pytest.approx(1.6 / math.tan(math.radians(lowest)), rel=1e-3)
    assert evaluate.heading_from_orientation(q) == pytest.approx(90.0, abs=0.1)
