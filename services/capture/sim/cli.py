"""``wayguide sim``: simulate a walk and write it as a recording with ground truth.

Writes ``DIR/<scenario>_<seed>.mcap`` with every topic capture would publish (front colour,
depth, info, IMU; left/right colour + info when side cameras are rendered; ``sim/truth``), log
time = frame stamps, plus ``groundtruth.txt`` (TUM), ``truth.jsonl`` (one SimTruth map per
frame, with seq and stamp) and the effective configuration next to the recording.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import time
from pathlib import Path
from typing import Any, Sequence

from schemas import images
from schemas.keys import key
from schemas.messages import CameraInfo, Header, ImuBatch, SimTruth
from services.capture.recording import RecordingWriter
from services.capture.sim.render import Intrinsics
from services.capture.sim.scenarios import SCENARIOS
from services.capture.sim.simulator import Simulator, SimParams
from wayguide.errors import ConfigError

log = logging.getLogger(__name__)

#: Camera frame ids (as capture names them).
FRAME_IDS = {"front": "front_color_optical", "left": "left_optical", "right": "right_optical"}
SIM_TRUTH_KEYS = ("scenario", "position_m", "orientation_xyzw", "distance_walked_m", "hazards", "vehicles", "events")


def camera_info(seq: int, stamp_ns: int, camera: str, k: Intrinsics, depth_units_m: float | None) -> CameraInfo:
    return CameraInfo(Header(seq, stamp_ns, FRAME_IDS[camera]), camera, k.width, k.height, float(k.fx_px),
                      float(k.fy_px), float(k.cx_px), float(k.cy_px), depth_units_m=depth_units_m)


def _plain(v: Any) -> Any:
    """Make truth maps msgpack/JSON friendly (tuples -> lists, numpy scalars -> Python)."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if hasattr(v, "item"):
        return v.item()
    return v


def side_names(side_cameras: bool | str | Sequence[str]) -> tuple[str, ...]:
    """``True``: both side webcams; ``False``/empty: none; a name or names: those ("right", "left,right")."""
    if side_cameras is True:
        return ("left", "right")
    if not side_cameras:
        return ()
    names = side_cameras.split(",") if isinstance(side_cameras, str) else list(side_cameras)
    out = tuple(n.strip() for n in names if n.strip())
    bad = [n for n in out if n not in ("left", "right")]
    if bad:
        raise ConfigError(f"sim side cameras: expected 'left' and/or 'right', got {bad}")
    return out


