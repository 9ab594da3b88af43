"""The voice node over FakeBus, silent TTS and a real-time null sink (no espeak, no speaker)."""

import threading
import time

import pytest

from schemas.messages import CrossingState, Hazard, Obstacles, ServiceHealth, SpeechRequest
from services.voice.backends import AudioSink, NullSink, OutStream, SilentBackend
from services.voice.config import VoiceConfig
from services.voice.node import VoiceNode
from wayguide.bus import FakeBus, FakeNetwork
from wayguide.node import StopFlag, header, run_forever


#: The watchdog's heartbeat timeout here: 15 of the test's 0.1 s heartbeats, so a loaded machine's
#: stall of a thread is not a frozen service (the frozen case stops the beats for good).
HEARTBEAT_TIMEOUT_S = 1.5


class Harness:
    def __init__(self, **cfg):
        self.net = FakeNetwork()
        self.bus = FakeBus("wg0", self.net)
        self.peer = FakeBus("wg0", self.net)
        self.events = []
        self._lock = threading.Lock()
        self.peer.subscribe("voice/event", self._on_event)
        base = dict(watched=[], cooldown_s=5.0, heartbeat_timeout_s=HEARTBEAT_TIMEOUT_S, startup_grace_s=30.0)
        base.update(cfg)
        self.cfg = VoiceConfig(**base)
        self.stop = StopFlag()
        self.node = VoiceNode(self.bus, self.cfg, SilentBackend(rate_wpm=175), NullSink(True), self.stop).start()
        self.ticker = threading.Thread(target=run_forever, args=(self.stop, self.node.tick, 0.02), daemon=True)
        self.ticker.start()

    def _on_event(self, _k, msg):
        with self._lock:
            self.events.append(msg)

    def request(self, rid, text, priority="normal", key=None, ttl=5.0, magnitude=None, stamp_ns=None):
        self.peer.publish("voice/request", SpeechRequest(header(0, "test", stamp_ns), rid, text, priority, "test",
                                                         key or rid, ttl, None, magnitude, "test"))

    def wait(self, pred, timeout=10.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                found = [e for e in self.events if pred(e)]
            if found:
                return found[0]
            time.sleep(0.005)
        with self._lock:
            raise AssertionError(f"no such event; got {[(e.request_id, e.event, e.text) for e in self.events]}")

    def close(self):
        self.node.close()
        self.stop.set()


class _QuietStream(OutStream):
    def _emit(self, frames):
        pass


class _FailingStream(OutStream):
    error: Exception

    def _emit(self, frames):
        raise self.error


class FirstFailsSink(AudioSink):
    """A sink whose first stream of ``label`` raises ``error`` on every write; every other stream
    takes the audio. ``streams``: the streams opened, by label, in order."""

    name = "flaky"

    def __init__(self, label: str, error: Exception):
        self.label, self.error = label, error
        self.streams: dict[str, list] = {}

    def open(self, sample_rate, channels=1, label="speech"):
        kind = "earcons" if label == "earcons" else "speech"
        opened = self.streams.setdefault(kind, [])
        failing = kind == self.label and not opened
        s = (_FailingStream if failing else _QuietStream)(sample_rate, channels, label, realtime=False)
        if failing:
            s.error = self.error
        opened.append(s)
        return s


@pytest.fixture
def h():
    harness = Harness()
    yield harness
    harness.close()


LONG = "You have walked twenty metres. Keep going straight ahead along the wall for a while longer."


def test_urgent_cuts_off_normal(h):
    h.request("n1", LONG, "normal")
    h.wait(lambda e: e.request_id == "n1" and e.event == "started")
    h.request("u1", "Stop. Step down ahead, one metre.", "urgent", key="drop")
    cut = h.wait(lambda e: e.request_id == "n1" and e.event == "interrupted")
    assert "u1" in cut.reason and cut.latency_ms is not None
    st = h.wait(lambda e: e.request_id == "u1" and e.event == "started")
    assert st.latency_ms is not None and st.latency_ms >= 0
    fin = h.wait(lambda e: e.request_id == "u1" and e.event == "finished")
    assert fin.duration_s > 0.5


def test_cooldown_and_expiry_events(h):
    h.request("a1", "Obstacle ahead, three metres.", key="obs", magnitude=3.0)
    h.wait(lambda e: e.request_id == "a1" and e.event == "finished")
    h.request("a2", "Obstacle ahead, two and a half metres.", key="obs", magnitude=2.5)
    sup = h.wait(lambda e: e.request_id == "a2")
    assert sup.event == "suppressed"
    h.request("a3", "Obstacle ahead, one metre.", key="obs", magnitude=1.0)
    assert h.wait(lambda e: e.request_id == "a3").event == "started"
    old_ns = time.time_ns() - 10 * 10**9
    h.request("old", "Old news.", key="old", ttl=1.0, stamp_ns=old_ns)
    assert h.wait(lambda e: e.request_id == "old").event == "expired"


def test_malformed_request_is_dropped_and_service_keeps_going(h):
    h.peer.put_raw(h.peer.key("voice/request"), b"\x00not msgpack")
    h.request("ok", "Still here.")
    assert h.wait(lambda e: e.request_id == "ok").event == "started"
    assert h.bus.stats.totals()["decode_errors"] == 1


def test_watchdog_says_stopped_and_back():
    h = Harness(watched=["obstacles"])
    try:
        token = h.peer.declare_alive("obstacles")
        beat = {"on": True}

        def heartbeat():
            seq = 0
            while not h.stop.is_set():
                if beat["on"]:
                    h.peer.publish("obstacles/health", ServiceHealth(header(seq, "obstacles"), "obstacles", "ok", "", {}, 0.1))
                seq += 1
                time.sleep(0.1)

        threading.Thread(target=heartbeat, daemon=True).start()
        time.sleep(0.3)
        token.undeclare()
        st = h.wait(lambda e: e.category == "watchdog" and e.event == "started")
        assert st.text == "Warning: obstacle detection stopped." and st.priority == "urgent"
        token = h.peer.declare_alive("obstacles")
        back = h.wait(lambda e: e.category == "watchdog" and e.event == "started" and "back" in e.text)
        assert back.text == "Obstacle detection is back."
        # frozen: token stays, heartbeat stops
        beat["on"] = False
        h.wait(lambda e: e.category == "watchdog" and e.event == "started" and e.request_id != st.request_id
               and "stopped" in e.text, timeout=10.0)
        stopped = [e for e in h.events if e.category == "watchdog" and e.event == "started" and "stopped" in e.text]
        assert len(stopped) == 2  # once per loss, not repeated
    finally:
        h.close()


def _obstacles(distance_m, bearing, status="ok"):
    hz = [Hazard("ahead", "obstacle", distance_m, bearing, 1.0, 0.9)] if distance_m is not None else []
    return Obstacles(header(0, "camera"), hz, status, status == "ok", 1.2, 0.0, 0.0, 0.8)


def test_hazard_tone_and_degraded_sensing(h):
    stop = threading.Event()

    def feed():
        while not stop.is_set():
            h.peer.publish("obstacles/hazards", _obstacles(1.2, -30.0))
            time.sleep(0.03)

    t = threading.Thread(target=feed, daemon=True)
    t.start()
    ev = h.wait(lambda e: e.event == "earcon" and e.text.startswith("hazard tone"))
    assert "1.2 m" in ev.text and "bearing -30" in ev.reason
    stop.set()
    t.join()
    h.wait(lambda e: e.event == "earcon" and e.text == "hazard tone off")
    for _ in range(40):  # 1.2 s of "floor not in view"
        h.peer.publish("obstacles/hazards", _obstacles(None, 0.0, "floor_not_in_view"))
        time.sleep(0.03)
    ev = h.wait(lambda e: e.category == "degraded" and e.event == "started")
    assert ev.text == "Warning: obstacle detection: cannot see the floor."
    assert ev.priority == "normal"  # where the user looks, not a fault: after the crossing decisions


def test_crossing_unknown_earcon(h):
    state = CrossingState(header(0, "crossroad"), "UNKNOWN", "vehicles beyond reliable range", True, "left",
                          9.4, 8.5, 130.0, 35.0)
    h.peer.publish("crossroad/state", state)
    ev = h.wait(lambda e: e.event == "earcon" and e.text == "cannot judge tone")
    assert "UNKNOWN" in ev.reason


def test_node_earcon_track_has_intended_rate_and_pan(tmp_path):
    """Listen to what the node wrote: a hazard 1 m ahead-right beeps at the 1 m rate, panned right."""
    import glob
    import wave

    import numpy as np

    from services.voice import earcons as E
    from services.voice.backends import WavSink

    net = FakeNetwork()
    bus, peer = FakeBus("wg0", net), FakeBus("wg0", net)
    stop = StopFlag()
    node = VoiceNode(bus, VoiceConfig(watched=[]), SilentBackend(), WavSink(tmp_path), stop).start()
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.6:
            peer.publish("obstacles/hazards", _obstacles(1.0, 45.0))
            time.sleep(0.03)
        time.sleep(0.8)  # stale -> the tone stops and the file is closed
    finally:
        node.close()
    files = glob.glob(str(tmp_path / "*earcons.wav"))
    assert len(files) == 1
    with wave.open(files[0]) as w:
        x = np.frombuffer(w.readframes(w.getnframes()), dtype="<i2").reshape(-1, w.getnchannels())
        sr = w.getframerate()
    a = E.analyse(x[: int(1.4 * sr)], sr)
    assert a.mean_period_s == pytest.approx(E.beep_period_s(1.0), rel=0.05)
    assert a.pan > 0.5


def test_espeak_trailing_silence_is_not_played(tmp_path):
    """espeak-ng ends every utterance with ~300 ms of silence; the next message must not wait for it."""
    import shutil
    import wave

    import numpy as np

    from services.voice.backends import EspeakBackend, WavSink

    if shutil.which("espeak-ng") is None:
        pytest.skip("espeak-ng not installed (scripts/system-deps.sh)")
    text = "Wait. Car from the left."
    raw, sr = EspeakBackend().synthesize(text)
    net = FakeNetwork()
    bus, peer = FakeBus("wg0", net), FakeBus("wg0", net)
    got = []
    peer.subscribe("voice/event", lambda k, m: got.append(m))
    stop = StopFlag()
    node = VoiceNode(bus, VoiceConfig(watched=[], earcons=False), EspeakBackend(), WavSink(tmp_path), stop).start()
    try:
        peer.publish("voice/request", SpeechRequest(header(0, "t"), "w", text, "high", "test", "w", 5.0))
        end = time.monotonic() + 5
        while not any(e.event == "finished" for e in got) and time.monotonic() < end:
            time.sleep(0.01)
    finally:
        node.close()
    fin = [e for e in got if e.event == "finished"][0]
    assert fin.duration_s < len(raw) / sr - 0.2
    with wave.open(fin.audio_path) as w:
        played = np.frombuffer(w.readframes(w.getnframes()), dtype="<i2")
    assert np.abs(played[-2048:]).max() > 200  # ends on speech, not on a pause


def test_earcon_output_that_fails_is_opened_again():
    """aplay dying (or the device going away) mid-tone must not silence the earcons for good: the
    broken stream is dropped, a new one opened, and meanwhile the service says it is degraded."""
    from services.voice.node import EARCON_FAILED
    from wayguide.errors import DeviceError

    net = FakeNetwork()
    bus, peer = FakeBus("wg0", net), FakeBus("wg0", net)
    sink = FirstFailsSink("earcons", DeviceError("aplay exited (1) while playing"))
    node = VoiceNode(bus, VoiceConfig(watched=[]), SilentBackend(), sink, StopFlag()).start()
    details = set()
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.5:
            peer.publish("obstacles/hazards", _obstacles(1.0, 0.0))
            details.add(node.heartbeat.detail)
            time.sleep(0.01)
    finally:
        node.close()
    earcon_streams = sink.streams["earcons"]
    assert len(earcon_streams) == 2 and earcon_streams[1].frames_written > 0
    assert node.counters["earcon_errors"] == 1, node.counters
    assert node.counters["loop_errors"] == 0, node.counters
    assert any(d.startswith(EARCON_FAILED) for d in details), details
    assert not node.heartbeat.detail.startswith(EARCON_FAILED)  # it works again


def test_an_output_error_of_any_kind_is_a_dropped_utterance():
    """A sink failing with its own exception (PortAudioError, OSError of a full disk), not a
    DeviceError: the utterance is reported dropped (its source asks again), the scheduler lets
    go of it (the same message again is not suppressed as 'playing now'), the heartbeat says so."""
    net = FakeNetwork()
    bus, peer = FakeBus("wg0", net), FakeBus("wg0", net)
    events = []
    peer.subscribe("voice/event", lambda _k, m: events.append(m))
    stop = StopFlag()
    node = VoiceNode(bus, VoiceConfig(watched=[], cooldown_s=0.1), SilentBackend(rate_wpm=175),
                     FirstFailsSink("speech", RuntimeError("PortAudio: device unavailable")),
                     stop).start()
    ticker = threading.Thread(target=run_forever, args=(stop, node.tick, 0.02), daemon=True)
    ticker.start()

    def wait(pred, timeout=10.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            found = [e for e in list(events) if pred(e)]
            if found:
                return found[0]
            time.sleep(0.01)
        raise AssertionError([(e.request_id, e.event, e.reason) for e in events])

    def say(rid):
        peer.publish("voice/request", SpeechRequest(header(0, "test"), rid, "Wait. Car from the right.", "high",
                                                     "test", "crossroad:decision", 5.0, None, None, "test"))

    try:
        say("r1")
        ev = wait(lambda e: e.request_id == "r1" and e.event == "dropped")
        assert "PortAudio" in ev.reason
        assert node.heartbeat.state == "degraded"
        time.sleep(0.3)
        say("r2")
        wait(lambda e: e.request_id == "r2" and e.event == "started")
    finally:
        node.close()
        stop.set()


# -- head height not in view (obstacles' head_in_view False: looking down steeply) -----------------

HEAD_PHRASE = "Head height not checked. Raise your head."


def _looking(down: bool):
    return Obstacles(header(0, "camera"), [], "ok", True, 1.6, 45.0 if down else 10.0, 0.0, 0.9, 3.0,
                     "head height not in view" if down else "", not down)


def _feed(h, down: bool, seconds: float, period_s: float = 0.03) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        h.peer.publish("obstacles/hazards", _looking(down))
        time.sleep(period_s)


def _head_events(h, event=None):
    with h._lock:
        return [e for e in h.events if e.text == HEAD_PHRASE and (event is None or e.event == event)]


def test_head_not_in_view_is_said_once_after_it_held():
    """Looking down steeply for longer than head_not_in_view_after_s (1.5 s): said once, at normal
    priority, as voice's own "degraded" speech with its events; not before the debounce."""
    h = Harness()
    try:
        assert h.cfg.head_not_in_view_after_s == 1.5
        _feed(h, False, 0.3)
        t0 = time.time_ns()
        _feed(h, True, 1.2)
        assert _head_events(h) == []  # 1.2 s of looking down: not yet
        _feed(h, True, 1.3)  # 2.5 s in all
        ev = h.wait(lambda e: e.text == HEAD_PHRASE and e.event == "started")
        assert ev.priority == "normal" and ev.category == "degraded"
        assert ev.header.stamp_ns - t0 >= 1.5e9
        h.wait(lambda e: e.text == HEAD_PHRASE and e.event == "finished")
        _feed(h, True, 1.0)  # still looking down: nothing more
        assert len(_head_events(h, "started")) == 1
    finally:
        h.close()


def test_a_glance_down_is_not_said():
    """One frame (and a second's glance) of head height out of view is no news."""
    h = Harness()
    try:
        _feed(h, False, 0.2)
        h.peer.publish("obstacles/hazards", _looking(True))
        _feed(h, False, 1.0)
        _feed(h, True, 1.0)
        _feed(h, False, 1.5)
        assert _head_events(h) == []
    finally:
        h.close()


def test_head_not_in_view_is_not_repeated_within_the_cooldown():
    """Looking down again soon after it was said (the scheduler's cooldown, 8 s here: the phrase
    itself plays ~2.4 s): the repeat is suppressed (an event says so); after the cooldown it is
    said again."""
    cooldown_s = 8.0
    h = Harness(cooldown_s=cooldown_s)
    try:
        _feed(h, True, 1.8)
        h.wait(lambda e: e.text == HEAD_PHRASE and e.event == "finished")
        said = _head_events(h, "started")[0].header.stamp_ns
        _feed(h, False, 1.2)  # head up for longer than HEAD_IN_VIEW_AGAIN_S: the episode ended
        _feed(h, True, 1.8)
        ev = h.wait(lambda e: e.text == HEAD_PHRASE and e.event == "suppressed")
        assert "cooldown" in ev.reason
        assert len(_head_events(h, "started")) == 1
        # past the cooldown since it was said: a new episode is said again
        while time.time_ns() - said < (cooldown_s + 0.2) * 1e9:
            _feed(h, False, 0.1)
        _feed(h, True, 1.8)
        h.wait(lambda e: e.text == HEAD_PHRASE and e.event == "started" and e.header.stamp_ns - said > cooldown_s * 1e9)
        assert len(_head_events(h, "started")) == 2
    finally:
        h.close()


def test_head_in_view_unknown_is_not_said():
    """head_in_view None (no floor plane, no depth: not judged) says nothing about head height;
    the status path speaks for those."""
    h = Harness()
    try:
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            h.peer.publish("obstacles/hazards", Obstacles(header(0, "camera"), [], "ok", True, 1.6, 10.0, 0.0, 0.9))
            time.sleep(0.03)
        assert _head_events(h) == []
    finally:
        h.close()


def test_a_moment_in_view_or_not_judged_does_not_restart_the_episode():
    """Head bob puts one frame back in view, a frame without depth is not judged (None): neither
    restarts the debounce nor ends the episode (said once, not again on the next time down)."""
    h = Harness(head_not_in_view_repeat_s=60.0)
    try:
        _feed(h, True, 1.0)
        for _ in range(5):  # not judged
            h.peer.publish("obstacles/hazards", Obstacles(header(0, "camera"), [], "ok", True, 1.6, 45.0, 0.0, 0.9))
            time.sleep(0.03)
        _feed(h, True, 0.7)  # 1.85 s down in all: said
        h.wait(lambda e: e.text == HEAD_PHRASE and e.event == "started", timeout=2.0)
        _feed(h, False, 0.3)  # a bob up, shorter than HEAD_IN_VIEW_AGAIN_S
        _feed(h, True, 2.0)
        assert len(_head_events(h, "started")) == 1 and _head_events(h, "suppressed") == []
    finally:
        h.close()


def test_head_kept_down_is_said_again():
    """Looking down on and on: said again every head_not_in_view_repeat_s (3 s here), so a
    warning that expired behind other speech or was cut off is not the last word."""
    h = Harness(head_not_in_view_repeat_s=3.0, cooldown_s=1.0)
    try:
        _feed(h, True, 1.8)
        first = h.wait(lambda e: e.text == HEAD_PHRASE and e.event == "started").header.stamp_ns
        _feed(h, True, 4.0)
        again = [e for e in _head_events(h, "started") if e.header.stamp_ns - first >= 3.0e9]
        assert len(again) == 1
    finally:
        h.close()


def test_a_stale_head_view_is_not_said():
    """Obstacles stops right after a frame looking down: no "raise your head" on a view nobody
    judges any more (the watchdog speaks of a stopped service)."""
    h = Harness()
    try:
        _feed(h, True, 0.5)
        time.sleep(2.5)
        assert _head_events(h) == []
    finally:
        h.close()
