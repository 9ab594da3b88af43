"""Odometry benchmark: every method and the automatic choice on simulated walks, and the real
slambook2 frames pair by pair.

    .venv/bin/python bench/odometry.py [--seeds 0,1,2,3,4] [--jobs 2] [--quick]

Walks (one per scenario, seed = the list's seed in order): corridor, street, crowd, turns, stops,
each rendered once in-process by ``services.capture.sim.Simulator`` and fed to all methods in the
same pass. Parameters were tuned on seeds 100 and up; the default report uses seeds 0-4, which
were not looked at while tuning. Writes ``results/odometry.json`` (and the effective config next
to it). Timings are per frame of the odometry alone (not the simulator's rendering), on a shared
machine: read them as indicative.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from services.odometry.config import METHODS, OdometryConfig  # noqa: E402
from services.odometry.evaluate import metrics, run, table  # noqa: E402

#: (scenario, duration_s, simulator parameters): at least 50 m of walking each (the street's route
#: slows at its kerbs and crossings: 52 s gave 49.8 m on seed 2, 54 s 48.8 m on seed 5, so 58 s).
#: "stops" alternates 8-15 s stands with 2-4 m walks (~3 m per 14 s): 50 m takes ~250-270 s and a
#: hall longer than the scenario's default 40 m, hence 90 m and 270 s (52.8 m on seed 0). The order
#: (and so each walk's seed) is the one of earlier results; the longest comes first, which keeps
#: the worker pool busy.
WALKS = [("stops", 270.0, {"length_m": 90.0}), ("corridor", 48.0, {}), ("street", 58.0, {}), ("crowd", 48.0, {}),
         ("turns", 48.0, {})]
#: Walks shorter than this are flagged in the table and the JSON (the issue asks for >= 50 m).
MIN_WALK_M = 50.0
QUICK_DURATION_S = 15.0


def horizontal_final_error(est, gt) -> float:
    """Final horizontal error with the start aligned, horizontal = perpendicular to the truth's gravity."""
    from services.odometry import pose as se3

    A = gt[0] @ se3.inv(est[0])
    e = (A @ est[-1])[:3, 3] - gt[-1][:3, 3]
    up = np.array([0.0, 0.0, 1.0])  # the simulator's world is z up
    return float(np.linalg.norm(e - up * (e @ up)))


def run_odometers(src, cfg: OdometryConfig, methods: tuple[str, ...], on_frame=None) -> dict:
    """Every frame of the walk ``src`` fed to one ``Odometer`` per method (one rendering for all).

    Returns the frames' stamps (s), truths and walked distances (m), and per method the poses,
    the ms per frame, the last estimate, the odometer itself, and the crash (a crash is a result of
    the benchmark: recorded, not hidden; the method's pose is held from there). ``on_frame(odos)``,
    when given, is called after each frame (what a caller records per frame besides the pose)."""
    from services.odometry.fusion import Odometer

    odos = {m: Odometer(src.intrinsics, cfg, m) for m in methods}
    poses = {m: [] for m in methods}
    ms = {m: [] for m in methods}
    last = {}
    crashed: dict[str, str] = {}
    stamps, gts, dists = [], [], []
    for f in src.frames():
        stamps.append(f.stamp_ns * 1e-9)
        gts.append(f.truth)
        dists.append(f.truth_distance_m or 0.0)
        for m in methods:
            if m in crashed:
                poses[m].append(poses[m][-1] if poses[m] else np.eye(4))
                continue
            try:
                e = odos[m].process(f.color_bgr, f.depth_m, f.stamp_ns, f.imu)
            except Exception as exc:  # recorded in the result, see above
                crashed[m] = f"frame {f.seq}: {type(exc).__name__}: {exc}"
                poses[m].append(poses[m][-1] if poses[m] else np.eye(4))
                continue
            poses[m].append(e.T_w_c)
            ms[m].append(e.ms)
            last[m] = e
        if on_frame is not None:
            on_frame(odos)
    return {"stamps_s": stamps, "truths": gts, "distances_m": dists, "poses": poses, "ms": ms, "last": last,
            "odometers": odos, "crashed": crashed}


