"""Transport benchmark: 640x480 RGB-D at 30 Hz between two processes over Zenoh on loopback.

A publisher process sends colour (BGR8 or JPEG) + depth (16UC1 or PNG) frames through the same
``ZenohBus`` and message code capture uses; this process receives them and measures, per frame,
the time from just before encoding to the decoded numpy image (so compression costs count),
frames lost, and throughput. Images are a real RGB-D frame (../shared/data/rgbd/slambook2-ch5),
shifted each frame so no two payloads are equal.

    .venv/bin/python bench/transport.py [--duration 10] [--fps 30] [--modes raw,compressed]

Prints a table and writes results/transport.json (+ transport.config.json beside it).
Target: median added latency < 2 ms raw on one host, nothing lost.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from schemas.images import color_array, color_msg, depth_array, depth_msg  # noqa: E402
from schemas.keys import decode_for_key  # noqa: E402
from schemas.messages import Header  # noqa: E402
from wayguide.bus import BusConfig, ZenohBus  # noqa: E402
from wayguide.config import write_effective  # noqa: E402

SHARED = Path(os.environ.get("WAYGUIDE_SHARED_DIR", REPO.parent / "shared"))
RGBD = SHARED / "data" / "rgbd" / "slambook2-ch5"
#: TUM layout: depth PNG in 1/5000 m.
TUM_DEPTH_UNITS_M = 1.0 / 5000.0
#: Subscribers connect before the publisher starts sending (zenoh routes settle in ~100 ms).
START_DELAY_S = 1.5
#: After the last frame, wait this long for stragglers before counting losses.
DRAIN_S = 1.0
TARGET_MEDIAN_MS = 2.0


def load_frame() -> tuple[np.ndarray, np.ndarray]:
    color = cv2.imread(str(RGBD / "rgb" / "1.000000.png"), cv2.IMREAD_COLOR)
    depth = cv2.imread(str(RGBD / "depth" / "1.000000.png"), cv2.IMREAD_UNCHANGED)
    if color is None or depth is None or depth.dtype != np.uint16:
        raise SystemExit(f"bench/transport: expected the RGB-D frame under {RGBD}")
    return cv2.resize(color, (640, 480)), cv2.resize(depth, (640, 480), interpolation=cv2.INTER_NEAREST)


def publisher(port: int, compress: bool, duration_s: float, fps: float) -> int:
    bus = ZenohBus(BusConfig(device="bench", connect=[f"tcp/127.0.0.1:{port}"], listen=["tcp/127.0.0.1:0"],
                             compress_images=compress))
    color0, depth0 = load_frame()
    time.sleep(START_DELAY_S)
    n = int(duration_s * fps)
    t0 = time.monotonic()
    for seq in range(n):
        due = t0 + seq / fps
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        shift = seq % 64
        color = np.roll(color0, shift, axis=1)
        depth = np.roll(depth0, shift, axis=1)
        stamp = time.time_ns()
        bus.publish("camera/front/color", color_msg(Header(seq, stamp, "bench"), color, compress))
        stamp = time.time_ns()
        bus.publish("camera/front/depth", depth_msg(Header(seq, stamp, "bench"), depth, TUM_DEPTH_UNITS_M, compress))
    time.sleep(DRAIN_S)
    bus.close()
    return 0


def run_mode(compress: bool, duration_s: float, fps: float) -> dict:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    bus = ZenohBus(BusConfig(device="bench", listen=[f"tcp/127.0.0.1:{port}"]))
    lock = threading.Lock()
    lat = {"color": [], "depth": []}
    seqs = {"color": set(), "depth": set()}
    nbytes = {"color": 0, "depth": 0}
    first_last = [None, None]

    def on_raw(key: str, payload: bytes) -> None:
        msg = decode_for_key(key, payload)
        arr = color_array(msg) if key.endswith("color") else depth_array(msg)
        now = time.time_ns()
        kind = "color" if key.endswith("color") else "depth"
        assert arr.shape[:2] == (480, 640)
        with lock:
            lat[kind].append((now - msg.header.stamp_ns) / 1e6)
            seqs[kind].add(msg.header.seq)
            nbytes[kind] += len(payload)
            t = time.monotonic()
            first_last[0] = first_last[0] or t
            first_last[1] = t

    bus.subscribe_raw("wayguide/bench/camera/front/*", on_raw)
    cmd = [sys.executable, __file__, "--role", "pub", "--port", str(port), "--duration", str(duration_s),
           "--fps", str(fps)] + (["--compress"] if compress else [])
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=duration_s + 60)
    bus.close()
    if proc.returncode != 0:
        raise SystemExit(f"publisher failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    n = int(duration_s * fps)
    span = (first_last[1] - first_last[0]) if first_last[0] else 0.0
    out = {"mode": "compressed" if compress else "raw", "frames_sent": n}
    for kind in ("color", "depth"):
        a = np.array(lat[kind]) if lat[kind] else np.array([np.nan])
        out[kind] = {"median_ms": round(float(np.median(a)), 3), "p99_ms": round(float(np.percentile(a, 99)), 3),
                     "max_ms": round(float(a.max()), 3), "lost": n - len(seqs[kind]),
                     "mean_kb": round(nbytes[kind] / max(1, len(seqs[kind])) / 1024, 1)}
    out["mb_per_s"] = round((nbytes["color"] + nbytes["depth"]) / 1e6 / span, 2) if span > 0 else None
    # Below the asked rate when encoding/decoding can't keep up (the publisher never sleeps then).
    out["achieved_fps"] = round((len(seqs["depth"]) - 1) / span, 1) if span > 0 else None
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--modes", default="raw,compressed")
    p.add_argument("--out", default=str(REPO / "results" / "transport.json"))
    p.add_argument("--role", choices=["bench", "pub"], default="bench", help=argparse.SUPPRESS)
    p.add_argument("--port", type=int, help=argparse.SUPPRESS)
    p.add_argument("--compress", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.role == "pub":
        return publisher(args.port, args.compress, args.duration, args.fps)
    results = []
    for mode in args.modes.split(","):
        results.append(run_mode(mode.strip() == "compressed", args.duration, args.fps))
    print(f"transport: 640x480 RGB-D @ {args.fps:g} Hz for {args.duration:g} s, two processes, loopback "
          f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    print(f"{'mode':<11} {'stream':<6} {'median ms':>9} {'p99 ms':>8} {'max ms':>8} {'lost':>5} {'KB/frame':>9} "
          f"{'MB/s':>7} {'fps':>6}")
    for r in results:
        for kind in ("color", "depth"):
            s = r[kind]
            print(f"{r['mode']:<11} {kind:<6} {s['median_ms']:>9.2f} {s['p99_ms']:>8.2f} {s['max_ms']:>8.2f} "
                  f"{s['lost']:>5} {s['mean_kb']:>9.1f} {r['mb_per_s'] if kind == 'color' else '':>7} "
                  f"{r['achieved_fps'] if kind == 'color' else '':>6}")
    raw = next((r for r in results if r["mode"] == "raw"), None)
    if raw:
        ok = max(raw["color"]["median_ms"], raw["depth"]["median_ms"]) < TARGET_MEDIAN_MS and \
            raw["color"]["lost"] == 0 and raw["depth"]["lost"] == 0
        print(f"target (raw: median < {TARGET_MEDIAN_MS} ms, nothing lost): {'met' if ok else 'NOT met'}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    doc = {"bench": "transport", "duration_s": args.duration, "fps": args.fps, "results": results,
           "host": {"cpus": os.cpu_count(), "load_average_1min": os.getloadavg()[0], "python": platform.python_version()},
           "target_median_ms_raw": TARGET_MEDIAN_MS}
    out.write_text(json.dumps(doc, indent=2) + "\n")
    write_effective(out.with_name(out.stem + ".config.json"), {"bench": vars(args)})
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
