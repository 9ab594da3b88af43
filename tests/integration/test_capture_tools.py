"""`wayguide router`, `wayguide topics`, `wayguide echo` against a live capture."""

import json

import pytest

from tests.integration.conftest import Collector, endpoint, run_command

pytestmark = pytest.mark.integration


def test_router_topics_echo(spawn_service, bus_client, zenoh_port, shared_data):
    bag = shared_data / "realsense" / "single_depth_color_640x480.bag"
    router = spawn_service("router", ["--listen", endpoint(zenoh_port)], device=None)
    assert router.wait_log(" up: listen", timeout=10), router.output()
    cap = spawn_service("capture", ["--source", "bag", "--file", str(bag), "--loop", "--mode", "client",
                                    "--connect", endpoint(zenoh_port)])
    bus = bus_client(zenoh_port, listen=False)
    got = Collector(bus, "camera/front/depth")
    cap.wait_alive(bus)
    assert got.wait(1, timeout=15), cap.output()  # capture (client) -> router -> us

    conn = ["--mode", "client", "--connect", endpoint(zenoh_port)]
    topics = run_command("topics", ["--duration", "2.5", "--json", *conn])
    assert topics.returncode == 0, topics.stderr
    doc = json.loads(topics.stdout)
    rows = {r["key"]: r for r in doc["topics"]}
    depth = rows["wayguide/wg0/camera/front/depth"]
    assert depth["schema"] == "DepthImage v1" and depth["rate_hz"] > 0
    assert rows["wayguide/wg0/camera/front/info"]["schema"] == "CameraInfo v1"
    assert "capture" in doc["alive"]

    echo = run_command("echo", ["camera/front/depth", "--count", "1", "--json", "--timeout", "15", *conn])
    assert echo.returncode == 0, echo.stderr
    msg = json.loads(echo.stdout.strip().splitlines()[0])
    assert msg["image"]["shape"] == [480, 640] and msg["image"]["dtype"] == "uint16"
    assert abs(msg["image"]["centre_m"] - 1.5) < 0.15
    table = run_command("topics", ["--duration", "1.5", *conn])
    assert "camera/front/color" in table.stdout and "alive: " in table.stdout