def one_walk(job: tuple[str, int, float, tuple[str, ...], dict]) -> dict:
    from services.odometry.inputs import SimulatedWalk

    import cv2

    cv2.setNumThreads(1)  # the target is "one core": OpenCV's own threads would blur that
    scenario, seed, duration, methods, params, overrides = job
    t0 = time.time()
    src = SimulatedWalk(scenario, seed, duration, **params)
    ran = run_odometers(src, OdometryConfig(**overrides), methods)
    stamps, gts, poses, ms, last = ran["stamps_s"], ran["truths"], ran["poses"], ran["ms"], ran["last"]
    odos, crashed = ran["odometers"], ran["crashed"]
    dist = ran["distances_m"][-1] if stamps else 0.0
    rows = []
    for m in methods:
        r = {"walk": f"{scenario}:{seed}", "method": m, "frames": len(stamps), "gt_distance_m": dist,
             "short_walk": dist < MIN_WALK_M}
        if m in crashed:
            r["crashed"] = crashed[m]
        r.update(metrics(stamps, poses[m], stamps, gts))
        r.pop("pairs", None)
        est_d = last[m].distance_m if m in last else 0.0
        r["distance_m"] = est_d
        r["distance_error_pct"] = 100.0 * abs(est_d - dist) / dist if dist > 0 else None
        r["drift_pct"] = 100.0 * r["final_error_m"] / dist if dist > 0 else None
        r["drift_2d_pct"] = 100.0 * horizontal_final_error(poses[m], gts) / dist if dist > 0 else None
        t = np.asarray(ms[m][1:] or [0.0])
        r["ms_per_frame_median"] = float(np.median(t))
        r["ms_per_frame_p99"] = float(np.percentile(t, 99))
        r["fps"] = float(1000.0 / max(float(np.mean(t)), 1e-6))
        r["methods_chosen"] = dict(odos[m].chosen)
        r["invalid_frames"] = odos[m].invalid
        summary = odos[m].summary()
        r["wall_heading"] = summary["wall_heading"]
        # until the gate first refuses a consensus, gyro_rotation_consensus changes nothing: a
        # walk with none refused is the same walk with the option on or off
        r["gyro_gate"] = summary["gyro_gate"]
        # likewise skip_refused_cells: a walk with no keyframe skipping is the same either way
        r["refused_cells"] = summary["refused_cells"]
        # and revisit_keyframes: a walk with none taken again is the same either way
        r["keyframe_revisits"] = summary["keyframe_revisits"]
        r["self_calibration"] = summary["self_calibration"]
        if r["self_calibration"] is not None:  # what the estimate should have found
            true_k, told_k = src.sim.true_intrinsics["front"], src.intrinsics
            r["self_calibration"]["true_offset_px"] = [
                round(float(getattr(true_k, n) - getattr(told_k, n)), 3) for n in ("fx_px", "fy_px", "cx_px", "cy_px")]
        rows.append(r)
    print(f"  {scenario}:{seed} {len(stamps)} frames, {dist:.1f} m, {time.time() - t0:.0f} s", flush=True)
    return {"walk": f"{scenario}:{seed}", "rows": rows}


def parse_assignments(items: list[str], defaults, flag: str, what: str) -> dict:
    """``name=value`` pairs into fields of the dataclass instance ``defaults``, typed like theirs."""
    import dataclasses

    from wayguide.errors import ConfigError

    names = {f.name for f in dataclasses.fields(defaults)}
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name not in names:
            raise ConfigError(f"{flag}: expected NAME=VALUE with NAME {what}, got {item!r}")
        kind = type(getattr(defaults, name))
        out[name] = (value.lower() in ("1", "true", "yes")) if kind is bool else kind(value)
    return out


def parse_overrides(items: list[str]) -> dict:
    """``--set``: OdometryConfig fields (validated)."""
    out = parse_assignments(items, OdometryConfig(), "--set", "an [odometry] setting")
    OdometryConfig(**out).validate()
    return out


