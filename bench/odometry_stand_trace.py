#!/usr/bin/env python3
"""A stop-and-go walk traced frame by frame: the heading error of the flow's own chain of poses
(``FlowOdometry.T_w_prev``) and of the odometer's output, per standing and walking segment, with
the keyframes made and taken again and the chain's jump at each keyframe taken again.

Where ``bench/odometry_stands.py`` says how much heading error a walk's stands gain, this says
when within a stand it is gained (``--stand FROM_S TO_S`` prints every 6th frame of that span:
the head's turn and pitch and the error). It found that a stand's error builds up inside one
keyframe's life (the chained flow's drift), not at its new keyframes (services/odometry/README.md,
"The stands' heading error is the chained flow's drift").

    bench/odometry_stand_trace.py stops 26 --duration 45 --set keyframe_tracking=true
    bench/odometry_stand_trace.py stops 26 --duration 45 --sim calib_error_frac=0 --stand 30.8 41.5
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from odometry import parse_overrides, parse_sim_params  # noqa: E402  (bench/odometry.py)
from odometry_stands import (OTHER_WALK_DURATION_S, WALK_SETTINGS, head_yaw_rad, run_walk, segments_of,  # noqa: E402
                             standing, yaw_error_rad)

#: --stand prints one frame in this many (every 0.2 s at 30 Hz).
STAND_PRINT_EVERY = 6


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("scenario")
    p.add_argument("seed", type=int)
    p.add_argument("--duration", type=float, default=None, help="seconds of the walk (default: the bench's)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="an [odometry] setting")
    p.add_argument("--sim", action="append", default=[], metavar="NAME=VALUE", help="a simulator parameter")
    p.add_argument("--stand", nargs=2, type=float, metavar=("FROM_S", "TO_S"), help="print this span frame by frame")
    a = p.parse_args(argv)
    duration_s = a.duration or WALK_SETTINGS.get(a.scenario, (OTHER_WALK_DURATION_S, {}))[0]
    r = run_walk(a.scenario, a.seed, duration_s, parse_overrides(a.set), parse_sim_params(a.sim))
    t = r["t_s"] - r["t_s"][0]
    y_out, y_chain = (np.degrees(yaw_error_rad(T, r["G"])) * 1e3 for T in (r["T"], r["chain"]))
    head_deg = np.degrees(head_yaw_rad(r["G"]))
    pitch_deg = np.degrees(np.arcsin(np.clip(r["G"][:, 2, 2], -1.0, 1.0)))  # the optical axis's rise
    stand = standing(r["dist_m"], r["t_s"])
    kf, rv = r["keyframes"], r["revisits"]
    print(f"{a.scenario}:{a.seed}, {duration_s:.0f} s; heading error gained per segment (mdeg)")
    for sg in segments_of(stand):
        i, j = sg[0], sg[-1]
        jumps = " ".join(f"{y_chain[k] - y_chain[k - 1]:+.0f}" for k in sg[1:][np.diff(rv[sg]) > 0])
        print(f"  {'stand' if stand[i] else 'walk '} {t[i]:6.1f}-{t[j]:6.1f} s  output {y_out[j] - y_out[i]:+5.0f}  "
              f"chain {y_chain[j] - y_chain[i]:+5.0f}  new keyframes {kf[j] - kf[i]:2d}  taken again {rv[j] - rv[i]:2d}  "
              f"head {head_deg[sg].min() - head_deg[i]:+.0f}..{head_deg[sg].max() - head_deg[i]:+.0f} deg"
              + (f"  chain's jumps where taken again: {jumps}" if jumps else ""))
    if a.stand:
        sel = np.flatnonzero((t >= a.stand[0]) & (t <= a.stand[1]))
        if len(sel) == 0:
            print(f"no frames in {a.stand[0]}-{a.stand[1]} s")
            return 1
        k0 = sel[0]
        for k in sel[::STAND_PRINT_EVERY]:
            print(f"  {t[k]:6.2f} s  head {head_deg[k] - head_deg[k0]:+6.1f}  pitch {pitch_deg[k]:+5.1f} deg  "
                  f"chain's error {y_chain[k] - y_chain[k0]:+5.0f} mdeg  keyframes {kf[k]}  taken again {rv[k]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
