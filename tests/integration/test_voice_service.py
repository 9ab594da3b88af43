"""The voice service as a process over real Zenoh on loopback, judged only by its SpeechEvents.

One voice process for the module (espeak-ng TTS, WAV output paced to real time, so nothing needs a
speaker); the test process connects to it with explicit endpoints and multicast off. Each test uses
its own keys so the cooldown of one can not leak into another.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
import wave
from pathlib import Path

import pytest

from schemas.messages import ServiceHealth, SpeechEvent, SpeechRequest
from wayguide.bus import BusConfig, ZenohBus
from wayguide.node import header

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
TERMINAL = ("finished", "interrupted", "expired", "suppressed", "dropped")
LONG = ("You have walked twenty metres along the pavement. Keep going straight ahead, "
        "the next crossing is in about forty metres, past the bus stop on the right.")
MAX_PENDING = 8


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Client:
    """The test's side of the bus: publishes requests, collects voice events and health."""

    def __init__(self, endpoint: str) -> None:
        self.bus = ZenohBus(BusConfig(connect=[endpoint]))
        self.events: list[tuple[float, SpeechEvent]] = []
        self.health: list[ServiceHealth] = []
        self.alive: list[tuple[str, bool]] = []
        self.lock = threading.Lock()
        self.bus.subscribe("voice/event", self._on_event)
        self.bus.subscribe("voice/health", lambda k, m: self.health.append(m))
        self.bus.watch_alive(lambda s, a: self.alive.append((s, a)))

    def _on_event(self, _k, msg: SpeechEvent) -> None:
        with self.lock:
            self.events.append((time.monotonic(), msg))

    def request(self, rid, text, priority="normal", key=None, ttl=5.0, magnitude=None, stamp_ns=None):
        msg = SpeechRequest(header(0, "test", stamp_ns), rid, text, priority, "test", key or rid, ttl,
                            None, magnitude, "test")
        self.bus.publish("voice/request", msg)

    def of(self, rid: str) -> list[SpeechEvent]:
        with self.lock:
            return [m for _, m in self.events if m.request_id == rid]

    def wait(self, pred, timeout_s=8.0) -> SpeechEvent:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self.lock:
                for _, m in self.events:
                    if pred(m):
                        return m
            time.sleep(0.01)
        with self.lock:
            tail = [(m.request_id, m.event, m.text[:30]) for _, m in self.events[-15:]]
        raise AssertionError(f"no matching voice event within {timeout_s} s; last events: {tail}")

    def wait_event(self, rid: str, event: str, timeout_s=8.0) -> SpeechEvent:
        return self.wait(lambda m: m.request_id == rid and m.event == event, timeout_s)


STAND_IN = textwrap.dedent("""
    # A stand-in for the obstacles service: liveliness token + heartbeat, nothing else.
    import sys, time
    from wayguide.bus import BusConfig, ZenohBus
    from wayguide.node import Heartbeat
    bus = ZenohBus(BusConfig(connect=[sys.argv[1]]))
    bus.declare_alive("obstacles")
    Heartbeat(bus, "obstacles").start()
    print("up", flush=True)
    while True:
        time.sleep(1)
""")


