"""Damaged recordings and failing writes end with exit 1 and one error line, never quietly.

capture and record run as in production (``main``) on a FakeBus; signals are replaced by setting
the stop flag, files are small (tiny chunks) so each test takes about a second.
"""

import builtins
import io
import threading
import time

import numpy as np
import pytest

import services.capture.recording as recording
import wayguide.bus as wbus
from schemas.messages import ColorImage, Header
from services.capture.recording import RecordingWriter, read_metadata, read_recording
from wayguide.bus import FakeBus, FakeNetwork
from wayguide.errors import RecordingError
from wayguide.node import StopFlag

#: Small chunks: a few frames each, so half a file holds some whole chunks and a cut one.
SMALL_CHUNK_BYTES = 2000
#: Frames of the test recordings, and their size (noise: LZ4 cannot shrink them into one chunk).
N_FRAMES = 40
W, H = 16, 12
#: How long a test waits for what a heartbeat (every 0.5 s) or a recorder should show.
WAIT_S = 5.0
KEY = "wayguide/wg0/camera/front/color"


def color(seq, rng):
    return ColorImage(Header(seq, 1_000 + seq, "front_color_optical"), W, H, "bgr8",
                      rng.integers(0, 256, W * H * 3, np.uint8).tobytes())


def write_frames(path, n=N_FRAMES):
    rng = np.random.default_rng(0)
    with RecordingWriter(path, {"device": "wg0"}) as w:
        for i in range(n):
            w.write(KEY, color(i, rng).encode(), 1_000_000 * i)
    return path


@pytest.fixture
def small_chunks(monkeypatch):
    monkeypatch.setattr(recording, "CHUNK_SIZE_BYTES", SMALL_CHUNK_BYTES)


@pytest.fixture
def fake_world(monkeypatch):
    """The real bus replaced by a FakeBus on one network; StopFlag.install only records the flag."""
    net = FakeNetwork()
    monkeypatch.setattr(wbus, "ZenohBus", lambda cfg: FakeBus(cfg.device, net))
    flags: list[StopFlag] = []
    monkeypatch.setattr(StopFlag, "install", lambda self: flags.append(self))
    monkeypatch.delenv("WAYGUIDE_CONFIG", raising=False)
    return net, flags


def wait_until(cond, timeout=WAIT_S):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return False


def run_capture_held(fake_world, path):
    """capture --source replay --hold on ``path``; stopped once a beat after the end was seen.
    Returns (exit code, the (state, detail) of every heartbeat)."""
    from services.capture.node import main

    net, flags = fake_world
    states = []
    FakeBus("wg0", net).subscribe("capture/health", lambda _k, m: states.append((m.state, m.detail)))

    def stop_when_held():
        wait_until(lambda: any(s == "error" or "end of stream" in d for s, d in states))
        wait_until(lambda: bool(flags))
        flags[0].set()

    threading.Thread(target=stop_when_held, daemon=True).start()
    rc = main(["--source", "replay", "--file", str(path), "--hold", "--speed", "0"])
    return rc, states


# -- capture --source replay ------------------------------------------------------------------


def test_capture_held_on_an_unreadable_recording_says_error_and_exits_1(fake_world, tmp_path, capsys):
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"\x89MCAP0\r\n" + b"garbage" * 100)
    rc, states = run_capture_held(fake_world, garbage)
    assert rc == 1
    held = [s for s, _ in states if s != "stopping"]
    assert held[-1] == "error", f"while held the heartbeat must say error (the healthcheck fails): {states}"
    assert ("degraded", "end of stream") not in states
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("wayguide: error: capture: recording") and "garbage.mcap" in err[-1]


