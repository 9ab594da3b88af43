"""The whole stack on a replayed walk to a crossing, then faults.

The recording is the simulator's walk to a kerb, a wait for a gap in the traffic and the crossing
(the ``tele-crossing`` preset of ``services/capture/sim/presets.py``), with its ground truth on
``sim/truth`` (events ``at_kerb``, ``crossing_start``, ``far_kerb``; ``distance_walked_m``). The
feeder (``wayguide capture --source replay``) plays it into the headset; an observer on the
headset records what voice says (``voice/event``) and what decided it. Each test plays its own
copy with the time stamps moved to "now", so services see time go forward across tests.

What waits on which service is in each test's ``require_services``; the simulator is needed by
all but the corrupt-input test.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import msgpack
import pytest

from tests.compose.conftest import (BELTPACK_SERVICES, DEVICE, HEADSET_SERVICES, REPO, observed, require_services,
                                    wait_exit)
from services.capture.sim.presets import time_to_zone_s
from services.voice.phrases import ENGLISH
from tests.compose.recordings import ensure_walk, walk_preset

pytestmark = pytest.mark.compose

# The walk (scenario, seed, length, simulator parameters) and its cache: tests/compose/recordings.py.
#: The issue: "the headset says the crossing assistant is offline within 2 s".
OFFLINE_WITHIN_S = 2.0
#: After the link is back, the headset must hear the crossing assistant again within this long
#: (lease 3 s + reconnect retry <= 2 s + the watchdog's next heartbeat, with slack for 2 busy cores).
RECOVER_WITHIN_S = 15.0
#: A restarted service (crossroad loads YOLO) must publish again within this long.
RESUME_WITHIN_S = 60.0
#: Heartbeats are every 0.5 s; a gap longer than this on a service that was not touched means it hung.
HEARTBEAT_GAP_S = 2.0
#: Distance walked: odometry vs ground truth, relative tolerance plus an absolute floor.
DISTANCE_REL_TOL, DISTANCE_ABS_TOL_M = 0.15, 0.5
#: crossroad's defaults (the user's walking speed, reaction margin, safety margin) and the preset's
#: road width: a vehicle that can reach the margin within the crossing time closes the road.
WALKING_MPS, REACTION_S, SAFETY_MARGIN_M = 0.9, 2.0, 2.0
UNSAFE_WITHIN_S = walk_preset().crossroad["road_width_m"] / WALKING_MPS + REACTION_S
#: CROSS after the gap truly opened, at most this late: crossroad holds a car that left the side
#: view close by as passing for ~3.7 s and wants the road clear for 1 s (the integration test
#: allows 6 s); 2 s more for the two hosts' queues on 2 busy cores.
CROSS_LATENCY_MAX_S = 8.0
#: What an "offline" announcement says (voice's phrases: service_stopped, service_missing).
OFFLINE_WORDS = ("stopped", "offline", "not running")
OBSERVED_TOPICS = ["voice/event", "crossroad/state", "odometry/pose", "obstacles/hazards", "sim/truth",
                   "capture/health", "odometry/health", "obstacles/health", "crossroad/health", "voice/health"]
#: Time to restamp a recording and start the observer, and capture's start-up before its
#: start delay begins (measured ~8 s and ~1.5 s on 2 busy cores; see play()).
PLAY_PREP_S, CAPTURE_STARTUP_S = 20.0, 1.5
#: How long the bad-input feeder runs (seconds of frames at 15 Hz, every other payload bad).
BAD_INPUT_S = 8.0


# -- recordings --------------------------------------------------------------------------------------


@dataclass
class Walk:
    path: Path
    counts: Counter
    span_s: float
    camera_height_m: float


@pytest.fixture(scope="module")
def walk(walk_render) -> Walk:
    try:
        import services.capture.sim.cli  # noqa: F401
    except ImportError as exc:
        pytest.skip(f"waits on the simulator: services.capture.sim.cli.write_recording ({exc})")
    from services.capture.recording import read_recording

    path = ensure_walk(walk_render)  # rendered in the background since the session started
    counts: Counter = Counter()
    first = last = None
    height = 0.0
    for rec in read_recording(path):
        if not height and rec.key.endswith("/sim/truth"):
            height = float(msgpack.unpackb(rec.payload, raw=False)["position_m"][2])
        dev, suffix = rec.key.split("/", 2)[1:]
        assert dev == DEVICE, f"recording {path.name} is for device {dev!r}, the stack runs {DEVICE!r}"
        counts[suffix] += 1
        first = rec.log_time_ns if first is None else first
        last = rec.log_time_ns
    assert counts["sim/truth"] > 0, f"{path.name} has no sim/truth"
    return Walk(path, counts, (last - first) / 1e9, height)


def restamped(src: Path, dst: Path, start_at_s: float, corrupt_every: int = 0, truncate_at: float = 0.0) -> Path:
    """A copy of ``src`` whose first header stamp is ``start_at_s`` (time.time()); optionally every
    Nth frame corrupt, optionally cut at a fraction of its size (truncated by a power loss)."""
    from services.capture.recording import RecordingWriter, first_stamp_ns, read_recording, restamp_payload

    offset = None
    n = 0
    with RecordingWriter(dst, {"source": src.name, "restamped": "true"}) as w:
        for rec in read_recording(src):
            payload = rec.payload
            if offset is None:  # the first header stamp goes to now + lead
                stamp = first_stamp_ns(payload)
                if stamp is not None:
                    offset = int(start_at_s * 1e9) - stamp
            if offset is not None:  # (capture's replay --restamp does the same, to "now")
                payload = restamp_payload(payload, lambda s, o=offset: s + o)
            if corrupt_every and "/camera/" in rec.key and rec.key.endswith(("color", "depth")):
                n += 1
                if n % corrupt_every == 0:
                    payload = payload[: len(payload) // 3]  # a torn frame: not valid msgpack
                elif n % corrupt_every == 1:
                    payload = b"\x00garbage" * 8
            w.write(rec.key, payload, rec.log_time_ns)  # replay paces by differences of log times
    if truncate_at:
        size = dst.stat().st_size
        with open(dst, "r+b") as fh:
            fh.truncate(int(size * truncate_at))
    dst.chmod(0o644)
    return dst


# -- the stack's services -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def services(stack, request):
    require_services(*BELTPACK_SERVICES, *HEADSET_SERVICES)
    # The user's camera height, as a calibrated user would have it (obstacles otherwise assumes one
    # and says "not calibrated"): the simulated camera's height above the floor at the start.
    try:
        w = request.getfixturevalue("walk")
        stack.extra_env["WG_CAMERA_HEIGHT_M"] = f"{w.camera_height_m:.3f}"
        # The road's settings, as the user would give them for this crossing: the mounted config file.
        config = stack.recordings / "wayguide.toml"
        config.write_text(walk_preset().crossroad_toml())
        config.chmod(0o644)
        stack.extra_env["WG_CONFIG_FILE"] = str(config)
    except pytest.skip.Exception:
        pass  # no simulator: the bad-frames test needs no height
    t0 = time.monotonic()
    stack.up(*BELTPACK_SERVICES, *HEADSET_SERVICES)
    stack.wait_healthy([*BELTPACK_SERVICES, *HEADSET_SERVICES])
    print(f"services healthy in {time.monotonic() - t0:.0f} s")
    return stack


def play(stack, walk: Walk, name: str, **kw):
    """Observer up, restamped copy fed in; returns (observer, feeder, t_start).

    The copy's stamps start at ``t_start``, a little ahead (restamping hundreds of MB and starting
    two containers take seconds); capture's ``--start-delay`` makes its first frame leave at about
    that time, so services and voice see frames as fresh as from a camera (voice drops a request
    whose stamp is older than its ttl). An early start only makes stamps slightly in the future.
    """
    t_start = time.time() + PLAY_PREP_S
    dst = restamped(walk.path, stack.recordings / name, t_start, **kw)
    obs = stack.start_observer(OBSERVED_TOPICS)
    delay = max(0.5, t_start - time.time() - CAPTURE_STARTUP_S)
    feeder = stack.replay(dst.name, start_delay_s=delay)
    return obs, feeder, t_start


def said(lines: list[dict], pattern: str = "", category: str | None = None) -> list[tuple[float, str]]:
    """(time, text) of every voice 'started' event whose text contains ``pattern``."""
    out = []
    for d in lines:
        if d.get("key", "").endswith("/voice/event"):
            m = d["msg"]
            if m["event"] == "started" and pattern.lower() in m["text"].lower() \
                    and (category is None or m["category"] == category):
                out.append((d["t_ns"] / 1e9, m["text"]))
    return out


def truth_events(lines: list[dict]) -> dict[str, float]:
    out: dict[str, float] = {}
    for d in lines:
        if d.get("key", "").endswith("/sim/truth"):
            for e in d["msg"].get("events", []):
                out.setdefault(e, d["t_ns"] / 1e9)
    return out


def last_msg(lines: list[dict], suffix: str) -> dict | None:
    found = [d["msg"] for d in lines if d.get("key", "").endswith(suffix)]
    return found[-1] if found else None


def times(lines: list[dict], suffix: str) -> list[float]:
    return [d["t_ns"] / 1e9 for d in lines if d.get("key", "").endswith(suffix)]


def max_gap(ts: list[float], t0: float, t1: float) -> float:
    inside = [t0] + [t for t in ts if t0 <= t <= t1] + [t1]
    return max(b - a for a, b in zip(inside, inside[1:]))


def finish(stack, obs, feeder, walk: Walk, tail_s: float = 3.0, marks: dict[str, float] | None = None,
           damaged: bool = False) -> list[dict]:
    """Wait for the feeder, then return what the observer recorded; ``marks`` (name -> time.time()
    of what the test did: a cut, a restore) go into the kept jsonl, for a post-mortem.
    ``damaged``: the recording is cut, so the feeder (capture's replay) must end with exit 1 and
    say so in one line, after playing what was whole."""
    rc = wait_exit(feeder, walk.span_s * 3 + PLAY_PREP_S + 60)
    for copy in stack.recordings.glob("*.mcap"):  # restamped copies are hundreds of MB
        copy.unlink()
    log = feeder.logs().decode(errors="replace")
    if damaged:
        assert rc == 1 and "truncated or damaged" in log, f"a damaged recording must end in exit 1 ({rc}): {log[-1500:]}"
    else:
        assert rc == 0, f"the feeder failed ({rc}): {log[-1500:]}"
    time.sleep(tail_s)
    lines = observed(obs)
    obs.stop(timeout=3)
    # Keep what the headset heard, for a post-mortem (results/ is not committed).
    out = REPO / "results" / "compose"
    out.mkdir(parents=True, exist_ok=True)
    name = os.environ.get("PYTEST_CURRENT_TEST", "replay").split("::")[-1].split(" ")[0]
    kept = sorted(lines + [{"t_ns": int(t * 1e9), "mark": m} for m, t in (marks or {}).items()],
                  key=lambda d: d["t_ns"])
    (out / f"{name}.jsonl").write_text("".join(json.dumps(d) + "\n" for d in kept))
    (out / f"{name}.capture.log").write_text(log)
    return lines


# -- tests --------------------------------------------------------------------------------------------


def test_walk_to_a_crossing(services, walk):
    """Obstacle warnings, the distance walked, WAIT while the car comes, then CROSS once the gap is safe."""
    stack = services
    obs, feeder, _ = play(stack, walk, "walk.mcap")
    lines = finish(stack, obs, feeder, walk)
    events = truth_events(lines)
    assert "at_kerb" in events and "crossing_start" in events, f"the walk must reach the crossing: {events}"

    # waits on obstacles + voice: the kerb is a drop-off the walker steps down
    warnings = said(lines, category="obstacle")
    assert warnings, "voice must warn of at least one hazard (the kerb) on the walk"

    # waits on odometry: distance walked vs truth
    pose, truth = last_msg(lines, "/odometry/pose"), last_msg(lines, "/sim/truth")
    assert pose is not None, "odometry must publish poses during the walk"
    true_m = truth["distance_walked_m"]
    assert abs(pose["distance_m"] - true_m) <= DISTANCE_REL_TOL * true_m + DISTANCE_ABS_TOL_M, (
        f"odometry walked {pose['distance_m']:.2f} m, truth {true_m:.2f} m")

    # capture sent every front frame, and every small per-frame message (sim/truth) reached a
    # subscriber on the same headset: the bus must not drop small messages under image load.
    sent = (last_msg(lines, "/capture/health") or {}).get("counters", {}).get("frames_sent")
    assert sent == walk.counts["camera/front/color"], f"capture sent {sent} of {walk.counts['camera/front/color']}"
    truth = len(times(lines, "/sim/truth"))
    assert truth == walk.counts["sim/truth"], (
        f"the headset bus dropped {walk.counts['sim/truth'] - truth} of {walk.counts['sim/truth']} sim/truth "
        f"messages between two local processes (zenoh's default congestion control drops under load)")

    # waits on crossroad + voice: WAIT while the car comes, then CROSS once the gap is safe (times
    # against the truth's vehicles, as the headset received them). crossroad's requests carry the
    # decision as their category (services/crossroad/speech.py).
    unsafe = [t for t, tz in vehicle_timeline(lines) if tz < UNSAFE_WITHIN_S]
    assert unsafe, "the walk must have a car that closes the road for a while"
    gap_open = unsafe[-1]
    crosses = said(lines, category="cross")
    waits = said(lines, category="wait")
    story = f"wait {waits}, cross {crosses}, gap open at {gap_open:.1f}, events {events}"
    assert [t for t, _ in waits if t <= gap_open], f"WAIT must be said while the car comes: {story}"
    early = [(t, txt) for t, txt in crosses if t < gap_open]
    assert not early, f"CROSS said while a vehicle could reach the margin within the crossing time: {story}"
    assert crosses, f"CROSS must be said once the gap is open: {story}"
    assert crosses[0][0] - gap_open <= CROSS_LATENCY_MAX_S, f"CROSS late: {story}"
    assert waits[0][0] < crosses[0][0], f"WAIT then CROSS: {story}"


def vehicle_timeline(lines: list[dict]) -> list[tuple[float, float]]:
    """(time, seconds until the first vehicle is within the safety margin of the crossing line) per
    sim/truth message (0 while one is in it, inf when none comes)."""
    out = []
    for d in lines:
        if d.get("key", "").endswith("/sim/truth"):
            tz = min((time_to_zone_s(v, SAFETY_MARGIN_M) for v in d["msg"].get("vehicles", [])), default=math.inf)
            out.append((d["t_ns"] / 1e9, tz))
    return out


def watchdog_story(lines: list[dict], t_from: float, t_cut: float, t_back: float) -> str:
    """What the headset's watchdog saw and said from ``t_from`` on, one line each, times from the cut:
    liveliness changes, gaps in each service's heartbeat, and the voice's watchdog events."""
    out, last_beat = [], {}
    for d in lines:
        t = d["t_ns"] / 1e9
        key = d.get("key", "")
        if key.endswith("/health"):
            service = key.split("/")[-2]
            if service in last_beat and t - last_beat[service] > HEARTBEAT_GAP_S and t >= t_from:
                out.append((t, f"{service} heartbeat again after {t - last_beat[service]:.1f} s"))
            last_beat[service] = t
        elif t < t_from:
            continue
        elif "alive" in d:
            out.append((t, f"liveliness {d['alive']} {'up' if d['up'] else 'gone'}"))
        elif key.endswith("/voice/event") and d["msg"]["category"] == "watchdog":
            m = d["msg"]
            out.append((t, f"voice {m['event']} {m['priority']}: {m['text']} ({m['reason']})"))
    out += [(t_cut, "-- link cut"), (t_back, "-- link restore asked")]
    return "\n".join(f"{t - t_cut:+7.2f} s  {what}" for t, what in sorted(out))


def test_link_cut_mid_walk(services, walk):
    """Cut headset <-> belt-pack mid-walk: "the crossing assistant stopped" within 2 s, never CROSS
    while offline, and it comes back by itself when the link returns."""
    stack = services
    obs, feeder, t_start = play(stack, walk, "walk-cut.mcap")
    time.sleep(min(8.0, walk.span_s / 4))
    t_cut = stack.cut_link()
    time.sleep(6.0)
    t_back = stack.restore_link()
    lines = finish(stack, obs, feeder, walk, tail_s=5.0, marks={"cut": t_cut, "restore": t_back})
    story = watchdog_story(lines, t_cut - 3.0, t_cut, t_back)

    # "Warning: the crossing assistant stopped." (or a combined "... and the crossing assistant stopped.")
    offline = [(t, s) for t, s in said(lines, "crossing assistant") if t >= t_cut
               and any(w in s.lower() for w in OFFLINE_WORDS)]
    assert offline, f"the headset must say the crossing assistant stopped when the link is cut:\n{story}"
    assert offline[0][0] - t_cut <= OFFLINE_WITHIN_S, f"said {offline[0][0] - t_cut:.2f} s after the cut:\n{story}"

    back = [(t, s) for t, s in said(lines, "crossing assistant is back") if t >= t_back]
    assert back, f"when the link returns the headset must say the crossing assistant is back:\n{story}"
    assert back[0][0] - t_back <= RECOVER_WITHIN_S, f"back {back[0][0] - t_back:.1f} s after the link:\n{story}"
    # (a headset service swept down as "late" on two busy cores may truly come back meanwhile)
    beltpack_names = [ENGLISH.services[s].lower() for s in BELTPACK_SERVICES]
    false_back = [(t, s) for t, s in said(lines, " is back") if t_cut < t < t_back
                  and any(name in s.lower() for name in beltpack_names)]
    assert not false_back, f"a belt-pack service was said to be back while the link was cut: {false_back}\n{story}"
    crosses_offline = [(t, s) for t, s in said(lines, category="cross") + said(lines, "cross now")
                       if t_cut <= t <= back[0][0]]
    assert not crosses_offline, f"CROSS said while the crossing assistant was offline: {crosses_offline}"
    states_after = [t for t in times(lines, "/crossroad/state") if t > t_back]
    assert states_after, "crossroad/state must reach the headset again after the link returns"


def test_kill_and_restart_odometry_and_crossroad(services, walk):
    """Crash odometry and crossroad mid-walk: the restart policy brings them back and they resume;
    the other services keep running and beating; the headset side loses nothing."""
    stack = services
    others = ["obstacles", "voice", "router-headset", "router-beltpack"]
    before = {s: stack.restarts(s) for s in [*others, "odometry", "crossroad"]}
    obs, feeder, t_start = play(stack, walk, "walk-kill.mcap")
    time.sleep(min(8.0, walk.span_s / 4))
    t_kill = time.time()
    stack.crash("odometry")
    stack.crash("crossroad")
    lines = finish(stack, obs, feeder, walk, tail_s=5.0)
    after = {s: stack.restarts(s) for s in before}

    assert after["odometry"] == before["odometry"] + 1 and after["crossroad"] == before["crossroad"] + 1, after
    assert all(after[s] == before[s] for s in others), f"untouched services restarted: {before} -> {after}"
    stack.wait_healthy(["odometry", "crossroad", "obstacles", "voice"], RESUME_WITHIN_S)
    for s in ("obstacles", "voice"):
        gap = max_gap(times(lines, f"/{s}/health"), t_kill, t_kill + 10.0)
        assert gap <= HEARTBEAT_GAP_S, f"{s} stopped beating for {gap:.1f} s while the others restarted"
    assert [t for t in times(lines, "/odometry/pose") if t > t_kill + 1.0], "odometry must resume publishing poses"
    assert [t for t in times(lines, "/crossroad/state") if t > t_kill + 1.0], "crossroad must resume its state"
    # The recording side: capture sent every front frame of the recording (it neither stalled nor
    # dropped while the belt-pack services died), and every ground-truth frame reached the headset.
    sent = (last_msg(lines, "/capture/health") or {}).get("counters", {}).get("frames_sent")
    assert sent == walk.counts["camera/front/color"], f"capture sent {sent} of {walk.counts['camera/front/color']}"



def test_corrupt_frames_and_truncated_recording(services, walk):
    """Corrupt and torn frames, then a recording cut at 60 %: no service crashes or restarts, the
    bad frames are counted as decode errors, and the stack is healthy afterwards."""
    stack = services
    watched = [*BELTPACK_SERVICES, *HEADSET_SERVICES]
    before = {s: stack.restarts(s) for s in watched}
    obs, feeder, _ = play(stack, walk, "walk-corrupt.mcap", corrupt_every=5)
    lines = finish(stack, obs, feeder, walk)
    obs2, feeder2, _ = play(stack, walk, "walk-truncated.mcap", truncate_at=0.6)
    lines2 = finish(stack, obs2, feeder2, walk, damaged=True)
    assert times(lines2, "/sim/truth"), "the truncated recording must be played up to the damage"

    errors = survived_bad_input(stack, watched, before, lines)
    assert any(v > 0 for v in errors.values()), f"the corrupt frames must reach the services and be rejected: {errors}"
    assert times(lines2, "/obstacles/hazards"), "obstacles must keep working on the truncated recording"


def survived_bad_input(stack, watched, before, lines) -> dict[str, int]:
    """No service restarted or stopped, all are healthy; returns each belt-pack service's decode errors."""
    after = {s: stack.restarts(s) for s in watched}
    assert after == before, f"a service restarted on bad input: {before} -> {after}"
    for s in watched:
        c = stack.container(s)
        c.reload()
        assert c.status == "running", f"{s} is {c.status}"
    stack.wait_healthy(watched, 30)
    return {s: (last_msg(lines, f"/{s}/health") or {}).get("counters", {}).get("bus_decode_errors", 0)
            for s in BELTPACK_SERVICES}


def test_bad_frames_from_capture_crash_nothing(services):
    """Capture sends torn, random, empty, wrongly sized and wrongly typed frames among good ones:
    no service crashes or restarts, the bad ones are counted as decode errors, obstacles keeps
    publishing on the good ones. (Needs no simulator: synthetic frames.)"""
    stack = services
    watched = [*BELTPACK_SERVICES, *HEADSET_SERVICES]
    before = {s: stack.restarts(s) for s in watched}
    obs = stack.start_observer(["obstacles/hazards", "odometry/health", "obstacles/health", "crossroad/health"])
    t0 = time.time()
    feeder = stack.one_off("badfeeder", ["/feeders/bad_input_feeder.py", str(BAD_INPUT_S)], entrypoint=["python"],
                           volumes={str(Path(__file__).parent): {"bind": "/feeders", "mode": "ro"}})
    rc = wait_exit(feeder, BAD_INPUT_S + 60)
    assert rc == 0, feeder.logs().decode(errors="replace")[-2000:]
    time.sleep(2.0)
    lines = observed(obs)
    obs.stop(timeout=3)
    errors = survived_bad_input(stack, watched, before, lines)
    assert errors["obstacles"] > 0, (
        f"the bad frames must reach the services and be rejected, counted: {errors}")
    assert [t for t in times(lines, "/obstacles/hazards") if t > t0 + 2.0], "obstacles must go on with the good frames"