@pytest.fixture(scope="module")
def voice(tmp_path_factory):
    if shutil.which("espeak-ng") is None:
        pytest.fail("espeak-ng is a system dependency of voice: run scripts/system-deps.sh")
    out = tmp_path_factory.mktemp("voice")
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "services.voice", "--listen", endpoint, "--no-multicast",
           "--backend", "espeak", "--output", "wav", "--output-dir", str(out),
           "--watched", "obstacles", "--heartbeat-timeout-s", "1.0", "--startup-grace-s", "120",
           "--cooldown-s", "3", "--max-pending", str(MAX_PENDING), "--no-earcons"]
    env = dict(os.environ, WAYGUIDE_LOG_LEVEL="WARNING")
    proc = subprocess.Popen(cmd, cwd=REPO, env=env)
    client = None
    try:
        deadline = time.monotonic() + 20
        while client is None and time.monotonic() < deadline:
            if proc.poll() is not None:
                pytest.fail(f"voice exited with {proc.returncode}")
            try:
                client = Client(endpoint)
            except Exception:  # the listener is not bound yet
                time.sleep(0.2)
        assert client is not None, "could not connect to the voice process"
        end = time.monotonic() + 20
        while not client.health and time.monotonic() < end:
            time.sleep(0.05)
        assert client.health, "no voice/health heartbeat"
        yield client, endpoint, out, proc
    finally:
        if client is not None:
            client.bus.close()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_voice_is_alive_and_beats(voice):
    client, *_ = voice
    deadline = time.monotonic() + 5
    while ("voice", True) not in client.alive and time.monotonic() < deadline:
        time.sleep(0.05)
    assert ("voice", True) in client.alive
    assert client.health[-1].service == "voice"


def test_urgent_preempts_normal(voice):
    client, _, out, _ = voice
    client.request("pre-n", LONG, "normal", key="pre:walk")
    client.wait_event("pre-n", "started")
    time.sleep(0.4)  # well inside the ~9 s sentence
    client.request("pre-u", "Stop. Step down ahead, one metre.", "urgent", key="pre:drop")
    cut = client.wait_event("pre-n", "interrupted")
    assert "pre-u" in cut.reason
    assert cut.duration_s < 3.0  # cut off, not played out
    st = client.wait_event("pre-u", "started")
    assert st.latency_ms is not None and 0 <= st.latency_ms < 1000  # sanity; the target is in bench/voice.py
    fin = client.wait_event("pre-u", "finished")
    with wave.open(fin.audio_path) as w:  # what "was played" is a real file of speech
        assert abs(w.getnframes() / w.getframerate() - fin.duration_s) < 0.01
    kinds = [m.event for m in client.of("pre-n")]
    assert kinds == ["started", "interrupted"]  # and never resumed


def test_cooldown_suppresses_repeat_unless_situation_changed(voice):
    client, *_ = voice
    client.request("cd-1", "Obstacle ahead, three metres.", "high", key="cd:obstacle", magnitude=3.0)
    client.wait_event("cd-1", "finished")
    client.request("cd-2", "Obstacle ahead, two and a half metres.", "high", key="cd:obstacle", magnitude=2.5)
    sup = client.wait(lambda m: m.request_id == "cd-2")
    assert sup.event == "suppressed" and "cooldown" in sup.reason
    client.request("cd-3", "Stop. Obstacle ahead, one metre.", "high", key="cd:obstacle", magnitude=1.0)
    assert client.wait(lambda m: m.request_id == "cd-3").event == "started"  # distance halved: said
    client.wait_event("cd-3", "finished")


def test_expired_requests_are_dropped(voice):
    client, *_ = voice
    stale_ns = time.time_ns() - 5 * 10**9
    client.request("ex-stale", "Old news.", "normal", key="ex:stale", ttl=1.0, stamp_ns=stale_ns)
    assert client.wait(lambda m: m.request_id == "ex-stale").event == "expired"
    # queued behind a long sentence with a short ttl: expires waiting
    client.request("ex-long", LONG, "high", key="ex:long")
    client.wait_event("ex-long", "started")
    client.request("ex-short", "Walked ten metres.", "low", key="ex:short", ttl=0.5)
    ev = client.wait(lambda m: m.request_id == "ex-short" and m.event in TERMINAL, timeout_s=5)
    assert ev.event == "expired" and "ran out" in ev.reason
    assert client.of("ex-long")[-1].event == "started"  # said while the long one still plays
    client.request("ex-cut", "Stop.", "urgent", key="ex:cut")  # end the long one
    client.wait_event("ex-cut", "finished")


def _settled_counter(client, name: str, timeout_s: float = 10.0) -> int:
    """A health counter once two heartbeats in a row agree on it (the last heartbeat alone may
    predate a request the test before sent)."""
    seen, last = len(client.health), None
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if len(client.health) > seen:
            seen = len(client.health)
            value = client.health[-1].counters.get(name, 0)
            if value == last:
                return value
            last = value
        time.sleep(0.05)
    raise AssertionError(f"health counter {name} did not settle in {timeout_s} s")


