"""Where method 2's keyframe pose errors come from: its tracks or its keyframe depth.

    .venv/bin/python bench/odometry_errors.py --scenario street --seed 19 [--duration 58] [--set k=v ...]

Runs the automatic odometry on one simulated walk and, at the end of every keyframe (the pose
that is chained), solves the keyframe -> frame pose again against the simulator's truth, with
the true intrinsics, from the points whose tracks are within MAX_TRACK_ERROR_PX of their true
projection and off depth edges, three ways:

- tracking only: the true keyframe depth, the tracks as flow found them;
- depth only: the keyframe depth as the odometry holds it, the true projections of the points;
- both: the odometry's depth and tracks;

each with a plain PnP (no weights, so the inputs are what differs) and with the odometry's own
refinement (``est_*``: flow.refine_with_depth with the configured noise model, no depth of the
new frame). Then ``all_inliers``: the refinement as the odometry ran it, on all its inliers with
its own intrinsics and the new frame's depth (it reproduces ``actual``, the pose the odometry
chained), which shows what the points left out above (moving bodies, slid tracks) do.

Their rotation errors summed over the keyframes show which input makes a steady heading error
(camera y is the yaw; pitch and roll are levelled by gravity later). Also the tracks' error
against their true projections by age and image column. Writes a JSON next to the effective
config (``--out``, default ``results/odometry_errors_<scenario><seed>.json``). A diagnostic, not a
target: ~3 min for a 58 s walk.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from services.odometry import pose as se3  # noqa: E402
from services.odometry.config import OdometryConfig  # noqa: E402
from services.odometry.flow import backproject, project, refine_with_depth, sample_depth  # noqa: E402
from services.odometry.fusion import Odometer  # noqa: E402
from services.odometry.inputs import SimulatedWalk  # noqa: E402

#: Tracks further than this from their true projection are a lost track or a moving body, not
#: the small systematic error this looks for.
MAX_TRACK_ERROR_PX = 3.0
#: A keyframe point whose true 3x3 depth spans more than this share is on an edge: its true
#: depth at the sub-pixel position is not defined.
EDGE_SPREAD = 0.02
AGES = (1, 3, 6, 10, 15, 20)
#: Gauss-Newton iterations of the re-solves (they start at the truth and converge in ~3).
RESOLVE_ITERATIONS = 10
SOLVES = ("tracking_only", "depth_only", "both", "est_tracking_only", "est_depth_only", "est_both", "all_inliers",
          "actual")
COLUMNS_PX = ((0, 213), (213, 427), (427, 640))


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(REPO / "bench"))
    from odometry import parse_overrides  # noqa: E402

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenario", default="street")
    p.add_argument("--seed", type=int, default=19)
    p.add_argument("--duration", type=float, default=58.0)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="odometry config override")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    overrides = parse_overrides(a.set)
    cfg = OdometryConfig(**overrides)  # (parse_overrides validated it)
    cv2.setNumThreads(1)
    from services.capture.sim.render import DepthNoise

    true_depth: dict[str, np.ndarray] = {}
    apply = DepthNoise.apply

    def keep_truth(self, depth_m, *args, **kw):  # the depth before the sensor model
        true_depth["z"] = np.asarray(depth_m, np.float32).copy()
        return apply(self, depth_m, *args, **kw)

    DepthNoise.apply = keep_truth
    src = SimulatedWalk(a.scenario, a.seed, a.duration)
    kt = src.sim.true_intrinsics["front"]
    K = np.array([[kt.fx_px, 0, kt.cx_px], [0, kt.fy_px, kt.cy_px], [0, 0, 1.0]])
    odo = Odometer(src.intrinsics, cfg, "auto")
    fl = odo.flow
    kfs: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    last = None
    solves: list[list[float]] = []
    track_rows: list[np.ndarray] = []
    t0 = time.time()

    def solve(P3, p2, T_true):
        rv0, _ = cv2.Rodrigues(T_true[:3, :3])
        _, rv, tv = cv2.solvePnP(P3, p2, K, None, rv0.copy(), T_true[:3, 3].copy().reshape(3, 1), True,
                                 cv2.SOLVEPNP_ITERATIVE)
        return [*np.degrees(se3.log_so3(cv2.Rodrigues(rv)[0] @ T_true[:3, :3].T)), *(tv.ravel() - T_true[:3, 3])]

    def error(T, T_true):
        return [*np.degrees(se3.log_so3(T[:3, :3] @ T_true[:3, :3].T)), *(T[:3, 3] - T_true[:3, 3])]

    def refine(T_true, P3, p2, z_now, intr, sigma):
        T = refine_with_depth(T_true, P3, p2, z_now, intr, RESOLVE_ITERATIONS, ref_sigma_m=sigma,
                              joint_depth=cfg.joint_keyframe_depth, pixel_sigma_px=cfg.track_sigma_px,
                              depth_noise_scale=cfg.depth_noise_scale)
        return error(T, T_true)

    for f in src.frames():
        T = f.truth
        kf_before = fl.keyframes
        odo.process(f.color_bgr, f.depth_m, f.stamp_ns, f.imu)
        if fl.keyframes != kf_before and last is not None:
            uv0, uv1, zn, zt, Tck, pr, sig, full = last
            P_true, P_odo = backproject(uv0, zt, kt), backproject(uv0, zn, kt)
            no_z = np.zeros(len(uv0))
            row = solve(P_true, uv1, Tck) + solve(P_odo, pr, Tck) + solve(P_odo, uv1, Tck)
            row += refine(Tck, P_true, uv1, no_z, kt, None) + refine(Tck, P_odo, pr, no_z, kt, sig)
            row += refine(Tck, P_odo, uv1, no_z, kt, sig)
            kP, kuv, ksig, kz, kintr, T_kf_prev = full
            row += refine(Tck, kP, kuv, kz, kintr, ksig if cfg.ref_depth_noise else None) + error(se3.inv(T_kf_prev), Tck)
            solves.append(row)
        kfs.setdefault(fl.kf_stamp_ns, (true_depth["z"], T))
        last = None
        if fl.kf_stamp_ns == f.stamp_ns or len(fl.tracks) < 6:
            continue
        zk, Tk = kfs[fl.kf_stamp_ns]
        uv0, uv1 = fl.kf_uv.astype(np.float64), fl.tracks.astype(np.float64)
        u = np.clip(np.round(uv0[:, 0]).astype(int), 1, kt.width - 2)
        v = np.clip(np.round(uv0[:, 1]).astype(int), 1, kt.height - 2)
        patch = np.stack([zk[v + dv, u + du] for dv in (-1, 0, 1) for du in (-1, 0, 1)], 1)
        ok = (patch.min(1) > 0) & (patch.max(1) - patch.min(1) < EDGE_SPREAD * patch.min(1))
        zt = cv2.remap(zk, uv0[:, 0].astype(np.float32).reshape(-1, 1), uv0[:, 1].astype(np.float32).reshape(-1, 1),
                       cv2.INTER_LINEAR).ravel().astype(np.float64)
        Tck = se3.inv(T) @ Tk
        X = backproject(uv0, zt, kt) @ Tck[:3, :3].T + Tck[:3, 3]
        pr = project(X, kt)
        err = uv1 - pr
        ok &= (np.linalg.norm(err, axis=1) < MAX_TRACK_ERROR_PX) & (X[:, 2] > 0)
        if ok.sum() < 6:
            continue
        full = (fl.kf_P.copy(), uv1, fl.kf_sigma.copy(), sample_depth(f.depth_m, uv1, cfg.min_depth_m, cfg.max_depth_m),
                fl.intr, fl.T_kf_prev.copy())
        last = (uv0[ok], uv1[ok], fl.kf_P[ok, 2].astype(np.float64), zt[ok], Tck, pr[ok], fl.kf_sigma[ok], full)
        age = int(round((f.stamp_ns - fl.kf_stamp_ns) / (1e9 / src.sim.params.fps)))
        track_rows.append(np.column_stack([np.full(ok.sum(), age), uv1[ok], err[ok]]))
    S = np.array(solves)
    rows = np.concatenate(track_rows)
    out = {"walk": f"{a.scenario}:{a.seed}", "duration_s": a.duration, "keyframes": len(S), "overrides": overrides,
           "note": "sums over the keyframes of the keyframe -> frame rotation error (deg, camera x / y (yaw) / z)"}
    print(f"{a.scenario} {a.seed}: {len(S)} keyframes, {time.time() - t0:.0f} s; rotation error summed over them "
          f"(deg; camera y = yaw), and its rms per keyframe")
    for i, name in enumerate(SOLVES):
        rot = S[:, 6 * i: 6 * i + 3]
        out[name] = {"rot_sum_deg": rot.sum(0).round(4).tolist(), "yaw_rms_deg": float(np.sqrt((rot[:, 1] ** 2).mean())),
                     "trans_sum_m": S[:, 6 * i + 3: 6 * i + 6].sum(0).round(4).tolist()}
        print(f"  {name:17s} pitch {rot[:, 0].sum():+.3f}  yaw {rot[:, 1].sum():+.3f}  roll {rot[:, 2].sum():+.3f}"
              f"  | yaw rms {out[name]['yaw_rms_deg']:.4f}")
    out["track_error_by_age"] = {}
    for age in AGES:
        m = rows[:, 0] == age
        if m.sum():
            r = rows[m, 1:3] - [kt.cx_px, kt.cy_px]
            radial = (r * rows[m, 3:5]).sum(1) / np.maximum(np.linalg.norm(r, axis=1), 1e-9)
            out["track_error_by_age"][age] = {"n": int(m.sum()), "x_px": float(rows[m, 3].mean()),
                                              "y_px": float(rows[m, 4].mean()), "radial_px": float(radial.mean()),
                                              "rms_px": float(np.sqrt((rows[m, 3:5] ** 2).mean()))}
    out["track_error_by_column"] = {}
    for lo, hi in COLUMNS_PX:
        m = (rows[:, 1] >= lo) & (rows[:, 1] < hi)
        out["track_error_by_column"][f"{lo}-{hi}"] = {"n": int(m.sum()), "x_px": float(rows[m, 3].mean()),
                                                      "y_px": float(rows[m, 4].mean())}
    print("  track error by age (px): " + ", ".join(
        f"{age}: radial {v['radial_px']:+.4f} rms {v['rms_px']:.3f}" for age, v in out["track_error_by_age"].items()))
    path = Path(a.out or REPO / "results" / f"odometry_errors_{a.scenario}{a.seed}.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    from wayguide.config import effective_path_for, write_effective

    write_effective(effective_path_for(path), {"odometry": cfg, "sim": {
        "scenario": a.scenario, "seed": a.seed, "duration_s": a.duration}})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
