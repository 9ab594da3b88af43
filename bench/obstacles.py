"""Obstacles benchmark on the simulator's renderer and D455 depth-noise model.

For every hazard type (box, pole, wall, person, curb down 10-20 cm, stairs down, overhang at
1.2-1.9 m) N scenes with the hazard 0.5-4 m ahead, random size, position, floor material and
texture seed, head height, pitch, roll and yaw; plus clear-floor scenes. Each scene is seen for
TRACK_FRAMES frames (new sensor noise, a little head jitter) so the reported hazards are the
tracked ones, as the service publishes them; the single-frame detections are scored too.

The IMU is not perfect: the attitude the detector gets is the true one plus an error of
ATT_ERR_PITCH_DEG / ATT_ERR_ROLL_DEG (rms, what a complementary filter leaves while walking),
and the calibrated camera height is off by HEIGHT_ERR_M rms (head bob). The floor fit on the
depth has to absorb both.

Metrics per type: recall (within 3 m, and over all 0.5-4 m), precision, kind accuracy, distance
error (median, p95, and mean |error| for true distances 1.5-2.5 m, "at 2 m"); clear floor: share
of frames with any reported hazard; time per frame of the detector (median, p99; one thread).

Each scene is scored on its last (tracked) frame; the table also gives the frames rendered per
type (scenes x TRACK_FRAMES) and the distance / pitch / roll ranges scored, and a target table
(the issue's targets against the measured values).

    .venv/bin/python bench/obstacles.py [--per-type 200] [--seed 1000] [--json results/obstacles.json]
    .venv/bin/python bench/obstacles.py --types wall,curb,clear --per-type 60 --seed 7   # quick, while iterating
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from services.capture.sim.render import D455_COLOR, DepthNoise, Renderer  # noqa: E402
from services.capture.sim.world import Box, Cylinder, Plane, World  # noqa: E402
from services.obstacles.attitude import Attitude, up_from_angles, angles_from_up  # noqa: E402
from services.obstacles.classify import floor_axes  # noqa: E402
from services.obstacles.config import ObstaclesConfig  # noqa: E402
from services.obstacles.detector import ObstacleDetector  # noqa: E402
from services.obstacles.floor import Intrinsics  # noqa: E402
from services.obstacles.hazards import GROUP  # noqa: E402
from services.obstacles.synth import camera_pose, up_in_camera  # noqa: E402
from wayguide.config import write_effective  # noqa: E402

TYPES = ("box", "pole", "wall", "person", "curb", "stairs", "overhang")
EXPECTED_KIND = {"box": "obstacle", "pole": "obstacle", "person": "obstacle", "wall": "wall",
                 "curb": "drop_off", "stairs": "drop_off", "overhang": "overhang"}
FLOORS = ("floor_tiles", "floor_noise", "carpet", "pavement")
#: Frames per scene (the tracker raises a hazard after 2 of 3).
TRACK_FRAMES = 3
#: IMU attitude error (rms degrees) and calibrated-height error (rms metres) given to the detector.
ATT_ERR_PITCH_DEG = 1.5
ATT_ERR_ROLL_DEG = 1.0
HEIGHT_ERR_M = 0.02
#: Head jitter between the frames of one scene.
JITTER_M = 0.01
JITTER_DEG = 0.4
#: A hazard counts as in view with at least this many visible pixels in the corridor.
MIN_VISIBLE_PX = 150
MIN_SIDE_PX = 10
#: A detection matches the truth when its distance is within max(MATCH_ABS_M, MATCH_REL * d).
MATCH_ABS_M = 0.35
MATCH_REL = 0.15
#: Frames kept for the re-timing (best of REPEATS runs each).
TIMING_FRAMES = 150
REPEATS = 5


def cos_incidence(world: World, renderer: Renderer, T: np.ndarray, depth: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """|cos| of the incidence angle per pixel from the primitives' normals (for the noise model)."""
    R, o = T[:3, :3], T[:3, 3]
    dx, dy, dz = renderer.world_dirs(R)
    out = np.ones(depth.shape, np.float32)
    for i, p in enumerate(world.prims):
        m = labels == i + 1
        if not m.any():
            continue
        t = depth[m]
        ddx, ddy, ddz = dx[m], dy[m], dz[m]
        nx, ny, nz, _, _ = p.surface(o[0] + t * ddx, o[1] + t * ddy, o[2] + t * ddz)
        out[m] = np.abs(nx * ddx + ny * ddy + nz * ddz) / np.sqrt(ddx * ddx + ddy * ddy + ddz * ddz)
    return out