def test_flood_of_1000_requests_builds_no_backlog(voice):
    client, *_ = voice
    n = 1000
    base = _settled_counter(client, "sched_submitted")
    for i in range(n):
        client.request(f"fl-{i}", f"Flood message number {i}.", "normal", key=f"fl:{i}", ttl=2.0)
    # every request the voice process received gets exactly one terminal event
    end = time.monotonic() + 20
    while time.monotonic() < end:
        received = client.health[-1].counters.get("sched_submitted", 0) - base
        done = {m.request_id for _, m in list(client.events) if m.request_id.startswith("fl-") and m.event in TERMINAL}
        if received >= n and len(done) >= received:
            break
        time.sleep(0.2)
    received = client.health[-1].counters.get("sched_submitted", 0) - base
    # Zenoh may drop a few puts under congestion on a loaded machine; what arrived must all be accounted for.
    assert received >= 0.9 * n, f"voice received only {received} of {n} flood requests"
    terminal: dict[str, list[str]] = {}
    for _, m in list(client.events):
        if m.request_id.startswith("fl-") and m.event in TERMINAL:
            terminal.setdefault(m.request_id, []).append(m.event)
    assert len(terminal) == received and all(len(v) == 1 for v in terminal.values())
    spoken = [r for r, v in terminal.items() if v[0] in ("finished", "interrupted")]
    assert len(spoken) <= MAX_PENDING + 1  # the rest was dropped or expired, not queued for minutes
    assert max(h.counters.get("pending", 0) for h in client.health[-10:]) <= MAX_PENDING
    # after the flood the voice answers at once: nothing old in front of a new urgent message
    client.request("fl-after", "Stop. Obstacle ahead, one metre.", "urgent", key="fl:after")
    st = client.wait_event("fl-after", "started", timeout_s=5)
    assert st.latency_ms < 1000


def _stand_in(endpoint: str) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", STAND_IN, endpoint], cwd=REPO, stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "up"
    return p


def _watchdog_events(client, text_part: str) -> list[SpeechEvent]:
    with client.lock:
        return [m for _, m in client.events if m.category == "watchdog" and m.event == "started" and text_part in m.text]


def test_liveliness_loss_and_return_are_said_once_each(voice):
    client, endpoint, _, _ = voice
    obstacles = _stand_in(endpoint)
    try:
        time.sleep(1.0)  # up (silently: the first up is not news)
        assert not _watchdog_events(client, "obstacle detection")
        obstacles.kill()  # crash: the liveliness token goes
        obstacles.wait()
        ev = client.wait(lambda m: m.category == "watchdog" and m.event == "started" and "stopped" in m.text)
        assert ev.text == "Warning: obstacle detection stopped." and ev.priority == "urgent"
        time.sleep(1.0)
        assert len(_watchdog_events(client, "stopped")) == 1  # said once, not repeated
        obstacles = _stand_in(endpoint)
        back = client.wait(lambda m: m.category == "watchdog" and m.event == "started" and "back" in m.text)
        assert back.text == "Obstacle detection is back."
        # frozen (SIGSTOP): the token stays until the 10 s lease, the heartbeat timeout (1 s) catches it
        obstacles.send_signal(signal.SIGSTOP)
        t0 = time.monotonic()
        client.wait(lambda m: m.category == "watchdog" and m.event == "started" and "stopped" in m.text
                    and m.request_id != ev.request_id, timeout_s=6)
        assert time.monotonic() - t0 < 6
        obstacles.send_signal(signal.SIGCONT)
        client.wait(lambda m: m.category == "watchdog" and m.event == "started" and "back" in m.text
                    and m.request_id != back.request_id, timeout_s=6)
    finally:
        obstacles.send_signal(signal.SIGCONT)
        obstacles.kill()
        obstacles.wait()
