#!/usr/bin/env python3
"""Where a stop-and-go walk's heading error accrues: while the walker stands or while they walk.

Runs the automatic odometry over one simulated walk with the default config (or ``--set``'s),
aligns the start as ``bench/odometry.py`` does, and splits the frames by the truth's walking
speed. For each part it prints the heading (yaw) error gained there, and that gain's share of the
final horizontal error (a yaw error gained at walked distance s turns the rest of the walk: its
lateral effect at the end is the angle times the distance still to walk). Per standing segment it
also prints how far the head turned (the simulated walker looks around), how many keyframes began
and how many earlier ones were taken again (revisit_keyframes).

    bench/odometry_stands.py stops 15 --out results/odometry_stands_stops15.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from odometry import WALKS, horizontal_final_error, parse_overrides, run_odometers  # noqa: E402  (bench/odometry.py)

#: The walker stands where the truth's distance grows slower than this (m/s): the simulated
#: stops walk goes at ~0.8-1.0 m/s and stands still with a head that sways by a few cm.
STANDING_MAX_SPEED_MPS = 0.05
#: (duration_s, simulator parameters) of bench/odometry.py's walks (the stops walk: the 90-m
#: hall for 270 s), and the duration of a scenario that is not one of them.
WALK_SETTINGS = {name: (duration_s, params) for name, duration_s, params in WALKS}
OTHER_WALK_DURATION_S = 48.0


def run_walk(scenario: str, seed: int, duration_s: float, overrides: dict | None = None,
             sim: dict | None = None) -> dict:
    """The automatic odometry over the walk (``bench/odometry.py``'s loop; ``sim``: simulator
    parameters over the walk's own), with its flow's own chain of poses (``T_w_prev``) and its
    keyframe and revisit counts after each frame."""
    import cv2

    from services.odometry.config import OdometryConfig
    from services.odometry.inputs import SimulatedWalk

    cv2.setNumThreads(1)
    src = SimulatedWalk(scenario, seed, duration_s, **{**WALK_SETTINGS.get(scenario, (None, {}))[1], **(sim or {})})
    chain, kf, rv = [], [], []

    def record(odos: dict) -> None:
        flow = odos["auto"].flow
        chain.append(flow.T_w_prev.copy())
        kf.append(flow.keyframes)
        rv.append(flow.revisits)

    ran = run_odometers(src, OdometryConfig(**(overrides or {})), ("auto",), record)
    if ran["crashed"]:
        raise RuntimeError(f"{scenario}:{seed}: the odometry crashed at {ran['crashed']['auto']}")
    return {"T": np.array(ran["poses"]["auto"]), "G": np.array(ran["truths"]), "t_s": np.array(ran["stamps_s"]),
            "dist_m": np.array(ran["distances_m"]), "chain": np.array(chain), "keyframes": np.array(kf),
            "revisits": np.array(rv)}


def yaw_error_rad(T: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Heading (yaw) error per frame of the poses ``T`` against the truth ``G`` (n x 4 x 4), the
    start aligned (the simulator's world is z up)."""
    from services.odometry import pose as se3

    Ta = (G[0] @ se3.inv(T[0])) @ T
    E = Ta[:, :3, :3] @ np.transpose(G[:, :3, :3], (0, 2, 1))
    return np.arctan2(E[:, 1, 0], E[:, 0, 0])


def head_yaw_rad(G: np.ndarray) -> np.ndarray:
    """The truth's heading per frame (unwrapped): the optical axis's direction in the z-up world."""
    fwd = G[:, :3, 2]
    return np.unwrap(np.arctan2(fwd[:, 1], fwd[:, 0]))


def standing(dist_m: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Frames where the walker stands (the truth's distance grows slower than STANDING_MAX_SPEED_MPS)."""
    return np.gradient(dist_m, t_s) < STANDING_MAX_SPEED_MPS


def segments_of(stand: np.ndarray) -> list[np.ndarray]:
    """The frame indices of each standing or walking segment (of at least two frames)."""
    edges = np.flatnonzero(np.diff(stand.astype(int))) + 1
    return [sg for sg in np.split(np.arange(len(stand)), edges) if len(sg) >= 2]


def split(run: dict) -> dict:
    """The stand / walk split of the heading error (pure: arrays in, numbers out)."""
    from services.odometry import pose as se3

    T, G, t, dist, kf = run["T"], run["G"], run["t_s"], run["dist_m"], run["keyframes"]
    rv = run.get("revisits", np.zeros(len(t), int))  # keyframes taken again (revisit_keyframes)
    Ta = (G[0] @ se3.inv(T[0])) @ T  # the start aligned
    yaw_err = yaw_error_rad(T, G)
    err = Ta[:, :3, 3] - G[:, :3, 3]
    head_yaw = head_yaw_rad(G)
    stand = standing(dist, t)
    d_yaw = np.diff(yaw_err)
    lateral = d_yaw * (dist[-1] - dist[1:])
    parts = {}
    for name, m in (("standing", stand[1:]), ("walking", ~stand[1:])):
        parts[name] = {"frames_share": float(m.mean()), "yaw_error_gain_deg": float(np.degrees(d_yaw[m].sum())),
                       "lateral_effect_at_end_m": float(lateral[m].sum()),
                       "position_error_moved_m": float(np.linalg.norm(np.diff(err, axis=0)[m].sum(0))),
                       "keyframes": int(np.diff(kf)[m].sum()), "revisits": int(np.diff(rv)[m].sum())}
    segments = []
    for sg in segments_of(stand):
        turn = np.degrees(head_yaw[sg] - head_yaw[sg[0]])
        segments.append({"kind": "stand" if stand[sg[0]] else "walk", "from_s": float(t[sg[0]] - t[0]),
                         "to_s": float(t[sg[-1]] - t[0]),
                         "yaw_error_gain_mdeg": float(np.degrees(yaw_err[sg[-1]] - yaw_err[sg[0]]) * 1e3),
                         "head_turn_range_deg": [float(turn.min()), float(turn.max())],
                         "keyframes": int(kf[sg[-1]] - kf[sg[0]]), "revisits": int(rv[sg[-1]] - rv[sg[0]])})
    final_h = horizontal_final_error(T, G)
    return {"gt_distance_m": float(dist[-1]), "final_horizontal_error_m": final_h,
            "drift_2d_pct": float(100.0 * final_h / dist[-1]) if dist[-1] > 0 else None,
            "final_yaw_error_deg": float(np.degrees(yaw_err[-1])), "parts": parts, "segments": segments}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("scenario")
    p.add_argument("seed", type=int)
    p.add_argument("--duration", type=float, default=None, help="seconds of the walk (default: the bench's)")
    p.add_argument("--out", required=True)
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override an [odometry] setting (repeatable), as bench/odometry.py's")
    a = p.parse_args(argv)
    duration_s = a.duration or WALK_SETTINGS.get(a.scenario, (OTHER_WALK_DURATION_S, {}))[0]
    overrides = parse_overrides(a.set)
    res = split(run_walk(a.scenario, a.seed, duration_s, overrides))
    drift = "no distance walked" if res["drift_2d_pct"] is None else f"{res['drift_2d_pct']:.2f} %"
    print(f"{a.scenario}:{a.seed}: {res['gt_distance_m']:.1f} m, final horizontal error "
          f"{res['final_horizontal_error_m']:.3f} m ({drift}), yaw error {res['final_yaw_error_deg']:+.3f} deg")
    print(f"{'part':>9} {'frames':>7} {'yaw gain deg':>12} {'lateral at end m':>16} {'keyframes':>9} {'revisits':>8}")
    for name, r in res["parts"].items():
        print(f"{name:>9} {r['frames_share'] * 100:6.0f}% {r['yaw_error_gain_deg']:+12.3f} "
              f"{r['lateral_effect_at_end_m']:+16.3f} {r['keyframes']:9d} {r['revisits']:8d}")
    for kind in ("stand", "walk"):
        g = [s["yaw_error_gain_mdeg"] for s in res["segments"] if s["kind"] == kind]
        k = [s["keyframes"] for s in res["segments"] if s["kind"] == kind]
        print(f"{kind} segments: {len(g)}, yaw error gain per segment sd {np.std(g):.0f} mdeg, "
              f"keyframes per segment median {np.median(k):.0f}")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"walk": f"{a.scenario}:{a.seed}", "duration_s": duration_s, "overrides": overrides,
                               **res}, indent=1) + "\n")
    from services.odometry.config import OdometryConfig
    from wayguide.config import effective_path_for, write_effective

    write_effective(effective_path_for(out), {"odometry": OdometryConfig(**overrides)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
