"""The real bus over Zenoh on loopback: explicit endpoints, and the no-flag default."""

import socket
import subprocess
import sys
import textwrap
import time

from schemas.messages import CameraControl, Header
from wayguide.bus import BusConfig, ZenohBus


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(pred, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


PUBLISHER = textwrap.dedent("""
    import sys, time
    from schemas.messages import CameraControl, Header
    from wayguide.bus import BusConfig, ZenohBus
    bus = ZenohBus(BusConfig(**eval(sys.argv[1])))
    tok = bus.declare_alive("pubtest")
    time.sleep(1.0)
    bus.put_raw(bus.key("camera/control"), b"not msgpack at all")
    for i in range(20):
        bus.publish("camera/control", CameraControl(Header(i, time.time_ns(), "x"), "right", True, "test"))
        time.sleep(0.02)
    time.sleep(0.5)
    bus.close()
""")


def run_pair(sub_cfg: BusConfig, pub_cfg: dict):
    got, alive = [], []
    bus = ZenohBus(sub_cfg)
    try:
        bus.subscribe("camera/control", lambda k, m: got.append(m))
        bus.watch_alive(lambda s, a: alive.append((s, a)))
        proc = subprocess.Popen([sys.executable, "-c", PUBLISHER, repr(pub_cfg)])
        assert proc.wait(30) == 0
        wait_for(lambda: ("pubtest", False) in alive, 3.0)
        return got, alive, bus.stats.decode_errors[bus.key("camera/control")]
    finally:
        bus.close()


def test_explicit_loopback_endpoints_no_multicast():
    port = free_port()
    sub = BusConfig(listen=[f"tcp/127.0.0.1:{port}"])
    got, alive, errors = run_pair(sub, {"connect": [f"tcp/127.0.0.1:{port}"]})
    assert [m.header.seq for m in got] == list(range(20))
    assert isinstance(got[0], CameraControl)
    assert errors == 1  # the garbage payload was counted, not delivered
    assert ("pubtest", True) in alive and ("pubtest", False) in alive


def test_no_flag_default_finds_each_other_over_loopback():
    port = free_port()  # the default rendezvous port, moved off 7447 so tests never clash with a demo
    got, alive, _ = run_pair(BusConfig(loopback_port=port), {"loopback_port": port})
    assert len(got) == 20
