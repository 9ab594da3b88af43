"""Capture replays a simulated walk over real Zenoh; the odometry service publishes poses; the
walked distance it reports matches the simulator's ground truth."""

import time

import pytest

from tests.integration.conftest import Collector, wait_for

pytestmark = pytest.mark.integration

#: A short corridor walk: ~4 s of walking after a short stand (about 3-4 m).
WALK_S = 4.5


def test_odometry_over_zenoh_tracks_the_walked_distance(spawn_service, bus_client, zenoh_port):
    bus = bus_client(zenoh_port)
    poses = Collector(bus, "odometry/pose")
    truth = Collector(bus, "sim/truth")
    health = Collector(bus, "odometry/health")
    odo = spawn_service("odometry", [], zenoh_port)
    odo.wait_alive(bus)
    cap = spawn_service("capture", ["--source", "sim", "--scenario", "corridor", "--seed", "7", "--duration",
                                    str(WALK_S), "--no-realtime", "--start-delay", "1.5"], zenoh_port,
                        env={"WAYGUIDE_CAPTURE_SIM_SIDES": ""})  # the front camera only: faster
    assert poses.wait(10, timeout=40), f"no poses:\n{odo.output()[-3000:]}\n{cap.output()[-3000:]}"
    cap.wait_exit(timeout=60)
    # let the last frames through, then stop counting
    n = -1
    while n != poses.count():
        n = poses.count()
        time.sleep(1.0)
    got = poses.decoded()
    truths = {t.header.seq: t for t in truth.decoded()}
    assert len(got) >= 0.8 * len(truths) > 0, f"{len(got)} poses for {len(truths)} frames"
    last = got[-1]
    t = truths[last.header.seq]
    assert t.distance_walked_m > 2.0
    valid = sum(p.valid for p in got) / len(got)
    assert valid > 0.9, [p.reason for p in got if not p.valid][:5]
    err = abs(last.distance_m - t.distance_walked_m)
    assert err < 0.05 * t.distance_walked_m + 0.05, (last.distance_m, t.distance_walked_m)
    assert health.wait(1, timeout=5)
    assert wait_for(lambda: odo.running(), 1)