def parse_sim_params(items: list[str]) -> dict:
    """``--sim``: simulator parameters (SimParams fields) and scenario parameters (e.g.
    ``facade_bend_deg``; a walk whose scenario has no such parameter is an error there)."""
    import dataclasses

    from services.capture.sim.scenarios import SCENARIOS
    from services.capture.sim.simulator import SimParams

    scene = {k: v for spec in SCENARIOS.values() for k, v in spec.defaults.items() if isinstance(v, (bool, int, float, str))}
    fields = {f.name: getattr(SimParams(), f.name) for f in dataclasses.fields(SimParams)}
    Both = dataclasses.make_dataclass("SimOrScene", [(k, type(v), v) for k, v in {**scene, **fields}.items()])
    return parse_assignments(items, Both(), "--sim", "a simulator or scenario parameter")


def slambook(overrides: dict | None = None) -> dict:
    overrides = overrides or {}
    from services.odometry.inputs import TumFolder

    folder = Path(__import__("os").environ.get("WAYGUIDE_SHARED_DIR", REPO.parent / "shared")) / "data/rgbd/slambook2-ch5"
    out = {}
    for m in ("auto", "flow"):
        res = run(TumFolder(folder), OdometryConfig(**overrides), m)
        out[m] = {k: res["summary"][k] for k in ("pairs", "rpe_trans_m", "rpe_rot_deg", "rpe_trans_max_m",
                                                   "rpe_rot_max_deg", "ate_m", "ms_per_frame_median")}
    return out


