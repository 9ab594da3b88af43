"""Crossroad benchmark: safety of the decision on >= 500 random crossings, detector range and speed.

Prints a table and writes ``results/crossroad.json`` (+ ``results/crossroad.config.json`` and the
size-recall plot ``results/crossroad_size_recall.png``).

1. The detector's size-recall curve, measured on real images with the real model (the stored
   ``services/crossroad/models/detector_profile.json``; ``--remeasure`` measures it again).
2. YOLOX-Nano ms per frame on one core at 416x416 (median, p99) on the real photo
   ``../shared/data/images/dog.jpg`` and on a 640x480 frame, whole-frame and tiled.
3. The whole crossroad service per frame (YOLO + tracker + ranging + decision) on a front and a
   side frame, one core.
4. ``wayguide eval crossroad`` on N random scenarios per camera set-up (seeds not used while
   developing: 100000+), with every false CROSS listed.

Timings are on a shared 2-core machine with other jobs running: noisy, read them as rough.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from services.crossroad import detector_model as dm  # noqa: E402
from services.crossroad.config import CrossroadConfig  # noqa: E402
from services.crossroad.evaluate import SETUPS, evaluate, format_summary  # noqa: E402
from wayguide.config import write_effective  # noqa: E402

#: Seeds for the benchmark: never used while developing (development used 0-10000).
BENCH_SEED = 100000


def time_detector(n: int) -> dict:
    import cv2

    from services.crossroad.detector import Detector

    det = Detector(threads=1)
    dog = cv2.imread(str(dm.shared_dir() / "data" / "images" / "dog.jpg"))
    frame = cv2.resize(dog, (640, 480))
    side = cv2.resize(dog, (1280, 720))
    out = {}
    for name, img, tiled in (("dog_768x576_letterbox", dog, False), ("frame_640x480_letterbox", frame, False),
                             ("frame_640x480_tiled", frame, True), ("side_1280x720_band_tiled", side, True)):
        if name.startswith("side"):
            det.tile_band = (0.3, 0.7)
        else:
            det.tile_band = None
        det.detect(img, tiling=tiled)  # warm up
        ms = []
        for _ in range(n if not tiled else max(5, n // 4)):
            t0 = time.perf_counter()
            det.detect(img, tiling=tiled)
            ms.append((time.perf_counter() - t0) * 1000)
        out[name] = {"median_ms": round(float(np.median(ms)), 1), "p99_ms": round(float(np.percentile(ms, 99)), 1),
                     "frames": len(ms)}
    # The network alone at 416x416 (one inference).
    blob = np.zeros((1, 3, 416, 416), np.float32)
    ms = []
    for _ in range(n):
        t0 = time.perf_counter()
        det.session.run(None, {det.input_name: blob})
        ms.append((time.perf_counter() - t0) * 1000)
    out["onnx_416x416_only"] = {"median_ms": round(float(np.median(ms)), 1),
                                "p99_ms": round(float(np.percentile(ms, 99)), 1), "frames": n}
    return out


def time_service(n: int) -> dict:
    """YOLO + pipeline on real frames (dog.jpg at 640x480), front and side alternately, one core."""
    import cv2

    from services.crossroad.detector import Detector
    from services.crossroad.pipeline import CrossroadPipeline

    det = Detector(threads=1)
    cfg = CrossroadConfig(speak=True)
    pipe = CrossroadPipeline(cfg, dm.load_profile())
    img = cv2.resize(cv2.imread(str(dm.shared_dir() / "data" / "images" / "dog.jpg")), (640, 480))
    ms_front, ms_side, ms_logic = [], [], []
    for k in range(n):
        t = k * 0.1
        shifted = np.roll(img, 4 * k, axis=1)  # the scene moves a little, so the tracker works
        t0 = time.perf_counter()
        dets = [(d.class_name, d.score, d.box_xyxy) for d in det.detect(shifted)]
        t1 = time.perf_counter()
        pipe.on_front(t, dets)
        pipe.step(t)
        t2 = time.perf_counter()
        dets = [(d.class_name, d.score, d.box_xyxy) for d in det.detect(shifted)]
        t3 = time.perf_counter()
        pipe.on_side("left", t + 0.05, dets)
        pipe.step(t + 0.05)
        t4 = time.perf_counter()
        ms_front.append((t2 - t0) * 1000)
        ms_side.append((t4 - t2) * 1000)
        ms_logic.append(((t2 - t1) + (t4 - t3)) * 1000 / 2)
    q = lambda v: {"median_ms": round(float(np.median(v)), 1), "p99_ms": round(float(np.percentile(v, 99)), 1)}
    return {"front_frame": q(ms_front), "side_frame": q(ms_side), "logic_only_per_frame": q(ms_logic), "frames": n}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=500)
    ap.add_argument("--seed", type=int, default=BENCH_SEED)
    ap.add_argument("--setups", default="webcam,hd_band,tele_band")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--frames", type=int, default=60, help="frames per timing")
    ap.add_argument("--remeasure", action="store_true", help="measure the detector profile again (~7 min)")
    ap.add_argument("--out", default=str(REPO / "results" / "crossroad.json"))
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    out_path = Path(args.out)
    out_path.parent.mkdir(parents=True, exist_ok=True)

    if args.remeasure:
        profile = dm.measure_profile()
        dm.DEFAULT_PROFILE_PATH.write_text(json.dumps(profile, indent=1) + "\n")
    profile = dm.load_profile()
    plot = dm.plot_profile(profile, out_path.parent / "crossroad_size_recall.png")
    print("== detector size-recall (real YOLOX-Nano, real crops of dog.jpg on real backgrounds) ==")
    print(dm.format_curve(profile))
    curve = {m: {o: [(b["height_px"], round(b["recall"], 3)) for b in v["objects"][o]["bins"]]
                 for o in v["objects"]} for m, v in profile["modes"].items()}
    reliable = {m: v.get("reliable_input_px_car") for m, v in profile["modes"].items()}
    print(f"recall >= {dm.RELIABLE_RECALL} for a car from {reliable} input px; "
          f"false positives per frame {[round(v['fp_per_frame'], 3) for v in profile['modes'].values()]}")

    print("\n== speed, one core (shared 2-core machine: noisy) ==")
    det_t = time_detector(args.frames)
    svc_t = time_service(max(10, args.frames // 2))
    print(f"{'what':<30} {'median ms':>10} {'p99 ms':>8}")
    for k, v in det_t.items():
        print(f"{'detector ' + k:<30} {v['median_ms']:>10} {v['p99_ms']:>8}")
    for k, v in svc_t.items():
        if isinstance(v, dict):
            print(f"{'service ' + k:<30} {v['median_ms']:>10} {v['p99_ms']:>8}")

    evals = {}
    for name in [s for s in args.setups.split(",") if s]:
        print(f"\n== decision on {args.scenarios} random crossings, set-up {name}: {SETUPS[name]} ==")
        s = evaluate(args.scenarios, args.seed, name, None, CrossroadConfig(), args.jobs)
        print(format_summary(s))
        evals[name] = s
    result = {
        "size_recall_curve": curve, "reliable_input_px_car": reliable,
        "fp_per_frame": {m: v["fp_per_frame"] for m, v in profile["modes"].items()},
        "profile_method": profile.get("method"), "plot": str(plot),
        "detector_timing": det_t, "service_timing": svc_t,
        "evaluation": evals,
        "false_cross_total": sum(e["false_cross"] for e in evals.values()),
        "scenarios_per_setup": args.scenarios,
        "note": "timings on a shared 2-core machine with ~7 other jobs: noisy",
    }
    out_path.write_text(json.dumps(result, indent=1, default=str) + "\n")
    write_effective(out_path.with_name(out_path.stem + ".config.json"),
                    {"crossroad": CrossroadConfig(), "setups": SETUPS, "seed": args.seed})
    print(f"\nfalse CROSS in total: {result['false_cross_total']}; wrote {out_path} and {plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
