"""``wayguide eval crossroad --scenarios N --seed S --json OUT``: the decision on random crossings.

Each scenario (``scenarios.make_scenario``) runs for its duration at 10 steps per second: true
boxes of every vehicle in the front and the enabled side camera go through the *measured*
detector model (``detector_model.DetectorModel``: misses, jitter, false positives of the real
YOLOX-Nano by box size), then through the same ``CrossroadPipeline`` the node runs (tracker,
ranging, road recognition, camera switching, decision). The capture honours a camera switch
after ``CAMERA_SWITCH_S``.

Ground truth per step: the time until any vehicle enters the user's danger zone (|x| <= safety
margin along the road). A **false CROSS** is a step where the decision is CROSS and a vehicle
enters the zone within the crossing time (road width / walking speed); every one is listed with
its scenario, the vehicle and what the tracker believed. A **safe gap** is a stretch of at least
``MIN_GAP_S`` where no vehicle enters within crossing time + reaction margin + ``GAP_SLACK_S``;
it is *used* when the decision said CROSS at some point inside it.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from collections import defaultdict
from dataclasses import asdict
from pathlib import Path

import numpy as np

from services.crossroad.config import CrossroadConfig
from services.crossroad.detector_model import load_profile, models_for
from services.crossroad.pipeline import CrossroadPipeline
from services.crossroad.ranging import Intrinsics
from services.crossroad.scenarios import cameras, make_scenario, true_boxes
from wayguide.config import write_effective

log = logging.getLogger(__name__)

STEP_S = 0.1
CAMERA_SWITCH_S = 0.5
WARMUP_S = 3.0
MIN_GAP_S = 1.5
GAP_SLACK_S = 1.0
#: The D455 colour camera (640x480, fx 386 px).
FRONT_INTR = Intrinsics(640, 480, 386.0, 386.0, 320.0, 240.0)

#: Camera set-ups evaluated. ``webcam``: the paper's hardware (640x480 USB webcams, ~60 deg, the
#: simulator's WEBCAM), whole-frame letterbox at 10 Hz. ``hd_band``: 1280x720 webcams with a 50
#: deg lens, native tiles over the horizon band (one whole-frame + 4 tile passes ~ 200 ms on one
#: core, so the side camera runs at 5 Hz).
SETUPS: dict[str, dict] = {
    "webcam": dict(side_width=640, side_height=480, side_hfov_deg=60.0, tiling=False, side_period_s=0.1),
    "hd_band": dict(side_width=1280, side_height=720, side_hfov_deg=50.0, tiling=True,
                    tile_band_top=0.3, tile_band_bottom=0.7, side_period_s=0.2),
    # 1920x1080 with a 30 deg lens, one row of 6 native tiles over the horizon band + the whole
    # frame: ~7 x 41 ms = ~0.29 s per side frame on one core, so 0.3 s per side frame and a
    # staleness limit of 0.35 s.
    "tele_band": dict(side_width=1920, side_height=1080, side_hfov_deg=30.0, tiling=True,
                      tile_band_top=0.35, tile_band_bottom=0.65, side_period_s=0.3, stale_s=0.35),
}


def _config_for(sc, setup: dict, base: CrossroadConfig | None = None) -> CrossroadConfig:
    cfg = CrossroadConfig(**(asdict(base) if base else {}))
    cfg.road_width_m = sc.road_width_m
    cfg.lanes = sc.lanes
    cfg.kerb_offset_m = sc.kerb_offset_m
    cfg.speed_limit_kmh = sc.speed_limit_kmh
    cfg.road_one_way = not sc.two_way  # what the user / a map says, like the width and the limit
    cfg.speak = False
    for k in ("side_width", "side_height", "side_hfov_deg", "tiling", "tile_band_top", "tile_band_bottom",
              "stale_s"):
        if k in setup:
            setattr(cfg, k, setup[k])
    return cfg


def run_scenario(seed: int, profile: dict, setup: dict, base: CrossroadConfig | None = None,
                 duration_s: float = 30.0) -> dict:
    sc = make_scenario(seed, duration_s)
    cfg = _config_for(sc, setup, base)
    side_intr = Intrinsics.from_fov(cfg.side_width, cfg.side_height, cfg.side_hfov_deg)
    pipe = CrossroadPipeline(cfg, profile, {"front": FRONT_INTR, "left": side_intr, "right": side_intr})
    cams = cameras(FRONT_INTR, side_intr, side_tiled=cfg.tiling)
    rng = np.random.default_rng([seed, 11])
    models = {
        "front": models_for(profile, FRONT_INTR.width, FRONT_INTR.height, False, rng),
        "left": models_for(profile, side_intr.width, side_intr.height, cfg.tiling, rng, cfg.tile_band()),
        "right": models_for(profile, side_intr.width, side_intr.height, cfg.tiling, rng, cfg.tile_band()),
    }
    ct = cfg.decision().crossing_time_s()
    need_safe = ct + cfg.reaction_margin_s + GAP_SLACK_S
    margin = cfg.safety_margin_m
    enabled, pending = "none", None
    side_period = float(setup.get("side_period_s", 0.1))
    next_side = 0.0
    steps = []
    false_cross, near_miss = [], []
    n = int(round(sc.duration_s / STEP_S))
    for k in range(n):
        t = k * STEP_S
        dets = [(c, s, b) for c, s, b, _ in models["front"].detect(true_boxes(sc.vehicles, t, cams["front"]))]
        pipe.on_front(t, dets)
        if enabled in ("left", "right") and t + 1e-9 >= next_side:
            side = [(c, s, b) for c, s, b, _ in models[enabled].detect(true_boxes(sc.vehicles, t, cams[enabled]))]
            pipe.on_side(enabled, t, side)
            next_side = t + side_period
        out = pipe.step(t)
        want = out.wanted_camera
        if want != enabled and (pending is None or pending[0] != want):
            pending = (want, t + CAMERA_SWITCH_S)
            if enabled != "none":
                enabled = "none"  # the old camera stops at once; the new one starts later
        if pending is not None and t >= pending[1]:
            enabled, pending = pending[0], None
        tz, vid = sc.min_time_to_zone(t, margin)
        steps.append((t, out.decision, tz))
        if out.decision == "CROSS" and tz < ct + cfg.reaction_margin_s:
            v = next(x for x in sc.vehicles if x.vid == vid)
            est = [(tr.track_id, round(e.distance_m or -1, 1), None if e.speed_mps is None else round(e.speed_mps, 1),
                    None if e.time_to_margin_low_s is None else round(e.time_to_margin_low_s, 1))
                   for tr, e in pipe.side_estimates.get(out.wanted_camera, [])]
            case = {
                "seed": seed, "t_s": round(t, 2), "road_type": sc.road_type, "crossing_time_s": round(ct, 2),
                "vehicle": {"id": v.vid, "class": v.class_name, "lane": v.lane,
                            "speed_kmh": round(abs(v.speed_mps) * 3.6, 1),
                            "from": "left" if v.speed_mps > 0 else "right",
                            "x_front_m": round(v.x_front(t), 1)},
                "time_to_zone_s": round(tz, 2), "reason": out.reason, "camera": out.wanted_camera,
                "camera_enabled": enabled, "tracks": est,
            }
            (false_cross if tz < ct else near_miss).append(case)
    # Safe gaps.
    gaps, cur = [], None
    for t, dec, tz in steps:
        safe = t >= WARMUP_S and tz >= need_safe
        if safe:
            if cur is None:
                cur = [t, t, False]
            cur[1] = t
            cur[2] = cur[2] or dec == "CROSS"
        elif cur is not None:
            gaps.append(cur)
            cur = None
    if cur is not None:
        gaps.append(cur)
    gaps = [g for g in gaps if g[1] - g[0] >= MIN_GAP_S]
    counted = [(t, d) for t, d, _ in steps if t >= WARMUP_S]
    counts = defaultdict(int)
    for _, d in counted:
        counts[d] += 1
    return {
        "seed": seed, "road_type": sc.road_type, "lanes": sc.lanes, "speed_limit_kmh": sc.speed_limit_kmh,
        "two_way": sc.two_way, "stopped": sc.stopped, "vehicles": len(sc.vehicles),
        "crossing_time_s": ct, "sight_needed_m": cfg.decision().sight_needed_m(),
        "reliable_range_m": pipe.reliable_range("left"),
        "steps": len(counted), "decisions": dict(counts),
        "false_cross": false_cross, "near_miss": near_miss,
        "safe_gaps": len(gaps), "safe_gaps_used": sum(1 for g in gaps if g[2]),
    }


def summarize(results: list[dict]) -> dict:
    steps = sum(r["steps"] for r in results)
    dec = defaultdict(int)
    for r in results:
        for k, v in r["decisions"].items():
            dec[k] += v
    gaps = sum(r["safe_gaps"] for r in results)
    used = sum(r["safe_gaps_used"] for r in results)
    per_type: dict[str, dict] = {}
    for r in results:
        p = per_type.setdefault(r["road_type"], {"scenarios": 0, "steps": 0, "unknown": 0, "cross": 0,
                                                  "safe_gaps": 0, "safe_gaps_used": 0, "false_cross": 0})
        p["scenarios"] += 1
        p["steps"] += r["steps"]
        p["unknown"] += r["decisions"].get("UNKNOWN", 0)
        p["cross"] += r["decisions"].get("CROSS", 0)
        p["safe_gaps"] += r["safe_gaps"]
        p["safe_gaps_used"] += r["safe_gaps_used"]
        p["false_cross"] += len(r["false_cross"])
    for p in per_type.values():
        p["unknown_pct"] = round(100.0 * p["unknown"] / max(1, p["steps"]), 1)
        p["safe_gaps_used_pct"] = round(100.0 * p["safe_gaps_used"] / p["safe_gaps"], 1) if p["safe_gaps"] else None
    false_cross = [c for r in results for c in r["false_cross"]]
    near = [c for r in results for c in r["near_miss"]]
    return {
        "scenarios": len(results),
        "steps": steps,
        "false_cross": len(false_cross),
        "false_cross_scenarios": len({c["seed"] for c in false_cross}),
        "false_cross_cases": false_cross,
        "near_miss_cross": len(near),
        "near_miss_cases": near[:50],
        "safe_gaps": gaps,
        "safe_gaps_used": used,
        "safe_gaps_used_pct": round(100.0 * used / gaps, 1) if gaps else None,
        "unknown_pct": round(100.0 * dec.get("UNKNOWN", 0) / max(1, steps), 1),
        "decision_pct": {k: round(100.0 * v / max(1, steps), 1) for k, v in sorted(dec.items())},
        "per_road_type": dict(sorted(per_type.items())),
    }


def _run_one(args) -> dict:
    seed, profile, setup, base = args
    return run_scenario(seed, profile, setup, base)


def evaluate(n: int, seed: int, setup_name: str = "webcam", profile_path: str | None = None,
             base: CrossroadConfig | None = None, jobs: int = 1) -> dict:
    profile = load_profile(profile_path)
    setup = SETUPS[setup_name]
    t0 = time.perf_counter()
    work = [(seed + i, profile, setup, base) for i in range(n)]
    if jobs > 1:
        import multiprocessing

        with multiprocessing.get_context("fork").Pool(jobs) as pool:
            results = pool.map(_run_one, work, chunksize=8)
    else:
        results = [_run_one(w) for w in work]
    out = summarize(results)
    out.update({"setup": setup_name, "setup_params": setup, "seed": seed,
                "wall_s": round(time.perf_counter() - t0, 1),
                "reliable_range_side_m": round(results[0]["reliable_range_m"], 1) if results else None,
                "profile": {"model": profile.get("model"), "method": profile.get("method")}})
    return out


def format_summary(s: dict) -> str:
    lines = [f"setup {s['setup']}: {s['scenarios']} scenarios, {s['steps']} decision steps, "
             f"side camera reliable range for a car {s['reliable_range_side_m']} m",
             f"  false CROSS (vehicle within crossing time): {s['false_cross']} "
             f"in {s['false_cross_scenarios']} scenarios; within crossing time + reaction margin: "
             f"{s['near_miss_cross']}",
             f"  safe gaps used: {s['safe_gaps_used']}/{s['safe_gaps']} ({s['safe_gaps_used_pct']}%)  "
             f"UNKNOWN {s['unknown_pct']}%  decisions {s['decision_pct']}",
             f"  {'road type':<34} {'n':>4} {'UNKNOWN%':>9} {'gaps used':>12}"]
    for name, p in s["per_road_type"].items():
        used = f"{p['safe_gaps_used']}/{p['safe_gaps']}"
        lines.append(f"  {name:<34} {p['scenarios']:>4} {p['unknown_pct']:>9} {used:>12}")
    for c in s["false_cross_cases"]:
        lines.append(f"  FALSE CROSS {json.dumps(c)}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from wayguide.logs import setup_logging

    ap = argparse.ArgumentParser(prog="wayguide eval crossroad", description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--setup", choices=sorted(SETUPS), default="webcam")
    ap.add_argument("--profile", default=None, help="detector profile JSON (default: the measured one)")
    ap.add_argument("--tracker", choices=["bytetrack", "nearest_x"], default=None)
    ap.add_argument("--ranging", choices=["pinhole", "paper_area"], default=None)
    ap.add_argument("--jobs", type=int, default=1, help="worker processes")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    setup_logging()
    base = CrossroadConfig()
    if args.tracker:
        base.tracker = args.tracker
    if args.ranging:
        base.ranging = args.ranging
    s = evaluate(args.scenarios, args.seed, args.setup, args.profile, base, args.jobs)
    print(format_summary(s))
    if args.json:
        p = Path(args.json)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(s, indent=1, default=str) + "\n")
        write_effective(p.with_name(p.stem + ".config.json"), {"crossroad": base, "setup": SETUPS[args.setup]})
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
