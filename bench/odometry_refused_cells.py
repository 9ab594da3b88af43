#!/usr/bin/env python3
"""What the cells that ``skip_refused_cells`` judges are, by the simulator's labels.

For one simulated walk, at every new keyframe, each image cell where at least
``REFUSED_CELL_MIN_POINTS`` tracks with depth were refused since the last keyframe (the outer
ring left out, as the rule does) is written with its counts (refused tracks, the mean size and
the coherence of their image offsets, the mean depth offset in sigmas and its coherence), whether
the rule marked it, and the share of its pixels on people. The table compares the cells mostly on
people with those with no person pixel: what tells a body from a static surface.

    bench/odometry_refused_cells.py stops 10 --duration 62 --out results/odometry_refcells_labels_stops10.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from odometry import WALKS  # noqa: E402  (bench/odometry.py)

#: A cell is "a person's" when more than this share of its pixels are on a person.
PERSON_CELL_SHARE = 0.5
#: The simulator's parameters of bench/odometry.py's walks (the stops walk: the 90-m hall).
WALK_PARAMS = {name: params for name, _, params in WALKS}


def cells_at_keyframes(scenario: str, seed: int, duration_s: float) -> tuple[list[dict], dict]:
    import cv2

    from services.odometry import flow as fl
    from services.odometry.config import OdometryConfig
    from services.odometry.fusion import Odometer
    from services.odometry.inputs import SimulatedWalk

    cv2.setNumThreads(1)
    src = SimulatedWalk(scenario, seed, duration_s, **WALK_PARAMS.get(scenario, {}))
    tags = np.array(["none"] + [p.tag for p in src.sim.world.prims])
    odo = Odometer(src.intrinsics, OdometryConfig(skip_refused_cells=True), "auto")
    flow = odo.flow
    labels_now: list[np.ndarray] = []
    rows: list[dict] = []
    new_keyframe = flow._new_keyframe

    def judged(gray, depth, stamp_ns, keep, carry=False):
        if flow.refused_since_kf is not None and labels_now:
            n_ref = flow.refused_since_kf
            n_z, s_dz, s_adz = flow.refused_depth_sigmas
            sx, sy, s_len = flow.refused_offset_px
            cell = fl.REFUSED_CELL_PX
            inside = fl.refused_cells_inside(*gray.shape)
            judged = (n_ref >= fl.REFUSED_CELL_MIN_POINTS) & (n_z >= fl.REFUSED_CELL_MIN_POINTS) & inside
            for r, c in np.argwhere(judged):
                t = tags[labels_now[-1][r * cell:(r + 1) * cell, c * cell:(c + 1) * cell]]
                rows.append({"stamp_s": stamp_ns * 1e-9, "cell": [int(r), int(c)], "refused": int(n_ref[r, c]),
                             "offset_px": float(s_len[r, c] / n_ref[r, c]),
                             "offset_coherence": float(np.hypot(sx[r, c], sy[r, c]) / max(s_len[r, c], 1e-9)),
                             "depth_offset_sigmas": float(s_dz[r, c] / n_z[r, c]),
                             "depth_coherence": float(abs(s_dz[r, c]) / max(s_adz[r, c], 1e-9)),
                             "marked": bool(flow.refused_until_ns[r, c] > stamp_ns),
                             "person_share": float(np.mean(t == "person"))})
        return new_keyframe(gray, depth, stamp_ns, keep, carry)

    flow._new_keyframe = judged  # this benchmark's probe: the odometry itself is unchanged
    for f in src.sim.frames(keep_labels=True):
        labels_now[:] = [f.labels]
        imu = [(int(s), tuple(a), tuple(g)) for s, a, g in f.imu]
        odo.process(f.color_bgr, f.depth_mm.astype(np.float32) * np.float32(src.depth_units_m), int(f.stamp_ns), imu)
    return rows, {"keyframes": flow.keyframes, "keyframes_skipping": flow.cells_skipped_keyframes}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("scenario")
    p.add_argument("seed", type=int)
    p.add_argument("--duration", type=float, default=48.0, help="seconds of the walk")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    rows, counts = cells_at_keyframes(a.scenario, a.seed, a.duration)
    print(f"{a.scenario}:{a.seed} {a.duration:.0f} s: {counts['keyframes']} keyframes, "
          f"{counts['keyframes_skipping']} skipping cells; {len(rows)} cells judged")
    print(f"{'cells':>14} {'n':>5} {'marked':>6} {'offset px p50':>13} {'coherence p50':>13} {'depth sig p50':>13}")
    for name, sel in (("person > 50 %", lambda r: r["person_share"] > PERSON_CELL_SHARE),
                      ("no person", lambda r: r["person_share"] == 0.0)):
        rs = [r for r in rows if sel(r)]
        if rs:
            med = {k: float(np.median([r[k] for r in rs])) for k in ("offset_px", "offset_coherence", "depth_offset_sigmas")}
            print(f"{name:>14} {len(rs):5d} {sum(r['marked'] for r in rs):6d} {med['offset_px']:13.2f} "
                  f"{med['offset_coherence']:13.2f} {med['depth_offset_sigmas']:13.2f}")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps({"walk": f"{a.scenario}:{a.seed}", "duration_s": a.duration, **counts,
                                       "cells": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