WALK_COLUMNS = [("walk", "walk", ""), ("method", "method", ""), ("gt_distance_m", "dist_m", ".1f"),
                ("ate_m", "ate_m", ".3f"), ("rpe_trans_m", "rpe_m", ".4f"), ("rpe_rot_deg", "rpe_deg", ".3f"),
                ("drift_pct", "drift_%", ".2f"), ("drift_2d_pct", "drift2d_%", ".2f"),
                ("distance_error_pct", "dist_err_%", ".2f"), ("ms_per_frame_median", "ms_med", ".1f"),
                ("ms_per_frame_p99", "ms_p99", ".1f"), ("invalid_frames", "invalid", "d")]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="0,1,2,3,4", help="one seed per walk, in the order of the walks")
    p.add_argument("--every-seed", action="store_true",
                   help="run every walk with every seed (a distribution of drift rather than one walk each)")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--quick", action="store_true", help=f"{QUICK_DURATION_S:.0f} s walks (for tuning)")
    p.add_argument("--walks", default=",".join(w for w, *_ in WALKS))
    p.add_argument("--methods", default=",".join(METHODS), help="subset of the methods (fresh-seed checks)")
    p.add_argument("--no-slambook", action="store_true", help="skip the real slambook2 pairs")
    p.add_argument("--out", default=str(REPO / "results" / "odometry.json"))
    p.add_argument("--sim", action="append", default=[], metavar="NAME=VALUE",
                   help="a simulator parameter for every walk (sensitivity: e.g. calib_error_frac=0)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override an [odometry] setting (sweeps on the tuning seeds); in the effective config")
    args = p.parse_args(argv)
    overrides = parse_overrides(args.set)
    sim_params = parse_sim_params(args.sim)
    methods = tuple(m for m in METHODS if m in args.methods.split(","))
    seeds = [int(s) for s in args.seeds.split(",")]
    chosen = [w for w in WALKS if w[0] in args.walks.split(",")]
    pairs = ([(w, s_) for w in chosen for s_ in seeds] if args.every_seed
             else [(w, seeds[i % len(seeds)]) for i, w in enumerate(chosen)])
    jobs = [(name, seed, QUICK_DURATION_S if args.quick else dur, methods, {**params, **sim_params}, overrides)
            for (name, dur, params), seed in pairs]
    print(f"odometry bench: {len(jobs)} walks {[f'{a}:{b}' for a, b, *_ in jobs]}, methods {list(methods)}", flush=True)
    t0 = time.time()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    walks = []

    def keep(w: dict) -> None:
        # written after every walk (marked partial), so a run cut short still leaves its walks
        walks.append(w)
        partial = {"seeds": seeds, "partial": True, "walks_done": [x["walk"] for x in walks],
                   "walks": [r for x in walks for r in x["rows"]]}
        out.write_text(json.dumps(partial, indent=2, default=float) + "\n")

    if args.jobs > 1:
        with mp.get_context("spawn").Pool(args.jobs) as pool:
            for w in pool.imap_unordered(one_walk, jobs):
                keep(w)
    else:
        for j in jobs:
            keep(one_walk(j))
    order = {f"{a}:{b}": i for i, (a, b, *_) in enumerate(jobs)}
    walks.sort(key=lambda w: order[w["walk"]])
    rows = [r for w in walks for r in w["rows"]]
    for m in methods:
        print(f"\n== {m} ==")
        print(table([r for r in rows if r["method"] == m], WALK_COLUMNS))
    auto = [r for r in rows if r["method"] == "auto"]
    print("\nauto, methods chosen per walk:")
    for r in auto:
        print(f"  {r['walk']}: {r['methods_chosen']}")
    summary = {}
    for m in methods:
        rs = [r for r in rows if r["method"] == m]
        summary[m] = {
            "distance_error_pct_max": max(r["distance_error_pct"] for r in rs),
            "drift_pct_max": max(r["drift_pct"] for r in rs),
            "drift_2d_pct_max": max(r["drift_2d_pct"] for r in rs),
            # one walk's drift is mostly where a random walk of the heading ended: over many
            # walks these say more than the maximum
            "drift_pct_median": float(np.median([r["drift_pct"] for r in rs])),
            "drift_pct_p90": float(np.percentile([r["drift_pct"] for r in rs], 90)),
            "walks_drift_under_1pct": f"{sum(r['drift_pct'] < 1.0 for r in rs)}/{len(rs)}",
            "distance_error_pct_median": float(np.median([r["distance_error_pct"] for r in rs])),
            "ms_per_frame_median": float(np.median([r["ms_per_frame_median"] for r in rs])),
            "ms_per_frame_p99_max": max(r["ms_per_frame_p99"] for r in rs),
            "crashed": [r["walk"] for r in rs if "crashed" in r],
            "short_walks": [f"{r['walk']} ({r['gt_distance_m']:.1f} m)" for r in rs if r["short_walk"]],
        }
    print("\nsummary (max over walks):")
    short = summary[methods[0]]["short_walks"]
    if short:
        print(f"walks shorter than {MIN_WALK_M:.0f} m: {short}")
    print(table([{"method": m, **v} for m, v in summary.items()],
                [("method", "method", ""), ("distance_error_pct_max", "dist_err_%", ".2f"),
                 ("drift_pct_max", "drift_%", ".2f"), ("drift_2d_pct_max", "drift2d_%", ".2f"),
                 ("drift_pct_median", "drift_med_%", ".2f"), ("drift_pct_p90", "drift_p90_%", ".2f"),
                 ("walks_drift_under_1pct", "under_1%", ""),
                 ("ms_per_frame_median", "ms_med", ".1f"), ("ms_per_frame_p99_max", "ms_p99", ".1f")]))
    sb = {} if args.no_slambook else slambook(overrides)
    if sb:
        print("\nslambook2-ch5 (real Kinect-style frames, 0.2-0.7 m / up to 25 deg apart), RPE per consecutive pair:")
        print(table([{"pair": p_["pair"], "auto_m": p_["trans_m"], "auto_deg": p_["rot_deg"],
                      "flow_m": q["trans_m"], "flow_deg": q["rot_deg"]}
                     for p_, q in zip(sb["auto"]["pairs"], sb["flow"]["pairs"])],
                    [("pair", "pair", ""), ("auto_m", "auto_m", ".4f"), ("auto_deg", "auto_deg", ".3f"),
                     ("flow_m", "flow_m", ".4f"), ("flow_deg", "flow_deg", ".3f")]))
    result = {"seeds": seeds, "every_seed": args.every_seed, "partial": False, "overrides": overrides, "sim_params": sim_params,
              "tuned_on": "seeds 100 and up (never the reported ones)", "quick": args.quick,
              "walks": rows, "summary": summary, "slambook2": sb, "wall_s": time.time() - t0,
              "note": "ms per frame measured on a shared 2-core machine with other jobs running: indicative"}
    out.write_text(json.dumps(result, indent=2, default=float) + "\n")
    from wayguide.config import effective_path_for, write_effective

    write_effective(effective_path_for(out), {"odometry": OdometryConfig(**overrides)})
    print(f"\nwrote {out} ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    from wayguide.node import entry_point

    sys.exit(entry_point(main)())