def build_scene(kind: str, rng: np.random.Generator, world_seed: int):
    """World with one hazard 0.5-4 m ahead of the origin (walking +y). Returns world, truth dict."""
    w = World(seed=world_seed)
    floor_mat = str(rng.choice(FLOORS))
    dist = float(rng.uniform(0.5, 4.0))
    lat = float(rng.uniform(-0.3, 0.3))
    truth = {"type": kind, "objs": [], "edge_y": None}
    if kind in ("curb", "stairs"):
        w.add(Plane(z_m=0.0, bounds_m=(-20, 20, -20, dist), material=floor_mat, obj="floor"))
        if kind == "curb":
            drop = float(rng.uniform(0.10, 0.20))
            w.add(Plane(z_m=-drop, bounds_m=(-20, 20, dist, 30), material=str(rng.choice(("asphalt", "pavement"))),
                        obj="low"))
            truth["depth_m"] = drop
        else:
            rise = float(rng.uniform(0.15, 0.19))
            tread = float(rng.uniform(0.27, 0.33))
            for k in range(1, 7):
                w.add(Plane(z_m=-k * rise, bounds_m=(-2.5, 2.5, dist + (k - 1) * tread, dist + k * tread),
                            material="stairs", obj="low"))
            w.add(Plane(z_m=-7 * rise, bounds_m=(-20, 20, dist + 6 * tread, 30), material=floor_mat, obj="low"))
            # The stairwell's side walls (so the flight is not a cliff on both sides).
            for x in (-2.6, 2.6):
                w.add(Box(center_m=(x, dist + 3 * tread, -3.5 * rise), size_m=(0.2, 6 * tread, 7 * rise),
                          material="wall_noise", obj="side"))
            truth["depth_m"] = rise
        truth["edge_y"] = dist
        truth["objs"] = ["low"]
        return w, truth
    w.add(Plane(z_m=0.0, material=floor_mat, obj="floor"))
    if kind == "box":
        sx, sy, sz = rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.6), rng.uniform(0.10, 0.6)
        w.add(Box(center_m=(lat, dist + sy / 2, sz / 2), size_m=(sx, sy, sz), yaw_deg=float(rng.uniform(-20, 20)),
                  material=str(rng.choice(("box_cardboard", "box_dark"))), obj="hz"))
        truth["height_m"] = float(sz)
    elif kind == "pole":
        r = float(rng.uniform(0.03, 0.10))
        w.add(Cylinder(center_m=(lat, dist + r), radius_m=r, z0_m=0.0, z1_m=float(rng.uniform(1.0, 3.0)),
                       material=str(rng.choice(("pole_metal", "pole_yellow"))), obj="hz"))
    elif kind == "person":
        r = float(rng.uniform(0.18, 0.25))
        hgt = float(rng.uniform(1.5, 1.9))
        mat = str(rng.choice(("person_a", "person_b", "person_c")))
        w.add(Cylinder(center_m=(lat, dist + r), radius_m=r, z0_m=0.0, z1_m=hgt - 0.25, material=mat, obj="hz"))
        w.add(Cylinder(center_m=(lat, dist + r), radius_m=0.1, z0_m=hgt - 0.25, z1_m=hgt, material="skin", obj="hz"))
    elif kind == "wall":
        width = float(rng.uniform(3.0, 8.0))
        w.add(Box(center_m=(lat, dist + 0.1, 1.4), size_m=(width, 0.2, 2.8), yaw_deg=float(rng.uniform(-15, 15)),
                  material=str(rng.choice(("wall_noise", "wall_bricks", "wall_blank"))), obj="hz"))
    elif kind == "overhang":
        bottom = float(rng.uniform(1.2, 1.9))
        thick = float(rng.uniform(0.05, 0.3))
        sx, sy = rng.uniform(0.4, 1.5), rng.uniform(0.1, 0.5)
        w.add(Box(center_m=(lat, dist + sy / 2, bottom + thick / 2), size_m=(sx, sy, thick), material="board", obj="hz"))
        truth["height_m"] = bottom
    truth["objs"] = ["hz"]
    return w, truth


