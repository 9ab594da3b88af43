"""Integration helpers: services as subprocesses over real Zenoh on loopback.

Topology of a test: the test's own session (``bus_client(port)``) listens on a free loopback port
and every service started with ``spawn_service(command, args, port)`` connects to it (and listens
on a port of its own, so gossip lets the services reach each other directly). Multicast is off.

    def test_x(spawn_service, bus_client, zenoh_port):
        bus = bus_client(zenoh_port)                      # listens on the port
        got = Collector(bus, "camera/front/depth")
        svc = spawn_service("capture", ["--source", "bag", "--file", BAG, "--loop"], zenoh_port)
        svc.wait_alive(bus)                               # its liveliness token is up
        assert got.wait(1, timeout=10)
        ...                                               # processes are SIGTERMed at teardown

``spawn_service`` runs ``python -m wayguide <command>`` (any entry of wayguide.cli) with stdout and
stderr captured to a file; ``proc.output()`` reads it, ``proc.stop()`` ends it (SIGTERM, then kill).
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

import pytest

REPO = Path(__file__).resolve().parents[2]
PYTHON = sys.executable
#: SIGTERM, then this long for a clean exit before SIGKILL.
STOP_GRACE_S = 5.0


def shared_dir() -> Path:
    return Path(os.environ.get("WAYGUIDE_SHARED_DIR", REPO.parent / "shared"))


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def run_command(command: str, args: list[str], timeout: float = 30.0) -> subprocess.CompletedProcess:
    """Run ``python -m wayguide <command> ...`` to completion (a CLI tool), output captured."""
    return subprocess.run([PYTHON, "-m", "wayguide", command, *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def wait_for(predicate: Callable[[], bool], timeout: float, period: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period)
    return bool(predicate())


class ServiceProcess:
    """One service subprocess with its output in a file."""

    def __init__(self, name: str, argv: list[str], log_path: Path, env: dict[str, str] | None = None):
        self.name = name
        self.argv = argv
        self.log_path = log_path
        self._fh = open(log_path, "wb")
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.proc = subprocess.Popen(argv, cwd=REPO, stdout=self._fh, stderr=subprocess.STDOUT, env=full_env)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def output(self) -> str:
        self._fh.flush()
        return self.log_path.read_text(errors="replace")

    def running(self) -> bool:
        return self.proc.poll() is None

    def wait_log(self, pattern: str, timeout: float = 10.0) -> bool:
        rx = re.compile(pattern)
        return wait_for(lambda: bool(rx.search(self.output())), timeout)

    def wait_alive(self, bus, service: str | None = None, timeout: float = 15.0) -> None:
        """Block until the liveliness token of ``service`` (default: the command name) shows up."""
        want = service or self.name
        seen = threading.Event()

        def on_alive(svc: str, alive: bool) -> None:
            if svc == want and alive:
                seen.set()

        handle = bus.watch_alive(on_alive)
        try:
            deadline = time.monotonic() + timeout
            while not seen.wait(0.1):
                if not self.running():
                    raise AssertionError(f"{self.name} exited with {self.proc.returncode} before it was alive:\n"
                                         f"{self.output()[-4000:]}")
                if time.monotonic() > deadline:
                    raise AssertionError(f"{self.name} not alive after {timeout} s:\n{self.output()[-4000:]}")
        finally:
            handle.undeclare()

    def wait_exit(self, timeout: float = 15.0) -> int:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{self.name} still running after {timeout} s:\n{self.output()[-4000:]}") from None

    def stop(self, grace_s: float = STOP_GRACE_S) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(grace_s)
        self._fh.close()
        return self.proc.returncode


class Collector:
    """Records raw (key, payload) of a topic suffix or key expression, in arrival order."""

    def __init__(self, bus, topic: str):
        self.expr = topic if topic.startswith("wayguide/") else f"wayguide/{bus.device}/{topic}"
        self.items: list[tuple[str, bytes]] = []
        self._cond = threading.Condition()
        self.handle = bus.subscribe_raw(self.expr, self._on)

    def _on(self, key: str, payload: bytes) -> None:
        with self._cond:
            self.items.append((key, payload))
            self._cond.notify_all()

    def count(self, suffix: str | None = None) -> int:
        with self._cond:
            return sum(1 for k, _ in self.items if suffix is None or k.endswith(suffix))

    def wait(self, n: int, timeout: float = 10.0, suffix: str | None = None) -> bool:
        deadline = time.monotonic() + timeout
        with self._cond:
            while sum(1 for k, _ in self.items if suffix is None or k.endswith(suffix)) < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def decoded(self, suffix: str | None = None) -> list:
        from schemas.keys import decode_for_key

        with self._cond:
            items = [(k, p) for k, p in self.items if suffix is None or k.endswith(suffix)]
        return [decode_for_key(k, p) for k, p in items]

    def clear(self) -> None:
        with self._cond:
            self.items.clear()


@pytest.fixture
def zenoh_port() -> int:
    return free_port()


@pytest.fixture
def spawn_service(tmp_path):
    """``spawn_service(command, args, port, listen=False, env=None, device="wg0")`` -> ServiceProcess.

    ``port``: connect to it (and listen on a free port of its own), or listen on it with
    ``listen=True``; None adds no endpoint flags (pass them in ``args``).
    """
    procs: list[ServiceProcess] = []

    def spawn(command: str, args: list[str] | None = None, port: int | None = None, listen: bool = False,
              env: dict[str, str] | None = None, device: str | None = "wg0") -> ServiceProcess:
        argv = [PYTHON, "-m", "wayguide", command, *(args or [])]
        if port is not None:
            if listen:
                argv += ["--listen", endpoint(port)]
            else:
                argv += ["--connect", endpoint(port), "--listen", endpoint(free_port())]
        if device is not None:  # None for commands without bus flags (router)
            argv += ["--device", device]
        log_path = tmp_path / f"{command}-{len(procs)}.log"
        proc = ServiceProcess(command, argv, log_path, env)
        procs.append(proc)
        return proc

    yield spawn
    for p in reversed(procs):
        p.stop()


@pytest.fixture
def bus_client():
    """``bus_client(port, listen=True, device="wg0")`` -> a ZenohBus; closed at teardown."""
    from wayguide.bus import BusConfig, ZenohBus

    buses = []

    def make(port: int, listen: bool = True, device: str = "wg0"):
        cfg = BusConfig(device=device, listen=[endpoint(port)] if listen else [],
                        connect=[] if listen else [endpoint(port)])
        bus = ZenohBus(cfg)
        buses.append(bus)
        return bus

    yield make
    for b in reversed(buses):
        b.close()


@pytest.fixture
def shared_data() -> Path:
    path = shared_dir() / "data"
    assert path.is_dir(), f"shared data not found at {path} (set WAYGUIDE_SHARED_DIR)"
    return path
