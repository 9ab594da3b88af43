"""The obstacles service as a process over real Zenoh on loopback (explicit endpoints, no multicast).

This test process plays the camera: it publishes camera/front/{info,imu,depth} of an analytic scene
with a box 1.3 m ahead and checks the service's Obstacles, SpeechRequest, heartbeat and liveliness;
then it stops the IMU and checks that the service says so and keeps working.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from schemas import images
from schemas.messages import CameraInfo, ImuBatch
from services.obstacles.synth import D455_640, Scene, accel_at_rest, camera_pose, render_depth
from wayguide.bus import BusConfig, ZenohBus
from wayguide.node import header

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
FRAME_PERIOD_S = 1 / 15


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def service(tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    env = dict(os.environ, WAYGUIDE_LOG_LEVEL="INFO", PYTHONPATH=str(REPO))
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.obstacles", "--listen", endpoint, "--no-multicast",
         "--camera-height", "1.6", "--calibration-dir", str(tmp_path / "cal"), "--device", "itest"],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    yield proc, endpoint
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def test_box_ahead_over_zenoh(service):
    proc, endpoint = service
    bus = ZenohBus(BusConfig(device="itest", connect=[endpoint]))
    got = {"obs": [], "speech": [], "health": [], "alive": []}
    lock = threading.Lock()

    def keep(name):
        def cb(_k, m):
            with lock:
                got[name].append(m)
        return cb

    bus.subscribe("obstacles/hazards", keep("obs"))
    bus.subscribe("voice/request", keep("speech"))
    bus.subscribe("obstacles/health", keep("health"))
    bus.watch_alive(lambda s, a: got["alive"].append((s, a)))
    T = camera_pose(0, 0, 1.6, 0, 40, 2)
    raw = np.round(render_depth(Scene(boxes=[(-0.25, 0.25, 1.3, 1.6, 0, 0.4)]), T) * 1000).astype(np.uint16)
    g = D455_640
    info = CameraInfo(header(0, "camera_front"), "front", g.width, g.height, g.fx_px, g.fy_px, g.cx_px, g.cy_px,
                      depth_units_m=0.001)
    accel = accel_at_rest(T).tolist()

    def send(k: int, imu: bool) -> None:
        stamp = time.time_ns()
        bus.publish("camera/front/info", info)
        if imu:
            bus.publish("camera/front/imu", ImuBatch(header(k, "imu", stamp), [stamp - 10_000_000, stamp],
                                                     [accel, accel], [[0.0, 0, 0]] * 2))
        bus.publish("camera/front/depth", images.depth_msg(header(k, "camera_front", stamp), raw, 0.001))

    def wait_for(pred, timeout_s, imu=True, start=0):
        end = time.monotonic() + timeout_s
        k = start
        while time.monotonic() < end:
            assert proc.poll() is None, proc.stdout.read()
            send(k, imu)
            k += 1
            time.sleep(FRAME_PERIOD_S)
            with lock:
                if pred():
                    return k
        with lock:
            tail = [(m.status, [(h.sector, h.kind, h.distance_m) for h in m.hazards]) for m in got["obs"][-3:]]
        raise AssertionError(f"timed out; last Obstacles: {tail}")

    try:
        # Zenoh needs a moment to connect; frames are re-sent until the service answers.
        k = wait_for(lambda: any(h.sector == "ahead" for m in got["obs"] for h in m.hazards) and got["speech"], 20.0)
        with lock:
            last = [m for m in got["obs"] if m.hazards][-1]
            speech = list(got["speech"])
        hz = [h for h in last.hazards if h.sector == "ahead"][0]
        assert last.status == "ok" and last.floor_visible
        assert hz.kind == "obstacle" and hz.distance_m == pytest.approx(1.3, abs=0.06)
        assert speech[0].priority == "urgent" and speech[0].key == "obstacles:ahead:obstacle"
        assert speech[0].text.startswith("Stop.") and speech[0].magnitude == pytest.approx(hz.distance_m, abs=0.01)
        assert ("obstacles", True) in got["alive"]
        # The IMU stops: the service reports it stale and keeps finding the box from the depth alone.
        n0 = len(got["obs"])
        wait_for(lambda: any(m.status == "imu_stale" and m.hazards for m in got["obs"][n0:]), 10.0, imu=False, start=k)
        with lock:
            assert got["health"] and got["health"][-1].service == "obstacles"
            assert got["health"][-1].counters["frames"] > 0
    finally:
        bus.close()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0