def pick_pose(kind: str, rng: np.random.Generator, truth: dict, dist_hint: float):
    h = float(rng.uniform(1.45, 1.75))
    roll = float(rng.uniform(-10, 10))
    yaw = float(rng.uniform(-8, 8))
    target_z = 0.0
    if kind == "overhang":
        target_z = truth["height_m"]
    elif kind in ("person", "wall", "pole"):
        target_z = float(rng.uniform(0.0, 1.0))
    look = math.degrees(math.atan2(h - target_z, max(dist_hint, 0.3)))  # depression angle to the target
    pitch = float(np.clip(look + rng.uniform(-18, 18), -10, 80))
    return h, pitch, roll, yaw


def _foot_frame(T: np.ndarray):
    up = up_in_camera(T)
    fwd_c, right_c = floor_axes(up)
    R = T[:3, :3]
    fwd = R @ fwd_c
    right = R @ right_c
    return fwd[:2] / np.linalg.norm(fwd[:2]), right[:2] / np.linalg.norm(right[:2])


def _sector_of(l: np.ndarray, cfg) -> np.ndarray:
    """0 left, 1 ahead, 2 right, -1 outside (the service's sector definition)."""
    half = cfg.corridor_width_m / 2
    out = np.full(l.shape, -1, int)
    out[(l < -half) & (l >= -half - cfg.side_width_m)] = 0
    out[np.abs(l) <= half] = 1
    out[(l > half) & (l <= half + cfg.side_width_m)] = 2
    return out


SECTOR_NAMES = ("left", "ahead", "right")


def truth_for_frame(world: World, truth: dict, T: np.ndarray, depth: np.ndarray, labels: np.ndarray,
                    cfg) -> dict:
    """True distance per sector (horizontal, from the camera's foot point) of the visible hazard.

    A sector holds the hazard when at least MIN_VISIBLE_PX of its pixels are visible there
    (the "ahead" sector is the one recall is scored on); other sectors are used for precision.
    """
    objs = world.objects()
    ids = [i + 1 for o in truth["objs"] for i in objs.get(o, [])]
    mask = np.isin(labels, ids) & (depth > 0)
    out: dict[str, float] = {}
    if not mask.any():
        return out
    intr = D455_COLOR
    vs, us = np.nonzero(mask)
    z = depth[mask].astype(np.float64)
    pc = np.stack([(us - intr.cx_px) / intr.fx_px * z, (vs - intr.cy_px) / intr.fy_px * z, z], axis=1)
    pw = pc @ T[:3, :3].T + T[:3, 3]
    fwd, right = _foot_frame(T)
    rel = pw[:, :2] - T[:2, 3]
    f, l = rel @ fwd, rel @ right
    sec = _sector_of(l, cfg)
    if truth["edge_y"] is not None:
        xs = np.linspace(-6, 6, 2401)
        pts = np.stack([xs, np.full_like(xs, truth["edge_y"])], axis=1) - T[:2, 3]
        ef, el = pts @ fwd, pts @ right
        esec = _sector_of(el, cfg)
    for k, name in enumerate(SECTOR_NAMES):
        inside = (sec == k) & (f > 0)
        # Recall is scored where the hazard is clearly in view ahead; any visible part of it in
        # a sector makes a report there true (precision).
        if inside.sum() < (MIN_VISIBLE_PX if name == "ahead" else MIN_SIDE_PX):
            continue
        if truth["edge_y"] is not None:
            ok = (esec == k) & (ef > 0)
            if ok.any():
                out[name] = float(np.hypot(ef[ok], el[ok]).min())
        else:
            out[name] = float(np.hypot(f[inside], l[inside]).min())
    return out


