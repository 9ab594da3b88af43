"""``wayguide eval odometry <input> --method auto|xshape|flow|fit|paper-flow --json OUT --traj TRAJ``.

Runs the odometry offline over a TUM RGB-D folder, one of our MCAP recordings, a RealSense .bag or
a simulated walk (``sim:<scenario>[:seed[:duration_s]]``), writes the estimated trajectory in TUM
format (one line per input frame, same timestamps), prints a table and writes JSON with the
metrics. ATE and RPE come from ``evo``: ATE after an SE(3) Umeyama alignment (no scale), RPE over
consecutive frames. ``drift_pct`` is the final position error with the start aligned (the
trajectories made to coincide at the first frame, as a walker experiences it) over the distance
walked. ``distance_error_pct`` compares the walked distance: with the simulator's
``distance_walked_m`` where there is one (our horizontal-chord meter against it), else the 3-D
path lengths of the estimate and of the ground truth.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import math
import sys
from pathlib import Path

import numpy as np

from services.odometry import pose as se3
from services.odometry.config import METHODS, OdometryConfig
from services.odometry.fusion import Odometer
from services.odometry.inputs import open_input
from wayguide.config import config_path, load_section, write_effective
from wayguide.errors import InputError
from wayguide.node import entry_point

log = logging.getLogger(__name__)

#: Ground truth is associated with estimates within this time difference (s).
ASSOCIATE_MAX_DIFF_S = 0.01


def _traj(stamps_s, poses):
    from evo.core.trajectory import PoseTrajectory3D

    return PoseTrajectory3D(poses_se3=[np.asarray(T, float) for T in poses], timestamps=np.asarray(stamps_s, float))


def path_length(poses) -> float:
    P = np.array([T[:3, 3] for T in poses])
    return float(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1))) if len(P) > 1 else 0.0


def metrics(stamps_s, est_poses, gt_stamps_s, gt_poses) -> dict:
    """ATE / RPE (evo), drift with the start aligned, per-pair errors."""
    from evo.core import metrics as em
    from evo.core import sync

    ref, est = _traj(gt_stamps_s, gt_poses), _traj(stamps_s, est_poses)
    ref, est = sync.associate_trajectories(ref, est, max_diff=ASSOCIATE_MAX_DIFF_S)
    if ref.num_poses < 2:
        raise InputError(f"evaluation: expected ground truth for at least 2 frames, got {ref.num_poses}")
    from evo.core.geometry import GeometryException

    aligned = copy.deepcopy(est)
    try:
        aligned.align(ref, correct_scale=False)
    except GeometryException as exc:  # a degenerate estimate (e.g. it never moved): align the start only
        log.warning("evaluation: Umeyama alignment impossible (%s); ATE with the start aligned instead", exc)
        aligned.align_origin(ref)
    ape = em.APE(em.PoseRelation.translation_part)
    ape.process_data((ref, aligned))
    rpe_t = em.RPE(em.PoseRelation.translation_part, delta=1, delta_unit=em.Unit.frames, all_pairs=False)
    rpe_t.process_data((ref, est))
    rpe_r = em.RPE(em.PoseRelation.rotation_angle_deg, delta=1, delta_unit=em.Unit.frames, all_pairs=False)
    rpe_r.process_data((ref, est))
    origin = copy.deepcopy(est)
    origin.align_origin(ref)
    final_err = float(np.linalg.norm(origin.positions_xyz[-1] - ref.positions_xyz[-1]))
    gt_len = path_length(ref.poses_se3)
    pairs = [{"pair": f"{i}->{i + 1}", "trans_m": float(t), "rot_deg": float(r)}
             for i, (t, r) in enumerate(zip(rpe_t.error, rpe_r.error))]
    return {
        "frames_with_truth": int(ref.num_poses),
        "ate_m": float(ape.get_statistic(em.StatisticsType.rmse)),
        "rpe_trans_m": float(rpe_t.get_statistic(em.StatisticsType.rmse)),
        "rpe_rot_deg": float(rpe_r.get_statistic(em.StatisticsType.rmse)),
        "rpe_trans_max_m": float(np.max(rpe_t.error)),
        "rpe_rot_max_deg": float(np.max(rpe_r.error)),
        "final_error_m": final_err,
        "gt_path_m": gt_len,
        "est_path_m": path_length(est.poses_se3),
        "drift_pct": 100.0 * final_err / gt_len if gt_len > 0 else None,
        "pairs": pairs,
    }


def run(source, cfg: OdometryConfig, method: str, max_frames: int | None = None) -> dict:
    """Run one method over a source; returns stamps, poses, estimates' summary and timings."""
    odo = Odometer(source.intrinsics, cfg, method)
    stamps, poses, ms, gt_stamps, gt_poses = [], [], [], [], []
    truth_distance = None
    valid = 0
    reasons: dict[str, int] = {}
    last = None
    for k, f in enumerate(source.frames()):
        if max_frames is not None and k >= max_frames:
            break
        est = odo.process(f.color_bgr, f.depth_m, f.stamp_ns, f.imu)
        stamps.append(f.stamp_ns * 1e-9)
        poses.append(est.T_w_c)
        ms.append(est.ms)
        valid += int(est.valid)
        if not est.valid:
            key = est.reason.split(":")[0][:60]
            reasons[key] = reasons.get(key, 0) + 1
        if f.truth is not None:
            gt_stamps.append(f.stamp_ns * 1e-9)
            gt_poses.append(f.truth)
        if f.truth_distance_m is not None:
            truth_distance = f.truth_distance_m
        last = est
    if not stamps:
        raise InputError("evaluation: the input gave no frames")
    ms_arr = np.asarray(ms[1:] if len(ms) > 1 else ms)
    out = {
        "method": method,
        "frames": len(stamps),
        "valid_frames": valid,
        "invalid_reasons": reasons,
        "methods_chosen": dict(odo.chosen),
        "distance_m": float(last.distance_m),
        "ms_per_frame_median": float(np.median(ms_arr)),
        "ms_per_frame_p99": float(np.percentile(ms_arr, 99)),
        "fps": float(1000.0 / max(np.mean(ms_arr), 1e-6)),
        "flow_keyframes": odo.flow.keyframes,
    }
    res = {"summary": out, "stamps": stamps, "poses": poses, "gt_stamps": gt_stamps, "gt_poses": gt_poses,
           "truth_distance_m": truth_distance}
    if len(gt_poses) >= 2:
        m = metrics(stamps, poses, gt_stamps, gt_poses)
        out.update(m)
        if truth_distance is not None and truth_distance > 0:
            out["gt_distance_m"] = truth_distance
            out["distance_error_pct"] = 100.0 * abs(out["distance_m"] - truth_distance) / truth_distance
            if m["drift_pct"] is not None:
                out["drift_pct"] = 100.0 * m["final_error_m"] / truth_distance
        else:
            out["gt_distance_m"] = m["gt_path_m"]
            out["distance_m"] = m["est_path_m"]
            out["distance_error_pct"] = (100.0 * abs(m["est_path_m"] - m["gt_path_m"]) / m["gt_path_m"]
                                         if m["gt_path_m"] > 0 else None)
    return res


