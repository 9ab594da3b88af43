"""Side cameras start disabled, camera/control enables and disables them; bad control messages
are logged, counted and survived."""

import time

import cv2
import msgpack
import numpy as np
import pytest

from schemas.messages import CameraControl, Header
from tests.integration.conftest import Collector, wait_for

pytestmark = pytest.mark.integration

SIDE_W, SIDE_H = 320, 240


def make_video(path, frames=30):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (SIDE_W, SIDE_H))
    assert writer.isOpened()
    for i in range(frames):
        img = np.full((SIDE_H, SIDE_W, 3), (i * 8) % 256, np.uint8)
        cv2.putText(img, str(i), (20, 120), cv2.FONT_HERSHEY_SIMPLEX, 2, (255, 255, 255), 3)
        writer.write(img)
    writer.release()
    return path


def control(camera, enable, seq=0):
    return CameraControl(Header(seq, time.time_ns(), "test"), camera, enable, "test", "integration test")


def latest_state(got, camera):
    states = [m for m in got.decoded("camera/state") if m.camera == camera]
    return states[-1] if states else None


def test_side_camera_control_and_bad_messages(spawn_service, bus_client, zenoh_port, shared_data, tmp_path):
    video = make_video(tmp_path / "left.avi")
    bag = shared_data / "realsense" / "single_depth_color_640x480.bag"
    bus = bus_client(zenoh_port)
    got = Collector(bus, "camera/**")
    health = Collector(bus, "capture/health")
    svc = spawn_service("capture", ["--source", "bag", "--file", str(bag), "--loop", "--left", str(video)],
                        zenoh_port)
    svc.wait_alive(bus)
    assert got.wait(1, timeout=15, suffix="front/depth"), svc.output()
    assert wait_for(lambda: latest_state(got, "left") is not None, 5)
    assert latest_state(got, "left").enabled is False
    time.sleep(1.0)
    assert got.count("left/color") == 0, "a side camera must start disabled"

    # Malformed: not msgpack, wrong schema version, wrong field type; then front (rejected).
    bus.put_raw(bus.key("camera/control"), b"\x00\xffnot msgpack")
    body = control("left", True).to_dict()
    bus.put_raw(bus.key("camera/control"), msgpack.packb({**body, "schema": "CameraControl", "v": 99}))
    bus.put_raw(bus.key("camera/control"), msgpack.packb({**body, "enable": "yes", "schema": "CameraControl", "v": 1}))
    bus.publish("camera/control", control("front", False))
    time.sleep(0.5)
    assert got.count("left/color") == 0
    assert svc.running()

    # A valid message after the bad ones is acted on.
    bus.publish("camera/control", control("left", True, 1))
    assert got.wait(3, timeout=10, suffix="left/color"), svc.output()
    assert got.wait(1, timeout=5, suffix="left/info")
    assert wait_for(lambda: latest_state(got, "left").enabled, 5)
    left = got.decoded("left/color")[-1]
    assert (left.width, left.height) == (SIDE_W, SIDE_H)
    assert got.count("right/color") == 0, "only what is asked is enabled"

    bus.publish("camera/control", control("left", False, 2))
    assert wait_for(lambda: latest_state(got, "left").enabled is False, 5)
    time.sleep(0.3)  # frames already on the wire
    n = got.count("left/color")
    time.sleep(1.0)
    assert got.count("left/color") == n, "a disabled camera must stop publishing"

    def counters():
        beats = health.decoded()
        return beats[-1].counters if beats else {}

    assert wait_for(lambda: counters().get("control_malformed", 0) >= 3, 5), counters()
    c = counters()
    assert c["control_rejected"] >= 1 and c["control_applied"] >= 2
    out = svc.output()
    assert "camera/control: dropped a malformed message" in out
    assert "front camera is always on" in out
    assert svc.running()
    assert svc.stop() == 0
