"""``wayguide demo``: the whole pipeline as separate processes over real Zenoh on loopback.

By default it simulates a walk to a crossing (or uses ``--recording``), replays it through
capture, runs odometry, obstacles, crossroad and voice, and prints what the user would hear.
``--camera realsense`` runs the real D455 instead of a recording. A ``--recording`` that is not a
file is an error up front; capture failing (a damaged recording) or a service stopping during
the walk is named with its log in the summary and in one error line, and the demo exits 1.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from wayguide.errors import RecordingError, WayguideError
from wayguide.logs import setup_logging
from wayguide.node import StopFlag, entry_point

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parents[1]
#: Seconds to wait for each service's liveliness token before starting capture.
STARTUP_TIMEOUT_S = 60.0
#: After the recording ends, let the services finish the last frames and speech.
DRAIN_S = 3.0
SERVICES = ("voice", "odometry", "obstacles", "crossroad")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def shared_data_dir() -> Path:
    return Path(os.environ.get("WAYGUIDE_SHARED_DIR", ROOT.parent / "shared")) / "data"


def make_recording(out_dir: Path, scenario: str, seed: int, duration_s: float) -> Path:
    from services.capture.sim.cli import write_recording

    path = out_dir / f"{scenario}_{seed}.mcap"
    done = path.with_suffix(f".{duration_s:g}s.done")  # written only once the recording is complete
    if path.is_file() and done.is_file():
        log.info("demo: using the existing recording %s", path)
        return path
    print(f"simulating a {duration_s:.0f} s '{scenario}' walk (seed {seed}); this takes a few minutes once ...", flush=True)
    # Compressed (JPEG colour, PNG depth) to keep the file in the hundreds of MB; side webcams are
    # not rendered: crossroad runs its detector model on the simulator's true side-camera boxes.
    written = write_recording(scenario, seed, duration_s, out_dir, side_cameras=False, compress=True)
    done.write_text("ok\n")
    return written


def overlay_real_frame(out_dir: Path) -> Path | None:
    """Obstacles on the real RealSense frame of ../shared/data, drawn over its colour image."""
    bag = shared_data_dir() / "realsense" / "single_depth_color_640x480.bag"
    if not bag.is_file():
        log.warning("demo: %s not found, no overlay of the real frame", bag)
        return None
    from services.obstacles.evaluate import overlay_bag

    path = out_dir / "real_frame_obstacles.png"
    overlay_bag(bag, path)
    return path


class Printer:
    """Prints what the user hears (voice events) and keeps the last odometry pose."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()
        self.events: list[dict] = []
        self.last_pose = None
        self.last_truth = None
        self.decisions: list[str] = []
        self.lock = threading.Lock()

    def on_event(self, _key, msg) -> None:
        with self.lock:
            self.events.append(msg.to_dict())
        if msg.event in ("started", "earcon_cannot_judge"):
            print(f"[{time.monotonic() - self.t0:6.1f} s] {msg.priority.upper():<6} {msg.text}", flush=True)
        elif msg.event in ("interrupted",):
            print(f"[{time.monotonic() - self.t0:6.1f} s]        (cut off: {msg.text})", flush=True)

    def on_pose(self, _key, msg) -> None:
        self.last_pose = msg

    def on_truth(self, _key, msg) -> None:
        self.last_truth = msg

    def on_state(self, _key, msg) -> None:
        if not self.decisions or self.decisions[-1] != msg.decision:
            self.decisions.append(msg.decision)


def spawn(args: list[str], log_dir: Path, name: str, env: dict[str, str] | None = None) -> subprocess.Popen:
    log_dir.mkdir(parents=True, exist_ok=True)
    out = open(log_dir / f"{name}.log", "w")
    cmd = [sys.executable, "-m", "wayguide", *args]
    log.info("demo: starting %s", " ".join(cmd))
    return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT,
                            env={**os.environ, **(env or {})})


