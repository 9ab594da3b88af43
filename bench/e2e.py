"""End-to-end latency: a depth frame entering the bus at capture -> the voice event of the warning.

    .venv/bin/python bench/e2e.py                    # one host: obstacles + voice as processes, loopback
    .venv/bin/python bench/e2e.py --mode compose     # across the compose roles (headset <-> belt-pack, TLS)
    .venv/bin/python bench/e2e.py --mode both --trials 20

The driver plays capture: it publishes ``camera/front/info``, ``camera/front/imu`` (camera at rest)
and ``camera/front/depth`` at 30 Hz, rendered analytically (``services.obstacles.synth``): a clear
floor, then suddenly an obstacle 1.5 m ahead (or a step down 1.5 m ahead, alternating, so the two
warnings' keys each wait out voice's same-key cooldown). The latency of a trial is from the
publication of the first frame showing the hazard to the arrival, at the driver, of voice's
``voice/event`` "started" for the spoken warning (category ``obstacle``); the earcon (the hazard
tone, if voice plays one) is timed too. In compose mode the driver runs in a container in the
headset's network namespace: frames go headset -> TLS -> belt-pack (obstacles), the request comes
back belt-pack -> TLS -> headset (voice). One clock (the driver's) times both ends.

Per hop (from the stamps): the hazard frame -> the frame that raised the hazard (obstacles wants it
on 2 frames) -> its ``obstacles/hazards`` at the headset -> ``voice/request`` -> voice "started".
In compose mode a probe in the belt-pack's namespace (``--mode probe``) also notes when the
trigger frame's depth and its hazards message arrive there, splitting up-link, obstacles' work
and down-link. All containers share one kernel clock.

Targets (issue 6): median < 100 ms, p99 < 200 ms. Results: tables on stdout, JSON in
``results/e2e.json`` (with the load average: the machine is shared).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

TARGET_MEDIAN_MS, TARGET_P99_MS = 100.0, 200.0
FPS = 30.0
#: Camera 1.4 m above the floor (chest mount), pitched 25 degrees down: sees the floor from ~1 m.
CAMERA_HEIGHT_M, PITCH_DEG = 1.4, 25.0
HAZARD_AHEAD_M = 1.5
#: Clear floor before each hazard (obstacles forgets the last one, voice finished saying it), and
#: the longest a trial waits.
CLEAR_S, TRIAL_TIMEOUT_S = 3.0, 2.0
#: Voice's same-key cooldown is 5 s: two hazard kinds alternate, so each key comes back after
#: 2 * (CLEAR_S + time to the warning + HOLD_S) > 5 s.
HOLD_S = 1.2
DEVICE = "wg0"


# ----------------------------------------------------------------------------------------------------
# The driver (runs here in host mode, in a container in compose mode)
# ----------------------------------------------------------------------------------------------------


def render_frames():
    import numpy as np

    from services.obstacles import synth

    T = synth.camera_pose(0.0, 0.0, CAMERA_HEIGHT_M, pitch_deg=PITCH_DEG)
    clear = synth.render_depth(synth.Scene(), T)
    box = synth.render_depth(synth.Scene(boxes=[(-0.3, 0.3, HAZARD_AHEAD_M, HAZARD_AHEAD_M + 0.4, 0.0, 0.8)]), T)
    step = synth.render_depth(synth.Scene(step_y_m=HAZARD_AHEAD_M, step_depth_m=0.2), T)
    accel = synth.accel_at_rest(T)
    units = 0.001
    to_u16 = lambda d: np.clip(np.round(d / units), 0, 65535).astype(np.uint16)  # noqa: E731
    return {"clear": to_u16(clear), "box": to_u16(box), "step": to_u16(step)}, accel, units, synth.D455_640


def percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    if not s:
        return math.nan
    k = (len(s) - 1) * q
    lo, hi = math.floor(k), math.ceil(k)
    return s[lo] + (s[hi] - s[lo]) * (k - lo)


def drive(bus, trials: int, warmup_s: float = 3.0) -> dict:
    """Publish frames, time the warnings. Returns the per-trial latencies (ms)."""
    from schemas.images import depth_msg
    from schemas.messages import CameraInfo, Header, ImuBatch

    frames, accel, units, intr = render_frames()
    info = CameraInfo(Header(0, time.time_ns(), "front"), "front", intr.width, intr.height, intr.fx_px, intr.fy_px,
                      intr.cx_px, intr.cy_px, depth_units_m=units)
    events: list[tuple[int, dict]] = []
    lock = threading.Lock()

    def on_event(_key, msg) -> None:
        with lock:
            events.append((time.time_ns(), {"event": msg.event, "category": msg.category, "text": msg.text,
                                            "latency_ms": msg.latency_ms}))

    hazards: list[tuple[int, int, bool]] = []  # (arrival_ns, frame stamp_ns, any hazard)
    requests: list[tuple[int, int, str]] = []  # (arrival_ns, frame stamp_ns, category)

    def on_hazards(_key, msg) -> None:
        with lock:
            hazards.append((time.time_ns(), msg.header.stamp_ns, bool(msg.hazards)))

    def on_request(_key, msg) -> None:
        with lock:
            requests.append((time.time_ns(), msg.header.stamp_ns, msg.category))

    bus.subscribe("voice/event", on_event)
    bus.subscribe("obstacles/hazards", on_hazards)
    bus.subscribe("voice/request", on_request)
    seq = 0
    period = 1.0 / FPS
    next_t = time.monotonic()

    def publish(kind: str) -> int:
        nonlocal seq, next_t
        now_ns = time.time_ns()
        hdr = Header(seq, now_ns, "front")
        if seq % int(FPS) == 0:
            bus.publish("camera/front/info", CameraInfo(hdr, "front", info.width, info.height, info.fx_px, info.fy_px,
                                                        info.cx_px, info.cy_px, depth_units_m=units))
        bus.publish("camera/front/imu", ImuBatch(hdr, [now_ns], [list(map(float, accel))], [[0.0, 0.0, 0.0]]))
        bus.publish("camera/front/depth", depth_msg(hdr, frames[kind], units, compress=bus.compress_images))
        seq += 1
        next_t += period
        time.sleep(max(0.0, next_t - time.monotonic()))
        return now_ns

    def run_for(kind: str, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            publish(kind)

    run_for("clear", warmup_s)
    results = []
    for i in range(trials):
        run_for("clear", CLEAR_S)
        kind = "box" if i % 2 == 0 else "step"
        with lock:
            events.clear()
            hazards.clear()
            requests.clear()
        t0 = publish(kind)
        speech = earcon = None
        end = time.monotonic() + TRIAL_TIMEOUT_S
        while time.monotonic() < end and speech is None:
            publish(kind)
            with lock:
                for t, e in events:
                    if e["event"] == "started" and e["category"] == "obstacle" and speech is None:
                        speech = (t - t0) / 1e6
                    if e["event"] == "earcon" and earcon is None and t >= t0:
                        earcon = (t - t0) / 1e6
        run_for(kind, HOLD_S)
        with lock:
            hops = trial_hops(t0, hazards, requests, events)
        results.append({"trial": i, "hazard": kind, "speech_ms": speech, "earcon_ms": earcon, "t0_ns": t0, **hops})
        print(f"  trial {i:2d} {kind:4s} speech {speech if speech is None else round(speech, 1)} ms"
              f"  earcon {earcon if earcon is None else round(earcon, 1)} ms", file=sys.stderr, flush=True)
    return {"trials": results}


def trial_hops(t0: int, hazards, requests, events) -> dict:
    """Arrival stamps at the driver (capture's host) of the hazard, the request and the speech.

    ``trigger_stamp_ns``: the stamp of the frame whose hazards message first reported the hazard
    (obstacles raises a hazard seen on track_on_frames frames: a frame period or more after t0).
    """
    out: dict = {"trigger_stamp_ns": None, "hazards_at_ns": None, "request_at_ns": None, "started_at_ns": None,
                 "voice_latency_ms": None}
    first = next(((a, st) for a, st, has in hazards if has and st >= t0), None)
    if first is not None:
        out["hazards_at_ns"], out["trigger_stamp_ns"] = first
    req = next(((a, st) for a, st, cat in requests if cat == "obstacle" and st >= t0), None)
    if req is not None:
        out["request_at_ns"] = req[0]
        out["trigger_stamp_ns"] = out["trigger_stamp_ns"] or req[1]
    ev = next(((t, e) for t, e in events if e["event"] == "started" and e["category"] == "obstacle"), None)
    if ev is not None:
        out["started_at_ns"], out["voice_latency_ms"] = ev[0], ev[1]["latency_ms"]
    return out


def hop_table(trials: list[dict], probe: dict[str, dict[int, int]] | None = None) -> dict:
    """Median and p99 of each hop (ms) over the trials that warned, from the stamps above.

    With the belt-pack probe (compose mode): the trigger frame's depth arrival and its hazards
    message's arrival in the belt-pack's namespace split "frame -> hazards at the headset" into
    up-link, obstacles' own work, and down-link. All containers share one kernel clock.
    """
    hops: dict[str, list[float]] = {}

    def add(name: str, a, b) -> None:
        if a is not None and b is not None:
            hops.setdefault(name, []).append((b - a) / 1e6)

    for t in trials:
        if t.get("speech_ms") is None:
            continue
        trig = t["trigger_stamp_ns"]
        add("1 hazard frame -> trigger frame (tracking)", t["t0_ns"], trig)
        if probe:
            depth_at = probe["depth"].get(trig) if trig is not None else None
            hz_at = probe["hazards"].get(trig) if trig is not None else None
            add("2a trigger frame -> depth at belt-pack (up-link)", trig, depth_at)
            add("2b depth at belt-pack -> hazards at belt-pack (obstacles)", depth_at, hz_at)
            add("2c hazards at belt-pack -> at headset (down-link)", hz_at, t["hazards_at_ns"])
        add("2 trigger frame -> hazards at headset", trig, t["hazards_at_ns"])
        add("3 hazards -> voice/request at headset", t["hazards_at_ns"], t["request_at_ns"])
        add("4 voice/request -> voice 'started' at headset (voice)", t["request_at_ns"], t["started_at_ns"])
        add("total: hazard frame -> 'started'", t["t0_ns"], t["started_at_ns"])
    return {name: {"n": len(v), "median_ms": round(statistics.median(v), 1), "p99_ms": round(percentile(v, 0.99), 1)}
            for name, v in sorted(hops.items())}


def summarize(label: str, trials: list[dict], probe: dict | None = None) -> dict:
    ok = [t["speech_ms"] for t in trials if t["speech_ms"] is not None]
    ear = [t["earcon_ms"] for t in trials if t["earcon_ms"] is not None]
    row = {"mode": label, "trials": len(trials), "warned": len(ok),
           "median_ms": statistics.median(ok) if ok else math.nan, "p99_ms": percentile(ok, 0.99),
           "max_ms": max(ok) if ok else math.nan,
           "earcon_median_ms": statistics.median(ear) if ear else None, "earcon_p99_ms": percentile(ear, 0.99) if ear else None}
    row["hops"] = hop_table(trials, probe)
    row["per_trial"] = [{k: t.get(k) for k in ("trial", "hazard", "speech_ms", "earcon_ms", "voice_latency_ms")}
                        for t in trials]
    row["meets_target"] = bool(ok) and len(ok) == len(trials) and row["median_ms"] < TARGET_MEDIAN_MS \
        and row["p99_ms"] < TARGET_P99_MS
    return row


def main_driver(argv: list[str]) -> int:
    from wayguide.bus import ZenohBus, add_bus_arguments, bus_config_from_args

    p = argparse.ArgumentParser(prog="e2e.py driver")
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--warmup-s", type=float, default=3.0)
    add_bus_arguments(p)
    args = p.parse_args(argv)
    bus = ZenohBus(bus_config_from_args(args))
    try:
        out = drive(bus, args.trials, args.warmup_s)
    finally:
        bus.close()
    print("E2E_RESULT " + json.dumps(out), flush=True)
    return 0


def main_probe(argv: list[str]) -> int:
    """In the belt-pack's namespace: when each depth frame and each hazards message arrives there.

    Prints ``PROBE <topic> <frame stamp_ns> <arrival_ns>`` lines until SIGTERM. Only the msgpack
    header is read (no image decode), so the probe costs the belt-pack little.
    """
    import msgpack

    from wayguide.bus import ZenohBus, add_bus_arguments, bus_config_from_args
    from wayguide.node import StopFlag

    p = argparse.ArgumentParser(prog="e2e.py probe")
    add_bus_arguments(p)
    bus = ZenohBus(bus_config_from_args(p.parse_args(argv)))
    stop = StopFlag()
    stop.install()

    def on(topic: str):
        def cb(_key: str, payload: bytes) -> None:
            at = time.time_ns()
            try:
                stamp = msgpack.unpackb(payload, raw=False)["header"]["stamp_ns"]
            except (ValueError, KeyError, TypeError, msgpack.UnpackException) as exc:
                print(f"probe: {topic}: no header stamp ({exc})", file=sys.stderr, flush=True)
                return
            print(f"PROBE {topic} {stamp} {at}", flush=True)
        return cb

    for topic in ("camera/front/depth", "obstacles/hazards"):
        bus.subscribe_raw(bus.key(topic), on(topic.split("/")[-1]))
    print("PROBE ready", flush=True)
    try:
        stop.wait()
    finally:
        bus.close()
    return 0


def parse_probe(text: str) -> dict[str, dict[int, int]]:
    out: dict[str, dict[int, int]] = {"depth": {}, "hazards": {}}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[0] == "PROBE" and parts[1] in out:
            out[parts[1]].setdefault(int(parts[2]), int(parts[3]))
    return out


# ----------------------------------------------------------------------------------------------------
# Host mode: obstacles and voice as processes on loopback
# ----------------------------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_host(trials: int) -> list[dict]:
    from wayguide.bus import BusConfig, ZenohBus

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    bus = ZenohBus(BusConfig(device=DEVICE, listen=[endpoint]))
    env = {**os.environ, "WAYGUIDE_VOICE_OUTPUT": "null", "PYTHONUNBUFFERED": "1"}
    env.pop("WAYGUIDE_CONFIG", None)
    logs = Path(tempfile.mkdtemp(prefix="e2e-"))
    procs = []
    try:
        for svc in ("obstacles", "voice"):
            # voice watches only what runs here: otherwise its "odometry, crossroad and capture are not
            # running" (said when its start-up grace ends, during the first trials) holds up a warning
            extra = ["--camera-height", str(CAMERA_HEIGHT_M)] if svc == "obstacles" else ["--watched", "obstacles"]
            procs.append(subprocess.Popen([sys.executable, "-m", "wayguide.cli", svc, "--device", DEVICE,
                                           "--connect", endpoint, *extra], cwd=REPO, env=env,
                                          stdout=open(logs / f"{svc}.log", "w"), stderr=subprocess.STDOUT))
        wait_alive(bus, ["obstacles", "voice"], 60, procs, logs)
        return drive(bus, trials)["trials"]
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        bus.close()


def wait_alive(bus, services: list[str], timeout_s: float, procs, logs: Path) -> None:
    seen: set[str] = set()
    bus.watch_alive(lambda s, a: seen.add(s) if a else seen.discard(s))
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if set(services) <= seen:
            return
        dead = [p for p in procs if p.poll() is not None]
        if dead:
            break
        time.sleep(0.2)
    tails = {f.name: f.read_text()[-1500:] for f in logs.glob("*.log")}
    raise SystemExit(f"e2e: services not alive ({sorted(seen)} of {services}): {tails}")


# ----------------------------------------------------------------------------------------------------
# Compose mode: the driver in the headset pod, obstacles on the belt-pack, voice on the headset
# ----------------------------------------------------------------------------------------------------


def compose_cmd() -> list[str]:
    from wayguide.deploy import compose_command

    cc = compose_command()
    if cc is None:
        raise SystemExit("e2e: no compose command (docker compose / docker-compose; or set WAYGUIDE_COMPOSE)")
    return list(cc.argv)


def container_of(project: str, service: str) -> str:
    ids = subprocess.run(["docker", "ps", "-q", "--filter", f"label=com.docker.compose.project={project}",
                          "--filter", f"label=com.docker.compose.service={service}"], capture_output=True,
                         text=True, check=True).stdout.split()
    if not ids:
        raise SystemExit(f"e2e: no running container for {service} in {project}")
    return ids[0]


def bus_env(compress: bool) -> list[str]:
    env = {"WAYGUIDE_BUS_DEVICE": DEVICE, "WAYGUIDE_BUS_MODE": "client", "WAYGUIDE_BUS_CONNECT": "tcp/127.0.0.1:7447",
           # as capture in compose.yaml: frames compressed for the link (the compression is in the latency)
           "WAYGUIDE_BUS_COMPRESS_IMAGES": "true" if compress else "false"}
    return [a for k, v in env.items() for a in ("-e", f"{k}={v}")]


def run_compose(trials: int, keep: bool, compress: bool = True) -> tuple[list[dict], dict]:
    """(trials, belt-pack probe arrivals): obstacles on the belt-pack, voice on the headset, over mTLS."""
    from wayguide.certs import make_device_certs

    image = subprocess.run(["bash", str(REPO / "docker" / "build.sh")], cwd=REPO, capture_output=True, text=True,
                           check=True).stdout.strip().splitlines()[-1]
    tmp = Path(tempfile.mkdtemp(prefix="e2e-compose-"))
    certs = tmp / DEVICE
    make_device_certs(DEVICE, certs)
    for p in [certs, *certs.iterdir()]:
        if os.geteuid() == 0:
            os.chown(p, 1000, 1000)
        else:
            p.chmod(0o755 if p.is_dir() else 0o644)
    project = f"wge2e{os.getpid()}"
    env = {**{k: v for k, v in os.environ.items() if not k.startswith(("WG_", "COMPOSE_"))},
           "COMPOSE_PROJECT_NAME": project, "WG_IMAGE": image, "WG_CERTS": str(certs), "WG_DEVICE": DEVICE,
           "WG_RECORDINGS": str(tmp), "WG_CAMERA_HEIGHT_M": str(CAMERA_HEIGHT_M), "WG_VOICE_OUTPUT": "null",
           "WG_COMPRESS_IMAGES": "true" if compress else "false"}
    cc = [*compose_cmd(), "-f", str(REPO / "compose.yaml")]
    services = ["headset", "beltpack", "router-headset", "router-beltpack", "obstacles", "voice"]
    probe_name = f"{project}_probe"
    try:
        subprocess.run([*cc, "up", "-d", "--no-build", *services], cwd=REPO, env=env, check=True, capture_output=True)
        wait_healthy(project, services[2:], 180)
        bench = ["-v", f"{REPO / 'bench'}:/bench:ro", "--entrypoint", "python"]
        subprocess.run(["docker", "run", "-d", "--name", probe_name, "--network",
                        f"container:{container_of(project, 'beltpack')}", *bench_env_and(bench, compress), image,
                        "/bench/e2e.py", "--mode", "probe"], check=True, capture_output=True)
        run = subprocess.run(
            ["docker", "run", "--rm", "--network", f"container:{container_of(project, 'headset')}",
             *bench_env_and(bench, compress), image, "/bench/e2e.py", "--mode", "driver", "--trials", str(trials)],
            capture_output=True, text=True, timeout=600)
        sys.stderr.write(run.stderr[-4000:])
        subprocess.run(["docker", "stop", "-t", "3", probe_name], capture_output=True)
        probe = parse_probe(subprocess.run(["docker", "logs", probe_name], capture_output=True, text=True).stdout)
        for line in run.stdout.splitlines():
            if line.startswith("E2E_RESULT "):
                return json.loads(line[len("E2E_RESULT "):])["trials"], probe
        raise SystemExit(f"e2e: the driver container gave no result (rc {run.returncode})")
    finally:
        subprocess.run(["docker", "rm", "-f", probe_name], capture_output=True)
        if not keep:
            subprocess.run([*cc, "down", "-v", "-t", "2"], cwd=REPO, env=env, capture_output=True)


def bench_env_and(bench: list[str], compress: bool) -> list[str]:
    return [*bus_env(compress), *bench]


def wait_healthy(project: str, services: list[str], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    status = {}
    while time.monotonic() < deadline:
        for s in services:
            ids = subprocess.run(["docker", "ps", "-q", "--filter", f"label=com.docker.compose.project={project}",
                                  "--filter", f"label=com.docker.compose.service={s}"], capture_output=True,
                                 text=True).stdout.split()
            status[s] = subprocess.run(["docker", "inspect", "-f", "{{.State.Health.Status}}", ids[0]],
                                       capture_output=True, text=True).stdout.strip() if ids else "missing"
        if all(v == "healthy" for v in status.values()):
            return
        time.sleep(2)
    raise SystemExit(f"e2e: compose services not healthy in {timeout_s:.0f} s: {status}")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:2] == ["--mode", "driver"]:
        return main_driver(argv[2:])
    if argv[:2] == ["--mode", "probe"]:
        return main_probe(argv[2:])
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mode", choices=["host", "compose", "both"], default="host")
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--keep", action="store_true", help="leave the compose stack up")
    p.add_argument("--compress", action=argparse.BooleanOptionalAction, default=True,
                   help="compose mode: frames PNG-compressed on the link, as capture sends them (default on)")
    p.add_argument("--out", default=str(REPO / "results" / "e2e.json"))
    args = p.parse_args(argv)
    rows = []
    load_before = os.getloadavg()
    if args.mode in ("host", "both"):
        rows.append(summarize("one host (loopback)", run_host(args.trials)))
    if args.mode in ("compose", "both"):
        label = f"compose headset<->belt-pack (mTLS{', PNG depth' if args.compress else ', raw depth'})"
        trials, probe = run_compose(args.trials, args.keep, args.compress)
        rows.append(summarize(label, trials, probe))
    print(f"{'mode':48s} {'warned':>8s} {'median ms':>10s} {'p99 ms':>8s} {'max ms':>8s} {'earcon med':>10s}  target")
    for r in rows:
        ear = "-" if r["earcon_median_ms"] is None else f"{r['earcon_median_ms']:.1f}"
        print(f"{r['mode']:48s} {r['warned']:>3d}/{r['trials']:<4d} {r['median_ms']:10.1f} {r['p99_ms']:8.1f} "
              f"{r['max_ms']:8.1f} {ear:>10s}  {'met' if r['meets_target'] else 'NOT met'}")
    for r in rows:
        print(f"\nper hop, {r['mode']} (median / p99 ms, n):")
        for name, h in r["hops"].items():
            print(f"  {name:60s} {h['median_ms']:7.1f} {h['p99_ms']:7.1f}  {h['n']}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"target": {"median_ms": TARGET_MEDIAN_MS, "p99_ms": TARGET_P99_MS}, "rows": rows,
                               "cpu_count": os.cpu_count(),
                               # the machine is shared: its load says how pessimistic these numbers are
                               "loadavg_1_5_15_before": [round(x, 2) for x in load_before],
                               "loadavg_1_5_15_after": [round(x, 2) for x in os.getloadavg()], "time": time.strftime("%Y-%m-%dT%H:%M:%S")}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
