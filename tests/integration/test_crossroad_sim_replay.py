"""Capture replays a simulated crossing (``wayguide sim``) and crossroad judges it, over real Zenoh.

The recording (made once per simulator version, cached under ``.build/recordings``): scenario
``crossing`` at 10 Hz, a 2-lane one-way 20 km/h road with traffic from the right, a 1920x1080
30 deg tele lens on the side webcams (the right one rendered, at a quarter of its resolution:
its pixels are not read, ``--detector sim`` takes the true boxes through the measured detector
model). A car in the far lane crosses the front view at ~3.5 s (the road is seen), a car in the
near lane reaches the crossing line at 9 s, then the road is empty. The walker reaches the kerb
at ~4.5 s, waits, steps off at ~14.5 s (after the gap opened: a recording cannot react to CROSS),
veers 20 deg to the left after 1.5 m and reaches the far kerb at ~24.5 s.

Capture replays it honouring ``camera/control`` (side frames and their CameraInfo only while that
side is enabled). The test plays odometry: ``odometry/pose`` from the recording's ``sim/truth``
(true camera position and heading), so the crossing follow-up is tested apart from odometry's
accuracy. Decisions are checked against the truth at their time: WAIT while the car comes,
CROSS only once no vehicle can reach the 2 m margin within the crossing time, never CROSS while
one can, then CROSSING with a veer warning and ARRIVED at the far kerb.
"""

from __future__ import annotations

import math
import queue
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from schemas.messages import Header, Odometry, SimTruth
from services.capture.sim.presets import cached_recording, preset, time_to_zone_s

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
DEVICE = "wg0"
#: The crossing recording (shared with the demo and the compose replay test): see the module
#: docstring and services/capture/sim/presets.py.
PRESET = preset("tele-crossing")
DURATION_S = PRESET.duration_s
ROAD_WIDTH_M = PRESET.crossroad["road_width_m"]
#: crossroad's decision constants (its defaults: the user's walking speed, reaction time, margin).
WALKING_MPS, REACTION_S, MARGIN_M = 0.9, 2.0, 2.0
CROSSING_S = ROAD_WIDTH_M / WALKING_MPS
#: CROSS must come this soon after the gap truly opened: a car that left the side view close by
#: is held as passing for 2 s + (longest car + 2 margins) / its speed (~3.7 s here), then the road
#: must stay clear for 1 s; more would waste much of a gap.
CROSS_LATENCY_MAX_S = 6.0


@pytest.fixture(scope="module")
def recording() -> Path:
    """Rendered once per machine and simulator version (~1-2 min on 2 cores), then reused."""
    return cached_recording(PRESET, device=DEVICE)


def heading_deg(q_xyzw) -> float:
    """Odometry heading (deg, + = to the right of north, the start direction) of the optical axis."""
    x, y, z, w = q_xyzw
    # Third column of the rotation matrix: the optical axis in the world (x east, y north).
    zx, zy = 2 * (x * z + w * y), 2 * (y * z - w * x)
    return 90.0 - math.degrees(math.atan2(zy, zx))


@dataclass
class TruthPlayer:
    """Keeps the truth timeline and plays odometry from it (on its own thread, not zenoh's)."""

    bus: object
    log: list = field(default_factory=list)  # (t_s, min time to zone, events, position)
    t0_s: float | None = None
    events: dict = field(default_factory=dict)  # name -> first t_s

    def __post_init__(self) -> None:
        self.q: queue.Queue = queue.Queue()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.bus.subscribe("sim/truth", lambda _k, m: self.q.put(m))
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                m: SimTruth = self.q.get(timeout=0.1)
            except queue.Empty:
                continue
            t = m.header.stamp_ns * 1e-9
            if self.t0_s is None:
                self.t0_s = t
            tz = min((time_to_zone_s(v, MARGIN_M) for v in m.vehicles), default=math.inf)
            for e in m.events:
                self.events.setdefault(e, t - self.t0_s)
            self.log.append((t - self.t0_s, tz, m.position_m))
            x, y = m.position_m[0], m.position_m[1]
            # Odometry frame: x right (east), y down, z forward (north); heading + = to the right.
            self.bus.publish("odometry/pose", Odometry(Header(m.header.seq, m.header.stamp_ns, "odom"),
                                                       [x, 0.0, y], [0, 0, 0, 1], float(m.distance_walked_m),
                                                       heading_deg(m.orientation_xyzw), "sim-truth", "", 1.0, True))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)

    def truth_at(self, t_s: float) -> float:
        """Min time to the margin of all vehicles at the truth sample nearest ``t_s``."""
        return min(self.log, key=lambda r: abs(r[0] - t_s))[1]