def test_capture_held_on_a_truncated_recording_keeps_the_note_and_exits_1(fake_world, small_chunks, tmp_path,
                                                                         capsys):
    full = write_frames(tmp_path / "full.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    assert 0 < sum(1 for _ in read_recording(cut)) < N_FRAMES
    rc, states = run_capture_held(fake_world, cut)
    assert rc == 1
    assert ("error", "end of stream; recording truncated or damaged") in states, states
    assert ("degraded", "end of stream") not in states
    assert "is truncated or damaged after" in capsys.readouterr().err.strip().splitlines()[-1]


def test_capture_on_a_whole_recording_ends_degraded_and_exits_0(fake_world, small_chunks, tmp_path):
    rc, states = run_capture_held(fake_world, write_frames(tmp_path / "full.mcap"))
    assert rc == 0
    assert ("degraded", "end of stream") in states and not any(s == "error" for s, _ in states)


# -- wayguide replay --------------------------------------------------------------------------


def test_wayguide_replay_of_a_truncated_recording_exits_1_with_one_line(fake_world, small_chunks, tmp_path,
                                                                       capsys):
    full = write_frames(tmp_path / "full.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    readable = sum(1 for _ in read_recording(cut))
    capsys.readouterr()
    assert recording.main_replay([str(cut), "--speed", "0", "--wait-s", "0"]) == 1
    out = capsys.readouterr()
    assert "replayed" not in out.out
    assert out.err.strip().splitlines()[-1] == (
        f"wayguide: error: replay: {cut} is truncated or damaged; replayed the {readable} messages before the damage")
    assert recording.main_replay([str(full), "--speed", "0", "--wait-s", "0"]) == 0


# -- a write that fails (disk full) -----------------------------------------------------------


class FlakyFile(io.BufferedWriter):
    """A file whose writes fail with ENOSPC while ``failing`` is set."""

    failing = False

    def write(self, b):
        if FlakyFile.failing:
            raise OSError(28, "No space left on device")
        return super().write(b)


@pytest.fixture
def flaky_open(monkeypatch):
    FlakyFile.failing = False
    def flaky(path, mode="r", *args, **kw):  # only what the writer opens; reading back is real
        return FlakyFile(io.FileIO(path, mode)) if mode == "wb" else builtins.open(path, mode, *args, **kw)

    monkeypatch.setattr(recording, "open", flaky, raising=False)
    yield FlakyFile
    FlakyFile.failing = False


def test_a_failed_write_stops_the_writer_and_counts_only_what_reads_back(flaky_open, small_chunks, tmp_path):
    path = tmp_path / "full_disk.mcap"
    rng = np.random.default_rng(1)
    w = RecordingWriter(path, {"device": "wg0"})
    for i in range(N_FRAMES * 3):
        flaky_open.failing = N_FRAMES <= i < 2 * N_FRAMES  # the disk is full for a while, then has room again
        w.write(KEY, color(i, rng).encode(), 1_000 + i)  # never raises: it runs in a zenoh callback
    flaky_open.failing = False
    assert w.failed and "No space left on device" in w.failed
    with pytest.raises(RecordingError, match="write failed"):
        w.close()
    w.close()  # once is enough: no second error
    errors = []
    seqs = [ColorImage.decode(r.payload).header.seq for r in read_recording(path, on_error=errors.append)]
    assert 0 < w.count <= len(seqs), (w.count, len(seqs))
    assert seqs == list(range(len(seqs))), "what was kept is the start, without a gap"
    assert w.count + w.lost == N_FRAMES * 3


def test_record_stops_and_exits_1_when_the_disk_is_full(fake_world, flaky_open, small_chunks, tmp_path, capsys):
    net, flags = fake_world
    out = tmp_path / "rec.mcap"

    def publish():
        wait_until(lambda: any(n > 0 and k.endswith("/record/alive") for k, n in net.tokens.items()))
        pub, rng = FakeBus("wg0", net), np.random.default_rng(2)
        flaky_open.failing = True
        for i in range(N_FRAMES):
            pub.publish("camera/front/color", color(i, rng))

    threading.Thread(target=publish, daemon=True).start()
    # if record does not stop by itself, stop it: the test then fails instead of hanging
    safety = threading.Timer(WAIT_S, lambda: flags and flags[0].set())
    safety.start()
    try:
        rc = recording.main_record([str(out)])
    finally:
        safety.cancel()
    assert rc == 1
    err = capsys.readouterr()
    assert "recorded" not in err.out
    line = err.err.strip().splitlines()[-1]
    assert line.startswith(f"wayguide: error: recording {out}: write failed") and "No space left" in line


# -- sequence gaps ----------------------------------------------------------------------------


def test_seq_gaps_counts_missing_images_per_key_only():
    gaps = recording.SeqGaps()
    rng = np.random.default_rng(3)
    for seq in [0, 1, 2, 3, 6, 7, 8, 9, 0, 1, 3]:  # 4, 5 missing; the publisher restarted; then 2 missing
        gaps.observe(KEY, color(seq, rng).encode())
    info = "wayguide/wg0/camera/front/info"  # not dropped by the bus, and its numbers repeat: not watched
    gaps.observe(info, color(0, rng).encode())
    gaps.observe(info, color(30, rng).encode())
    assert gaps.by_key == {KEY: 3} and gaps.total == 3


def test_record_counts_sequence_gaps_and_stores_them(fake_world, tmp_path, capsys):
    net, flags = fake_world
    out = tmp_path / "rec.mcap"
    sent = [s for s in range(10) if s not in (4, 5)]

    def publish():
        wait_until(lambda: any(n > 0 and k.endswith("/record/alive") for k, n in net.tokens.items()))
        pub, rng = FakeBus("wg0", net), np.random.default_rng(4)
        for s in sent:
            pub.publish("camera/front/color", color(s, rng))

    threading.Thread(target=publish, daemon=True).start()
    safety = threading.Timer(WAIT_S, lambda: flags and flags[0].set())  # --count should stop it first
    safety.start()
    try:
        assert recording.main_record([str(out), "--count", str(len(sent))]) == 0
    finally:
        safety.cancel()
    printed = capsys.readouterr().out
    assert f"recorded {len(sent)} messages" in printed and "2 missing by sequence number" in printed
    meta = read_metadata(out)
    assert meta["seq_gaps"] == "2" and KEY in meta["seq_gaps_by_key"]
    assert sum(1 for _ in read_recording(out)) == len(sent)


def test_replay_clock_goes_on_over_a_jump_of_the_recorded_clock():
    """A clock step while recording (NTP after boot) put an hour between two messages: the
    replay waited it out, silently. A jump forward (or far back) restarts the pacing."""
    from services.capture.recording import MAX_LOG_GAP_S, ReplayClock

    c = ReplayClock(1.0)
    t = 100.0
    assert c.delay_s(0, t) == 0.0
    assert c.delay_s(50_000_000, t) == pytest.approx(0.05)  # normal pacing
    assert c.delay_s(int(3600e9), t) == pytest.approx(0.0) and c.jumps == 1  # an hour on: at once
    assert c.delay_s(int(3600e9) + 100_000_000, t) == pytest.approx(0.1)  # paced again from there
    assert c.delay_s(int(3590e9), t) == pytest.approx(0.0) and c.jumps == 2  # 10 s back: again
    assert c.delay_s(int((3590 + MAX_LOG_GAP_S - 1) * 1e9), t) == pytest.approx(MAX_LOG_GAP_S - 1)  # a pause
    assert ReplayClock(0.0).delay_s(int(1e12), t) == 0.0


def test_replay_of_a_recording_with_a_clock_step_sends_everything_in_time(tmp_path):
    from services.capture.recording import replay

    path = tmp_path / "jump.mcap"
    w = RecordingWriter(path)
    for i in range(20):
        t_ns = i * 10_000_000 + (int(3600e9) if i >= 10 else 0)
        w.write("wayguide/wg0/sim/truth_raw", b"x" * 8, log_time_ns=t_ns)
    w.close()
    got = []
    stop = threading.Event()
    timer = threading.Timer(3.0, stop.set)
    timer.start()
    t0 = time.monotonic()
    try:
        n = replay(path, lambda k, p: got.append(k), speed=1.0, stop=stop)
    finally:
        timer.cancel()
    assert n == 20 and len(got) == 20 and time.monotonic() - t0 < 3.0