def table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    head = " | ".join(f"{title:>{max(len(title), 8)}}" for _, title, _ in columns)
    lines = [head, "-" * len(head)]
    for r in rows:
        cells = []
        for key, title, fmt in columns:
            v = r.get(key)
            w = max(len(title), 8)
            if isinstance(v, (int, float)) and v is not None and not (isinstance(v, float) and math.isnan(v)):
                cells.append(f"{v:>{w}{fmt}}")
            else:
                cells.append(f"{str(v) if v is not None else '-':>{w}}")
        lines.append(" | ".join(cells))
    return "\n".join(lines)


SUMMARY_COLUMNS = [("method", "method", ""), ("frames", "frames", "d"), ("ate_m", "ate_m", ".3f"),
                   ("rpe_trans_m", "rpe_m", ".4f"), ("rpe_rot_deg", "rpe_deg", ".3f"), ("drift_pct", "drift_%", ".2f"),
                   ("distance_error_pct", "dist_err_%", ".2f"), ("ms_per_frame_median", "ms_med", ".1f"),
                   ("ms_per_frame_p99", "ms_p99", ".1f")]


def main(argv: list[str] | None = None) -> int:
    return _main(argv)


@entry_point
def _main(argv: list[str] | None = None) -> int:
    from wayguide.logs import setup_logging

    p = argparse.ArgumentParser(prog="wayguide eval odometry", description=__doc__.split("\n\n")[0])
    p.add_argument("input", help="TUM RGB-D folder, .mcap recording, .bag / .db3, or sim:<scenario>[:seed[:duration_s]]")
    p.add_argument("--method", choices=METHODS, default=None, help="method (default: [odometry].method, auto)")
    p.add_argument("--json", help="write the metrics here")
    p.add_argument("--traj", help="write the estimated trajectory here (TUM format)")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--config", help="wayguide TOML config file")
    p.add_argument("--log-level", default=None)
    args = p.parse_args(argv)
    setup_logging(args.log_level or "WARNING")
    cfg = load_section(OdometryConfig, "odometry", config_path(args.config), {"method": args.method})
    source = open_input(args.input)
    res = run(source, cfg, cfg.method, args.max_frames)
    s = res["summary"]
    s["input"] = args.input
    print(table([s], SUMMARY_COLUMNS))
    if s.get("pairs") and len(s["pairs"]) <= 20:
        print()
        print(table(s["pairs"], [("pair", "pair", ""), ("trans_m", "trans_m", ".4f"), ("rot_deg", "rot_deg", ".3f")]))
    print(f"methods chosen: {s['methods_chosen']}; valid {s['valid_frames']}/{s['frames']}")
    if args.traj:
        se3.write_tum(args.traj, res["stamps"], res["poses"])
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(s, indent=2) + "\n")
        from wayguide.config import effective_path_for

        write_effective(effective_path_for(args.json), {"odometry": cfg})
    return 0


if __name__ == "__main__":
    sys.exit(main())