def test_replayed_crossing_wait_cross_follow_veer_arrive(spawn_service, bus_client, zenoh_port, recording,
                                                          tmp_path):
    from tests.integration.conftest import Collector, wait_for

    bus = bus_client(zenoh_port)
    states = Collector(bus, "crossroad/state")
    tracks = Collector(bus, "crossroad/tracks")
    voice = Collector(bus, "voice/request")
    controls = Collector(bus, "camera/control")
    side_frames = Collector(bus, "camera/right/color")
    left_frames = Collector(bus, "camera/left/color")
    player = TruthPlayer(bus)
    # the road's settings as a user would give them: the [crossroad] table of a config file
    config = tmp_path / "wayguide.toml"
    config.write_text(PRESET.crossroad_toml())
    args = ["--config", str(config), "--walking-speed-mps", str(WALKING_MPS)]
    cr = spawn_service("crossroad", args, zenoh_port)
    cr.wait_alive(bus, "crossroad")
    cap = spawn_service("capture", ["--source", "replay", "--file", str(recording), "--start-delay", "0.5"],
                        zenoh_port)
    try:
        done = wait_for(lambda: (any(s.decision == "ARRIVED" for s in states.decoded("crossroad/state"))
                                 and "far_kerb" in player.events) or not cap.running(), DURATION_S + 20.0, period=0.2)
        assert done, f"neither ARRIVED nor the end of the replay\n{cap.output()[-2000:]}"
    finally:
        cap.stop()
        player.close()
    assert player.t0_s is not None, f"no sim/truth replayed\n{cap.output()[-3000:]}"
    t0 = player.t0_s
    seq = [s for s in states.decoded("crossroad/state") if 0 <= s.header.stamp_ns * 1e-9 - t0 <= DURATION_S + 5]
    timeline = [((s.header.stamp_ns * 1e-9 - t0), s.decision, s.reason) for s in seq]
    changes = [x for i, x in enumerate(timeline) if i == 0 or x[1:] != timeline[i - 1][1:]]
    story = "\n".join(f"{t:6.1f} {d} {r}" for t, d, r in changes)
    print(story)
    context = f"\n{story}\ncrossroad:\n{cr.output()[-2500:]}"

    # Camera switching: the right camera (traffic from the right) only; its frames came only
    # once enabled (capture's gating on replay), the left ones never.
    ctl = controls.decoded("camera/control")
    assert any(c.camera == "right" and c.enable for c in ctl), ctl
    assert not any(c.camera == "left" and c.enable for c in ctl), ctl
    assert side_frames.count() > 50 and left_frames.count() == 0, (side_frames.count(), left_frames.count())
    t_enable = min(s.header.stamp_ns * 1e-9 - t0 for s in seq if s.active_camera == "right")
    first_side = min(m.header.stamp_ns * 1e-9 - t0 for m in side_frames.decoded("camera/right/color"))
    assert first_side >= t_enable - 0.5, (first_side, t_enable)

    # The order of the story.
    decisions = [d for _, d, _ in timeline]
    first = {d: decisions.index(d) for d in ("WAIT", "CROSS", "CROSSING", "ARRIVED") if d in decisions}
    assert set(first) == {"WAIT", "CROSS", "CROSSING", "ARRIVED"}, context
    assert first["WAIT"] < first["CROSS"] < first["CROSSING"] < first["ARRIVED"], context

    # Never CROSS while a vehicle can reach the margin within the crossing time (truth at that time).
    for t, d, r in timeline:
        if d == "CROSS":
            tz = player.truth_at(t)
            assert tz > CROSSING_S, f"CROSS at {t:.1f} s with a vehicle {tz:.1f} s from the margin{context}"

    # WAIT while the near car comes: from its first WAIT until it has passed, every decision is WAIT.
    car_passed = min(t for t, tz, _ in player.log if t > 5.0 and tz == math.inf)
    t_wait = timeline[first["WAIT"]][0]
    assert t_wait < 7.0, f"the near car (9 s away at 0 s) should be a WAIT by 7 s{context}"
    during = [(t, d) for t, d, _ in timeline if t_wait <= t < car_passed]
    assert during and all(d == "WAIT" for _, d in during), context
    assert any("car from the right" in r for _, d, r in timeline if d == "WAIT"), context

    # CROSS at the right time: soon after the gap truly opened (no vehicle left), before the walker goes.
    t_cross = timeline[first["CROSS"]][0]
    gap_open = min(t for t, tz, _ in player.log if t > 5.0 and tz > CROSSING_S + REACTION_S)
    assert gap_open <= t_cross <= gap_open + CROSS_LATENCY_MAX_S, (gap_open, t_cross, context)
    t_step = player.events["crossing_start"]
    assert t_cross < t_step, f"CROSS at {t_cross:.1f} s, after the walker stepped off at {t_step:.1f} s{context}"

    # Tracking: one id follows the near car on the right camera; its speed is the car's.
    right = [m for m in tracks.decoded("crossroad/tracks") if m.camera == "right"]
    ids: dict[int, int] = {}
    for m in right:
        for tr in m.tracks:
            if tr.approaching and tr.speed_mps is not None:
                ids[tr.track_id] = ids.get(tr.track_id, 0) + 1
    assert ids and max(ids.values()) >= 15, (ids, len(right))
    best = max(ids, key=ids.get)
    speeds = [tr.speed_mps for m in right for tr in m.tracks if tr.track_id == best and tr.speed_mps is not None]
    assert np.median(speeds) == pytest.approx(PRESET.params["speed_kmh"] / 3.6, rel=0.35), speeds

    # Followed across: progress, a veer warning after the walker turned, far side near the far kerb.
    cross_states = [(t, s) for (t, _, _), s in zip(timeline, seq) if s.decision == "CROSSING"]
    progress = [s.progress_m for _, s in cross_states if s.progress_m is not None]
    assert progress and max(progress) > 5.0, progress
    texts = [r.text for r in voice.decoded("voice/request")]
    assert any(t.startswith("Wait.") for t in texts), texts
    assert any(t.startswith("Cross now") for t in texts), texts
    assert any(t.startswith("Veering left") for t in texts), texts
    assert not any(t.startswith("Veering right") for t in texts), texts
    assert any("other side" in t for t in texts), texts
    t_arrived = timeline[first["ARRIVED"]][0]
    t_far = player.events["far_kerb"]
    assert t_far - 3.0 <= t_arrived <= t_far + 1.0, (t_arrived, t_far, context)
    assert cr.running(), cr.output()[-2000:]
