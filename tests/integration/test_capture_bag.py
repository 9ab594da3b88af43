"""capture --source bag on the real D435 recording: colour, depth, intrinsics over Zenoh."""

import numpy as np
import pytest

from schemas.images import color_array, depth_m
from schemas.messages import CameraInfo, ColorImage, DepthImage
from tests.integration.conftest import Collector

pytestmark = pytest.mark.integration

#: The bag looks at a surface about 1.5 m away (its README); centre pixel of the aligned depth.
EXPECTED_CENTRE_M = 1.5
CENTRE_TOLERANCE_M = 0.15


def bag_truth(path):
    """Colour intrinsics and depth scale read straight from the bag with pyrealsense2."""
    import pyrealsense2 as rs

    dev = rs.context().load_device(str(path))
    out = {}
    for s in dev.query_sensors():
        for p in s.get_stream_profiles():
            if p.stream_type() == rs.stream.color:
                out["color"] = p.as_video_stream_profile().get_intrinsics()
        if s.is_depth_sensor():
            out["scale"] = s.as_depth_sensor().get_depth_scale()
    return out


def test_bag_publishes_colour_depth_info(spawn_service, bus_client, zenoh_port, shared_data):
    bag = shared_data / "realsense" / "single_depth_color_640x480.bag"
    truth = bag_truth(bag)
    bus = bus_client(zenoh_port)
    got = Collector(bus, "camera/**")
    svc = spawn_service("capture", ["--source", "bag", "--file", str(bag), "--loop"], zenoh_port)
    svc.wait_alive(bus)
    assert got.wait(1, timeout=15, suffix="front/depth"), svc.output()
    assert got.wait(1, timeout=10, suffix="front/info"), svc.output()
    assert got.wait(1, timeout=10, suffix="front/color"), svc.output()

    depth: DepthImage = got.decoded("front/depth")[0]
    d = depth_m(depth)
    assert d.shape == (480, 640)
    centre = float(np.median(d[238:243, 318:323]))  # 5x5 median: one noisy pixel must not decide
    assert abs(centre - EXPECTED_CENTRE_M) < CENTRE_TOLERANCE_M
    assert depth.depth_units_m == pytest.approx(truth["scale"])

    info: CameraInfo = got.decoded("front/info")[0]
    k = truth["color"]
    assert (info.width, info.height) == (k.width, k.height)
    assert info.fx_px == pytest.approx(k.fx) and info.fy_px == pytest.approx(k.fy)
    assert info.cx_px == pytest.approx(k.ppx) and info.cy_px == pytest.approx(k.ppy)
    assert info.depth_units_m == pytest.approx(truth["scale"])

    color: ColorImage = got.decoded("front/color")[0]
    assert color_array(color).shape == (480, 640, 3)

    # No IMU in this bag: said once, clearly, and frames keep coming without camera/front/imu.
    n = got.count("front/depth")
    assert got.wait(n + 2, timeout=10, suffix="front/depth")
    assert got.count("front/imu") == 0
    out = svc.output()
    assert out.count("has no accel or gyro stream") == 1, out
    assert svc.running()
    assert svc.stop() == 0