def run_scene(kind: str, scene_seed: int, cfg: ObstaclesConfig, intr: Intrinsics) -> dict:
    """One scene seen for TRACK_FRAMES frames: the last frame's result and truth (and the pose)."""
    srng = np.random.default_rng(scene_seed)
    if kind == "clear":
        world = World(seed=scene_seed)
        world.add(Plane(z_m=0.0, material=str(srng.choice(FLOORS)), obj="floor"))
        truth = None
        h, pitch, roll, yaw = float(srng.uniform(1.45, 1.75)), float(srng.uniform(5, 75)), \
            float(srng.uniform(-10, 10)), float(srng.uniform(-8, 8))
    else:
        world, truth = build_scene(kind, srng, scene_seed)
        dist_hint = truth["edge_y"] if truth["edge_y"] is not None else 2.0
        # Aim roughly at the hazard (the user walks towards it; it is in view or not).
        h, pitch, roll, yaw = pick_pose(kind, srng, truth, dist_hint if kind in ("curb", "stairs")
                                        else float(world.prims[1].center_m[1]))
    renderer = Renderer(world, D455_COLOR, seed=scene_seed, color_noise=False)
    noise = DepthNoise(seed=scene_seed + 1)
    det = ObstacleDetector(cfg, intr, h + float(srng.normal(0, HEIGHT_ERR_M)), calibrated=True)
    ep, er = float(srng.normal(0, ATT_ERR_PITCH_DEG)), float(srng.normal(0, ATT_ERR_ROLL_DEG))
    t_last = None
    res = None
    times, first = [], None
    for k in range(TRACK_FRAMES):
        jit = srng.normal(0, 1, 6)
        T = camera_pose(jit[0] * JITTER_M, jit[1] * JITTER_M, h + jit[2] * JITTER_M, yaw + jit[3] * JITTER_DEG,
                        pitch + jit[4] * JITTER_DEG, roll + jit[5] * JITTER_DEG)
        _, depth, labels = renderer.render(T, color=False)
        cosm = cos_incidence(world, renderer, T, depth, labels)
        raw = noise.apply(depth, renderer.fill_map(labels), cosm)
        dm = raw.astype(np.float32) * np.float32(0.001)
        p_true, r_true = angles_from_up(up_in_camera(T))
        att = Attitude(up_from_angles(p_true + ep, r_true + er), False, 0.0)
        t0 = time.perf_counter()
        res = det.process(dm, k * 33_000_000, att)
        times.append((time.perf_counter() - t0) * 1e3)
        if k == 0:
            first = (dm, att, det.camera_height_m)
        if truth is not None:
            t_last = truth_for_frame(world, truth, T, depth, labels, cfg)
    return {"res": res, "truth": t_last, "pitch": pitch, "roll": roll, "h": h, "yaw": yaw, "times_ms": times,
            "first_frame": first, "det": det, "depth_m": dm, "attitude": att, "world": world, "T": T}