def write_recording(scenario: str, seed: int, duration_s: float, out_dir: str | Path,
                    side_cameras: bool | str | Sequence[str] = False, device: str = "wg0", compress: bool = False,
                    **params: Any) -> Path:
    """Simulate and write the recording; returns the MCAP path.

    ``side_cameras``: True (both webcams), False, or the names to render ("right"): each side
    rendered costs about a front frame (more with a bigger side camera, see ``side_width`` /
    ``side_render_scale``); capture replays side frames only while ``camera/control`` enables them.
    ``compress``: JPEG colour / PNG depth payloads (what capture sends across hosts; ~10x smaller
    files, JPEG artefacts included) instead of raw bgr8 / 16UC1 (~1.5 MB per front frame)."""
    from wayguide.config import effective_path_for, write_effective

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sim = Simulator(scenario, seed=seed, duration_s=duration_s, **params)
    path = out / f"{scenario}_{seed}.mcap"
    sides = side_names(side_cameras)
    meta = {"device": device, "source": "sim", "scenario": scenario, "seed": seed, "duration_s": duration_s,
            "params": json.dumps(params, sort_keys=True, default=str), "side_cameras": ",".join(sides)}
    k_color = key(device, "camera/front/color")
    k_depth = key(device, "camera/front/depth")
    k_info = key(device, "camera/front/info")
    k_imu = key(device, "camera/front/imu")
    k_truth = key(device, "sim/truth")
    t0 = time.monotonic()
    n = 0
    with RecordingWriter(path, meta) as writer, open(out / "truth.jsonl", "w") as tj:
        for f in sim.frames(side_cameras=sides):
            hdr = Header(f.seq, f.stamp_ns, FRAME_IDS["front"])
            writer.write(k_color, images.color_msg(hdr, f.color_bgr, compress).encode(), f.stamp_ns)
            writer.write(k_depth, images.depth_msg(hdr, f.depth_mm, sim.depth_units_m, compress).encode(), f.stamp_ns)
            writer.write(k_info, camera_info(f.seq, f.stamp_ns, "front", sim.intrinsics["front"],
                                             sim.depth_units_m).encode(), f.stamp_ns)
            imu = ImuBatch(Header(f.seq, f.stamp_ns, "imu"), [s for s, _, _ in f.imu],
                           [list(a) for _, a, _ in f.imu], [list(g) for _, _, g in f.imu])
            writer.write(k_imu, imu.encode(), f.stamp_ns)
            for name, img in f.side.items():
                shdr = Header(f.seq, f.stamp_ns, FRAME_IDS[name])
                writer.write(key(device, f"camera/{name}/color"), images.color_msg(shdr, img, compress).encode(), f.stamp_ns)
                writer.write(key(device, f"camera/{name}/info"),
                             camera_info(f.seq, f.stamp_ns, name, sim.intrinsics[name], None).encode(), f.stamp_ns)
            tr = _plain(f.truth)
            msg = SimTruth(Header(f.seq, tr["true_stamp_ns"], "world"), tr["scenario"], tr["position_m"],
                           tr["orientation_xyzw"], tr["distance_walked_m"], tr["hazards"], tr["vehicles"], tr["events"])
            writer.write(k_truth, msg.encode(), f.stamp_ns)
            tj.write(json.dumps({"seq": f.seq, "stamp_ns": f.stamp_ns, **tr}) + "\n")
            n += 1
    (out / "groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw (camera-to-world, optical frame)\n"
                                         + "\n".join(sim.trajectory_tum()) + "\n")
    write_effective(effective_path_for(path), {
        "sim": {"scenario": scenario, "seed": seed, "duration_s": duration_s, "side_cameras": list(sides),
                "device": device, "frames": n, "compress": compress},
        "sim_params": dataclasses.asdict(sim.params),
        "scenario_params": sim.scenario_params,
        "scene_info": _plain(sim.scene.info),
        "intrinsics_reported": {k: dataclasses.asdict(v) for k, v in sim.intrinsics.items()},
        "intrinsics_true": {k: dataclasses.asdict(v) for k, v in sim.true_intrinsics.items()},
        "imu_misalignment_R_imu_cam": sim.imu_model.R_imu_cam.tolist(),
    })
    dt = time.monotonic() - t0
    log.info("sim %s seed %d: %d frames in %.1f s (%.1f ms/frame) -> %s", scenario, seed, n, dt,
             1000 * dt / max(n, 1), path)
    return path


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def main(argv: list[str] | None = None) -> int:
    from wayguide.logs import setup_logging
    from wayguide.node import entry_point

    @entry_point
    def run(argv):
        parser = argparse.ArgumentParser(prog="wayguide sim", description=__doc__.splitlines()[0])
        parser.add_argument("--scenario", default="corridor", choices=sorted(SCENARIOS))
        parser.add_argument("--seed", type=int, default=0)
        parser.add_argument("--duration", type=float, default=30.0, help="seconds of walk to simulate")
        parser.add_argument("--out", default="results/sim", help="output folder")
        parser.add_argument("--side-cameras", nargs="?", const="left,right", default="", metavar="left,right",
                            help="render the side webcams too (alone: both; or 'right' / 'left')")
        parser.add_argument("--device", default="wg0")
        parser.add_argument("--compress", action="store_true",
                            help="JPEG colour / PNG depth payloads (10x smaller files) instead of raw")
        parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                            help="override a scenario or sensor parameter (JSON value), repeatable; "
                                 f"common ones: {', '.join(f.name for f in dataclasses.fields(SimParams))}")
        parser.add_argument("--list", action="store_true", help="list scenarios and their parameters")
        args = parser.parse_args(argv)
        setup_logging()
        if args.list:
            for name, spec in SCENARIOS.items():
                print(f"{name}: {' '.join(spec.doc.split())}\n    defaults: {spec.defaults}")
            return 0
        params = {}
        for item in args.param:
            if "=" not in item:
                parser.error(f"--param: expected NAME=VALUE, got {item!r}")
            k, v = item.split("=", 1)
            params[k.strip()] = _parse_value(v)
        path = write_recording(args.scenario, args.seed, args.duration, args.out, args.side_cameras, args.device,
                               args.compress, **params)
        print(f"wrote {path}")
        return 0

    return run(argv)
