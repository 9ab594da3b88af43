"""The demo's exit code: capture failing or a service dying during the walk is exit 1, named.

No real services: the process spawning is replaced by fake processes that declare their
liveliness on a FakeBus, so a test takes well under a second.
"""

import json
import time

import pytest

import wayguide.bus as wbus
import wayguide.demo as demo
from wayguide.bus import FakeBus, FakeNetwork
from wayguide.node import StopFlag

#: How long the fake capture "replays" before it exits (the demo polls every 0.2 s).
CAPTURE_RUN_S = 0.3


class FakeProc:
    """A Popen stand-in: running until told to exit (or SIGTERM from stop_all: exit 0)."""

    def __init__(self, exit_code=None, after_s=0.0):
        self.returncode = None
        self._exit = (exit_code, time.monotonic() + after_s) if exit_code is not None else None

    def poll(self):
        if self.returncode is None and self._exit and time.monotonic() >= self._exit[1]:
            self.returncode = self._exit[0]
        return self.returncode

    def die(self, code):
        self.returncode = code

    def send_signal(self, _sig):
        if self.returncode is None:
            self.returncode = 0

    def wait(self, _timeout=None):
        return self.returncode

    def kill(self):
        self.returncode = -9


@pytest.fixture
def world(monkeypatch, tmp_path):
    net = FakeNetwork()
    monkeypatch.setattr(wbus, "ZenohBus", lambda cfg: FakeBus(cfg.device, net))
    monkeypatch.setattr(StopFlag, "install", lambda self: None)
    monkeypatch.setattr(demo, "overlay_real_frame", lambda out_dir: None)
    monkeypatch.setattr(demo, "DRAIN_S", 0.0)
    procs: dict[str, FakeProc] = {}
    plan = {"capture_exit": 0, "on_capture": lambda procs: None}
    buses = []

    def spawn(args, log_dir, name, env=None):
        if name == "capture":
            p = FakeProc(plan["capture_exit"], CAPTURE_RUN_S)
            plan["on_capture"](procs)
        else:
            p = FakeProc()
            bus = FakeBus("wg0", net)
            bus.declare_alive(name)
            buses.append(bus)
        procs[name] = p
        return p

    monkeypatch.setattr(demo, "spawn", spawn)
    rec = tmp_path / "walk.mcap"
    rec.write_bytes(b"not read: the fake capture does not open it")
    argv = ["--recording", str(rec), "--out", str(tmp_path / "out")]
    yield plan, procs, argv, tmp_path / "out"
    for b in buses:
        b.close()


def summary(out_dir):
    return json.loads((out_dir / "demo_summary.json").read_text())


def test_a_walk_that_goes_well_exits_0(world):
    plan, procs, argv, out = world
    assert demo.main(argv) == 0
    assert summary(out)["failures"] == []


def test_capture_failing_is_exit_1_naming_capture_and_its_log(world, capsys):
    plan, procs, argv, out = world
    plan["capture_exit"] = 1  # e.g. a damaged recording
    assert demo.main(argv) == 1
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith("wayguide: error: demo: capture exited with 1") and "capture.log" in line
    assert summary(out)["failures"] == [{"process": "capture", "exit_code": 1,
                                         "log": str(out / "logs" / "capture.log")}]


def test_a_service_dying_mid_walk_is_exit_1(world, capsys):
    plan, procs, argv, out = world
    plan["on_capture"] = lambda procs: procs["odometry"].die(-11)  # crashes once the walk has started
    assert demo.main(argv) == 1
    err = capsys.readouterr().err
    assert "odometry exited with -11" in err and "odometry.log" in err
    assert [f["process"] for f in summary(out)["failures"]] == ["odometry"]


def test_a_missing_recording_is_an_error_up_front(world, tmp_path, capsys):
    plan, procs, argv, out = world
    assert demo.main(["--recording", str(tmp_path / "nope.mcap"), "--out", str(out)]) == 1
    assert not procs, "nothing is started for a recording that is not there"
    assert "nope.mcap" in capsys.readouterr().err.strip().splitlines()[-1]