def run(per_type: int, clear_frames: int, seed: int, cfg: ObstaclesConfig, verbose: bool = False,
        types: tuple[str, ...] = TYPES + ("clear",)) -> dict:
    cv2.setNumThreads(1)
    intr = Intrinsics(D455_COLOR.width, D455_COLOR.height, D455_COLOR.fx_px, D455_COLOR.fy_px,
                      D455_COLOR.cx_px, D455_COLOR.cy_px)
    rng = np.random.default_rng(seed)
    times: list[float] = []
    per: dict[str, dict] = {}
    all_reports = {"tp": 0, "fp": 0}
    timing_set: list = []
    for kind in types:
        n_target = clear_frames if kind == "clear" else per_type
        rec = {"scenes": 0, "in_view": 0, "hit": 0, "hit_3m": 0, "n_3m": 0, "kind_ok": 0, "single_hit": 0,
               "errors": [], "err_at_2m": [], "false_frames": 0, "reports": 0, "true_reports": 0, "misses": [], "false": []}
        attempts = 0
        while rec["in_view"] < n_target and attempts < n_target * 6:
            attempts += 1
            scene_seed = int(rng.integers(0, 2**31))
            sc = run_scene(kind, scene_seed, cfg, intr)
            times += sc["times_ms"]
            if len(timing_set) < TIMING_FRAMES and rng.random() < 0.2:
                timing_set.append(sc["first_frame"])
            res, t_last, pitch, roll, h = sc["res"], sc["truth"], sc["pitch"], sc["roll"], sc["h"]
            rec["scenes"] += 1
            reported = list(res.hazards)
            if kind == "clear":
                rec["in_view"] += 1
                rec["false_frames"] += int(bool(reported))
                if reported and len(rec["false"]) < 20:
                    rec["false"].append({"scene_seed": scene_seed, "pitch": round(pitch, 1), "roll": round(roll, 1),
                                         "reported": [(hz.sector, hz.kind, hz.distance_m, hz.height_m) for hz in reported]})
                rec["reports"] += len(reported)
                all_reports["fp"] += len(reported)
                continue
            if t_last is None or "ahead" not in t_last:
                continue  # the hazard is not in view in the corridor: not scored (pose redrawn)
            rec["in_view"] += 1
            d_true = t_last["ahead"]
            rec.setdefault("poses", []).append((d_true, pitch, roll))
            want = GROUP[EXPECTED_KIND[kind]]
            tol = max(MATCH_ABS_M, MATCH_REL * d_true)
            match = [hz for hz in reported if hz.sector == "ahead" and GROUP[hz.kind] == want
                     and abs(hz.distance_m - d_true) <= tol]
            single = [c for c in res.candidates if c.sector == "ahead" and GROUP[c.kind] == want
                      and abs(c.distance_m - d_true) <= tol]
            within3 = d_true <= 3.0
            rec["n_3m"] += int(within3)
            for hz in reported:
                rec["reports"] += 1
                dt = t_last.get(hz.sector)
                ok = dt is not None and GROUP[hz.kind] == want and \
                    abs(hz.distance_m - dt) <= max(MATCH_ABS_M, MATCH_REL * dt)
                rec["true_reports"] += int(ok)
                if not ok and len(rec["false"]) < 20:
                    rec["false"].append({"scene_seed": scene_seed, "report": [hz.sector, hz.kind, hz.distance_m],
                                         "truth": t_last})
                all_reports["tp" if ok else "fp"] += 1
            if single:
                rec["single_hit"] += 1
            if match:
                hz = match[0]
                rec["hit"] += 1
                rec["hit_3m"] += int(within3)
                rec["kind_ok"] += int(hz.kind == EXPECTED_KIND[kind])
                err = hz.distance_m - d_true
                rec["errors"].append(err)
                if 1.5 <= d_true <= 2.5:
                    rec["err_at_2m"].append(abs(err))
            elif len(rec["misses"]) < 20:
                rec["misses"].append({"scene_seed": scene_seed, "d_true": round(d_true, 3), "pitch": round(pitch, 1),
                                      "roll": round(roll, 1), "h": round(h, 3), "status": res.status,
                                      "reported": [(hz.sector, hz.kind, hz.distance_m) for hz in reported],
                                      "cands": [(c.sector, c.kind, round(c.distance_m, 2), c.cells) for c in res.candidates]})
        per[kind] = rec
        if verbose:
            print(kind, {k: v for k, v in rec.items() if k not in ("errors", "err_at_2m", "misses")}, file=sys.stderr)
    out = summarize(per, times, all_reports)
    out.update(retime(timing_set, cfg, intr))
    out["targets"] = targets(out)
    return out


def retime(frames: list, cfg: ObstaclesConfig, intr: Intrinsics) -> dict:
    """Time the detector again on a fixed frame set, REPEATS times, keeping each frame's best:
    the machine is shared, so the best of several runs is the estimate of one idle core."""
    best = np.full(len(frames), np.inf)
    for _ in range(REPEATS):
        for i, (dm, att, h) in enumerate(frames):
            det = ObstacleDetector(cfg, intr, h, calibrated=True)
            t0 = time.perf_counter()
            det.process(dm, 0, att)
            best[i] = min(best[i], (time.perf_counter() - t0) * 1e3)
    if not len(frames):
        return {}
    return {"ms_per_frame_best_of_repeats_median": round(float(np.median(best)), 2),
            "ms_per_frame_best_of_repeats_p99": round(float(np.percentile(best, 99)), 2),
            "frames_retimed": len(frames), "retime_repeats": REPEATS}


def _pct(a, b):
    return round(100.0 * a / b, 2) if b else None