def start_height_m(recording: Path) -> float | None:
    """The simulated camera's height above the floor at the start of the walk (sim/truth)."""
    import msgpack

    from services.capture.recording import read_recording

    for rec in read_recording(recording):
        if rec.key.endswith("/sim/truth"):
            return float(msgpack.unpackb(rec.payload, raw=False)["position_m"][2])
    return None


def exited(procs: dict[str, subprocess.Popen], logs: Path) -> list[dict]:
    """What failed, each with its exit code and log: a service that has exited (services run until
    stopped), capture if it exited with a non-zero code."""
    out = []
    for name, p in procs.items():
        rc = p.poll()
        if rc is None or (name == "capture" and rc == 0):
            continue
        out.append({"process": name, "exit_code": rc, "log": str(logs / f"{name}.log")})
    return out


def stop_all(procs: dict[str, subprocess.Popen]) -> None:
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 10
    for name, p in procs.items():
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("demo: %s did not stop on SIGTERM, killing it", name)
            p.kill()


@entry_point
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="wayguide demo", description=__doc__)
    parser.add_argument("--camera", choices=["recording", "realsense"], default="recording",
                        help="recording (default: a simulated walk to a crossing) or the real D455")
    parser.add_argument("--recording", help="an MCAP recording to replay instead of simulating one")
    parser.add_argument("--preset", default="tele-crossing",
                        help="the simulated walk (services/capture/sim/presets.py; default: a walk to a "
                             "one-way road, a wait for the gap and the crossing, with a tele side camera)")
    parser.add_argument("--scenario", help="simulate this scenario instead of the preset (random traffic)")
    parser.add_argument("--seed", type=int, default=1, help="with --scenario")
    parser.add_argument("--duration", type=float, default=60.0, help="with --scenario: seconds of simulated walk")
    parser.add_argument("--out", default="out/demo", help="where recordings, logs, sounds and images go")
    parser.add_argument("--speed", type=float, default=1.0, help="replay speed (1 = real time)")
    parser.add_argument("--speakers", action="store_true", help="play speech on the sound device too")
    args = parser.parse_args(argv)
    setup_logging(os.environ.get("WAYGUIDE_LOG_LEVEL", "WARNING"))

    from wayguide.bus import BusConfig, ZenohBus

    if args.recording and not Path(args.recording).is_file():
        raise RecordingError(f"demo: --recording: expected an existing MCAP file, got {args.recording!r}")
    out_dir = (ROOT / args.out) if not os.path.isabs(args.out) else Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    logs = out_dir / "logs"
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    bus_args = ["--connect", endpoint]

    obstacles_env: dict[str, str] = {}
    if args.camera == "recording":
        if args.recording or args.scenario:
            recording = Path(args.recording) if args.recording else make_recording(
                out_dir, args.scenario, args.seed, args.duration)
            crossroad_extra = ["--detector", "sim"]
        else:
            from services.capture.sim.presets import cached_recording, preset

            walk = preset(args.preset)
            print(f"the simulated walk '{walk.name}' (rendered once per simulator version; a few minutes "
                  "the first time) ...", flush=True)
            recording = cached_recording(walk)
            # the road's settings as the user would give them: the [crossroad] table of a config file
            road_config = out_dir / "crossroad.toml"
            road_config.write_text(walk.crossroad_toml())
            crossroad_extra = ["--config", str(road_config)]
            # The simulated user did the set-up step (looking down at the floor: their camera
            # height); this walk alone never shows the floor under the feet for long enough
            # without a kerb in view to learn it (services/obstacles/README.md).
            height = start_height_m(recording)
            if height is not None:
                obstacles_env["WAYGUIDE_OBSTACLES_CAMERA_HEIGHT_M"] = f"{height:.3f}"
                print(f"the simulated user calibrated their camera height at set-up: {height:.2f} m", flush=True)
        # restamped: the walk plays as if the camera saw it now (voice drops warnings of old frames)
        capture_args = ["capture", "--source", "replay", "--file", str(recording), "--speed", str(args.speed),
                        "--restamp"]
    else:
        recording = None
        capture_args = ["capture", "--source", "realsense"]
        crossroad_extra = []

    overlay = overlay_real_frame(out_dir)
    if overlay:
        print(f"obstacles on the real RealSense frame: {overlay}")

    stop = StopFlag()
    stop.install()
    printer = Printer()
    bus = ZenohBus(BusConfig(listen=[endpoint]))
    bus.subscribe("voice/event", printer.on_event)
    bus.subscribe("odometry/pose", printer.on_pose)
    bus.subscribe("sim/truth", printer.on_truth)
    bus.subscribe("crossroad/state", printer.on_state)
    alive: set[str] = set()
    bus.watch_alive(lambda s, a: alive.add(s) if a else alive.discard(s))

    service_args = {
        "voice": ["voice", "--output-dir", str(out_dir / "voice"), "--output", "auto" if args.speakers else "wav"],
        "odometry": ["odometry"],
        # the simulated walker is a new user: its own calibration store, adopted from the floor it sees
        "obstacles": ["obstacles", "--calibration-dir", str(out_dir / "calibration")],
        "crossroad": ["crossroad", *crossroad_extra],
    }
    procs: dict[str, subprocess.Popen] = {}
    failures: list[dict] = []
    try:
        for name in SERVICES:
            procs[name] = spawn(service_args[name] + bus_args, logs, name,
                                obstacles_env if name == "obstacles" else None)
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while not set(SERVICES) <= alive:
            for name, p in procs.items():
                if p.poll() is not None:
                    raise WayguideError(f"demo: {name} exited with {p.returncode} at start-up; see {logs / (name + '.log')}")
            if time.monotonic() > deadline or stop.wait(0.2):
                raise WayguideError(f"demo: services not up after {STARTUP_TIMEOUT_S:.0f} s: missing {sorted(set(SERVICES) - alive)}")
        print("all services up; the walk starts. What the user hears:", flush=True)
        printer.t0 = time.monotonic()
        procs["capture"] = spawn(capture_args + bus_args, logs, "capture")
        told: set[str] = set()
        while not stop.wait(0.2):
            if procs["capture"].poll() is not None:
                failures = exited(procs, logs)  # now: a Ctrl-C during the drain must not hide them
                stop.wait(DRAIN_S)
                break
            for name in SERVICES:
                if procs[name].poll() is not None and name not in told:
                    told.add(name)
                    print(f"!! {name} stopped (exit {procs[name].returncode}); see {logs / (name + '.log')}", flush=True)
        # what ended on its own, before stop_all ends the rest; not after a Ctrl-C (it reaches
        # the services too, so their exits are then no failure)
        if not stop.is_set():
            failures = exited(procs, logs)
    finally:
        stop_all(procs)
        bus.close()

    summary = {"recording": str(recording) if recording else None, "spoken": [e["text"] for e in printer.events if e["event"] == "started"],
               "not_spoken": [f"{e['event']}: {e['text']} ({e.get('reason', '')})" for e in printer.events
                              if e["event"] in ("expired", "dropped", "suppressed")],
               "decisions": printer.decisions, "failures": failures}
    if printer.last_pose is not None:
        summary["distance_walked_m"] = round(printer.last_pose.distance_m, 2)
        print(f"odometry: walked {printer.last_pose.distance_m:.1f} m, heading {printer.last_pose.heading_deg:.0f} deg")
    if printer.last_truth is not None:
        summary["true_distance_m"] = round(printer.last_truth.distance_walked_m, 2)
        print(f"ground truth: walked {printer.last_truth.distance_walked_m:.1f} m")
    (out_dir / "demo_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"crossing decisions in order: {' -> '.join(printer.decisions) or 'none'}")
    print(f"summary: {out_dir / 'demo_summary.json'}; logs: {logs}")
    if failures:  # one line naming each (entry_point prints it; exit 1)
        raise WayguideError("demo: " + "; ".join(
            f"{f['process']} exited with {f['exit_code']} (see {f['log']})" for f in failures))
    return 0