def summarize(per: dict, times: list[float], all_reports: dict) -> dict:
    out = {"types": {}, "clear": {}}
    all_err2 = []
    for kind, rec in per.items():
        if kind == "clear":
            out["clear"] = {"frames": rec["in_view"], "false_hazard_frames": rec["false_frames"],
                            "examples_false": rec["false"][:5],
                            "false_hazard_frames_pct": _pct(rec["false_frames"], rec["in_view"])}
            continue
        errs = np.abs(np.array(rec["errors"])) if rec["errors"] else np.array([np.nan])
        all_err2 += rec["err_at_2m"]
        poses = np.array(rec.get("poses") or [(np.nan,) * 3])
        out["types"][kind] = {
            "scenes_in_view": rec["in_view"],
            "frames": rec["in_view"] * TRACK_FRAMES,
            "distance_m_range": [round(float(np.nanmin(poses[:, 0])), 2), round(float(np.nanmax(poses[:, 0])), 2)],
            "pitch_deg_range": [round(float(np.nanmin(poses[:, 1])), 1), round(float(np.nanmax(poses[:, 1])), 1)],
            "roll_deg_range": [round(float(np.nanmin(poses[:, 2])), 1), round(float(np.nanmax(poses[:, 2])), 1)],
            "recall_pct": _pct(rec["hit"], rec["in_view"]),
            "recall_within_3m_pct": _pct(rec["hit_3m"], rec["n_3m"]),
            "single_frame_recall_pct": _pct(rec["single_hit"], rec["in_view"]),
            "precision_pct": _pct(rec["true_reports"], rec["reports"]),
            "kind_accuracy_pct": _pct(rec["kind_ok"], rec["hit"]),
            "distance_error_median_m": round(float(np.nanmedian(errs)), 4),
            "distance_error_p95_m": round(float(np.nanpercentile(errs, 95)), 4),
            "distance_error_m_at_2m": round(float(np.mean(rec["err_at_2m"])), 4) if rec["err_at_2m"] else None,
            "bias_m": round(float(np.mean(rec["errors"])), 4) if rec["errors"] else None,
            "examples_missed": rec["misses"][:5],
            "examples_false": rec["false"][:5],
        }
    t = np.array(times)
    out["recall"] = {k: v["recall_pct"] for k, v in out["types"].items()}
    out["precision"] = {k: v["precision_pct"] for k, v in out["types"].items()}
    out["precision_overall_pct"] = _pct(all_reports["tp"], all_reports["tp"] + all_reports["fp"])
    out["false_hazard_frames_pct"] = out["clear"].get("false_hazard_frames_pct")
    out["distance_error_m_at_2m"] = round(float(np.mean(all_err2)), 4) if all_err2 else None
    out["ms_per_frame_median"] = round(float(np.median(t)), 2)
    out["ms_per_frame_p99"] = round(float(np.percentile(t, 99)), 2)
    out["frames_timed"] = int(len(t))
    return out


#: The issue's targets (#4): recall within 3 m for obstacles >= 10 cm and drop-offs >= 10 cm,
#: overhangs, false hazards on clear floor, distance error at 2 m, time per frame on one core.
TARGETS = {"box": 99.0, "pole": 99.0, "wall": 99.0, "person": 99.0, "curb": 99.0, "stairs": 99.0, "overhang": 95.0}
TARGET_FALSE_PCT = 1.0
TARGET_ERR_2M_M = 0.05
TARGET_MS = 10.0


def targets(res: dict) -> list[dict]:
    """Each target against the measured value (and whether it is met)."""
    rows = []
    for kind, want in TARGETS.items():
        v = res["types"].get(kind)
        if v is None:
            continue
        got = v["recall_within_3m_pct"]
        rows.append({"what": f"{kind} recall within 3 m (%)", "target": f">= {want}", "measured": got,
                     "met": got is not None and got >= want})
    if res["clear"]:
        got = res["false_hazard_frames_pct"]
        rows.append({"what": "clear floor frames with a false hazard (%)", "target": f"< {TARGET_FALSE_PCT}",
                     "measured": got, "met": got is not None and got < TARGET_FALSE_PCT})
    got = res["distance_error_m_at_2m"]
    rows.append({"what": "distance error at 2 m (m)", "target": f"< {TARGET_ERR_2M_M}", "measured": got,
                 "met": got is not None and got < TARGET_ERR_2M_M})
    for key, label in (("ms_per_frame_median", "median"), ("ms_per_frame_p99", "p99")):
        got = res.get(key)
        rows.append({"what": f"ms per 640x480 frame, one core, {label} (shared CPU)", "target": f"< {TARGET_MS}",
                     "measured": got, "met": got is not None and got < TARGET_MS})
    for key, label in (("ms_per_frame_best_of_repeats_median", "median"), ("ms_per_frame_best_of_repeats_p99", "p99")):
        got = res.get(key)
        if got is not None:
            rows.append({"what": f"ms per frame, best of {res.get('retime_repeats')} re-runs, {label}",
                         "target": f"< {TARGET_MS}", "measured": got, "met": got < TARGET_MS})
    return rows


def print_table(res: dict) -> None:
    hdr = f"{'type':<9} {'frames':>5} {'recall%':>8} {'<=3m%':>7} {'1frame%':>8} {'prec%':>7} {'kind%':>6} {'err med':>8} {'err p95':>8} {'err@2m':>7}"
    print(hdr)
    print("-" * len(hdr))
    for k, v in res["types"].items():
        e2 = "-" if v["distance_error_m_at_2m"] is None else f"{v['distance_error_m_at_2m']:.3f}"
        print(f"{k:<9} {v['frames']:>5} {v['recall_pct']:>8} {v['recall_within_3m_pct']:>7} "
              f"{v['single_frame_recall_pct']:>8} {v['precision_pct']:>7} {v['kind_accuracy_pct']:>6} "
              f"{v['distance_error_median_m']:>8.3f} {v['distance_error_p95_m']:>8.3f} {e2:>7}")
    for k, v in res["types"].items():
        print(f"  {k:<9} scored at {v['distance_m_range'][0]}-{v['distance_m_range'][1]} m, pitch "
              f"{v['pitch_deg_range'][0]}..{v['pitch_deg_range'][1]} deg, roll {v['roll_deg_range'][0]}.."
              f"{v['roll_deg_range'][1]} deg")
    c = res["clear"]
    if c:
        print(f"clear floor: {c['frames']} scenes, false hazard in {c['false_hazard_frames']} "
              f"({c['false_hazard_frames_pct']}%)")
    print(f"precision over all reports: {res['precision_overall_pct']}%; distance error at 2 m: "
          f"{res['distance_error_m_at_2m']} m")
    print(f"detector ms/frame (640x480, one thread, shared noisy CPU): median {res['ms_per_frame_median']}, "
          f"p99 {res['ms_per_frame_p99']} over {res['frames_timed']} frames; best of {res.get('retime_repeats')} "
          f"re-runs: median {res.get('ms_per_frame_best_of_repeats_median')}, "
          f"p99 {res.get('ms_per_frame_best_of_repeats_p99')} ({res.get('frames_retimed')} frames)")
    print()
    print(f"{'target':<58} {'wanted':>8} {'measured':>9}  met")
    for row in res.get("targets", []):
        print(f"{row['what']:<58} {row['target']:>8} {str(row['measured']):>9}  {'yes' if row['met'] else 'NO'}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--per-type", type=int, default=200)
    ap.add_argument("--clear", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1000, help="scene seed (the algorithm was tuned on seed 1)")
    ap.add_argument("--json", default=str(REPO / "results" / "obstacles.json"))
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--types", default=",".join(TYPES + ("clear",)),
                    help="comma-separated subset (quick runs while iterating; the full run writes the results)")
    args = ap.parse_args(argv)
    cfg = ObstaclesConfig()
    t0 = time.time()
    types = tuple(t for t in args.types.split(",") if t)
    bad = [t for t in types if t not in TYPES + ("clear",)]
    if bad:
        ap.error(f"--types: expected some of {TYPES + ('clear',)}, got {bad}")
    res = run(args.per_type, args.clear, args.seed, cfg, args.verbose, types)
    res["setup"] = {"per_type": args.per_type, "clear": args.clear, "seed": args.seed, "track_frames": TRACK_FRAMES,
                    "attitude_error_rms_deg": [ATT_ERR_PITCH_DEG, ATT_ERR_ROLL_DEG], "height_error_rms_m": HEIGHT_ERR_M,
                    "renderer": "services.capture.sim.render.Renderer + DepthNoise", "wall_s": round(time.time() - t0, 1)}
    print_table(res)
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    write_effective(out.with_name(out.stem + ".config.json"), {"obstacles": cfg})
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
