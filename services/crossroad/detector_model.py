"""The simulator's detector model, and the measurement that gives it its numbers.

A COCO detector does not see drawn boxes as cars, so simulated crossings go through this model:
true boxes -> detections, with the miss rate, box jitter and false positives that the REAL
YOLOX-Nano shows as a function of box size. Those numbers are measured by :func:`measure_profile`:
real objects cut from a real photo (``../shared/data/images/dog.jpg``: the pickup and the
bicycle) are rescaled to many heights and pasted at random places onto real backgrounds (the
real RGB frames of ``../shared/data/rgbd/slambook2-ch5``, mirrored too), then the real model runs
on each frame, whole-frame letterboxed and tiled.

The profile is stored against the box height *in network input pixels* (native height times the
letterbox scale, or 1 for native tiles), so it carries over to cameras of other resolutions.

Run ``python -m services.crossroad.detector_model`` to measure again and rewrite
``models/detector_profile.json`` and ``results/crossroad_size_recall.png``.

Not measured (assumed, and said so in the profile): how strongly misses of one vehicle correlate
from frame to frame (:data:`MISS_CORRELATION`); real video has less independent frames than
random pastes, so we assume a strong correlation, which is the harder case for the tracker.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wayguide.errors import InputError

log = logging.getLogger(__name__)

PACKAGE_DIR = Path(__file__).resolve().parent
REPO_ROOT = PACKAGE_DIR.parents[1]
DEFAULT_PROFILE_PATH = PACKAGE_DIR / "models" / "detector_profile.json"

#: Native box heights (px, on a 640x480 frame) at which the real model is measured.
MEASURE_HEIGHTS_PX = (8, 10, 12, 14, 16, 20, 24, 28, 32, 40, 48, 56, 64, 80, 96, 128, 160, 220)
#: Pastes per height and object: enough for a recall to +-0.1 at 1 sigma.
MEASURE_TRIALS = 14
#: A pasted object counts as found with a vehicle box of IoU >= this (the usual COCO 0.5).
MATCH_IOU = 0.5
#: Recall at or above which (for this and every larger size) we call the detector reliable.
RELIABLE_RECALL = 0.9
#: Assumed frame-to-frame correlation of misses of one vehicle (Gaussian copula, 0..1).
MISS_CORRELATION = 0.6
#: Classes that use the bicycle curve, and the height of the smallest of them with its rider.
TWO_WHEELERS = ("bicycle", "motorcycle")
TWO_WHEELER_HEIGHT_M = 1.6
#: A vehicle less visible than this (occluded by a nearer one) is missed.
MIN_VISIBLE_FRACTION = 0.5
#: A vehicle cut by the image edge is still found (COCO is full of truncated cars) when this
#: share of it is in the image, or when its visible part spans this share of the image width.
MIN_IN_IMAGE_FRACTION = 0.3
MIN_TRUNCATED_WIDTH_FRACTION = 0.3


def shared_dir() -> Path:
    env = os.environ.get("WAYGUIDE_SHARED_DIR")
    return Path(env) if env else REPO_ROOT.parent / "shared"


# ------------------------------------------------------------------------------------------------
# The profile and the model used by the simulator
# ------------------------------------------------------------------------------------------------

@dataclass
class SizeProfile:
    """Measured per-height statistics of one detection mode (letterbox or tiled)."""

    input_px: np.ndarray        # box height in network input px (ascending)
    recall: np.ndarray
    sigma_center: np.ndarray    # centre error / box height (1 sigma)
    sigma_log_size: np.ndarray  # log(detected/true) of width and height (1 sigma)
    fp_per_frame: float         # vehicle false positives per frame on real backgrounds

    def recall_at(self, h_input_px: float) -> float:
        return float(np.interp(h_input_px, self.input_px, self.recall, left=0.0, right=self.recall[-1]))

    def reliable_input_px(self, min_recall: float = RELIABLE_RECALL) -> float:
        """Smallest measured height from which recall stays >= ``min_recall`` (inf if never)."""
        ok = self.recall >= min_recall
        for i in range(len(ok)):
            if ok[i:].all():
                return float(self.input_px[i])
        return math.inf


def load_profile(path: str | os.PathLike | None = None) -> dict:
    p = Path(path) if path else DEFAULT_PROFILE_PATH
    if not p.is_file():
        raise InputError(f"detector profile: expected {p} (run python -m services.crossroad.detector_model)")
    return json.loads(p.read_text())


def size_profile(profile: dict, mode: str = "letterbox", obj: str = "car") -> SizeProfile:
    try:
        m = profile["modes"][mode]
        bins = m["objects"][obj]["bins"]
    except KeyError:
        raise InputError(f"detector profile: no mode {mode!r} / object {obj!r}") from None
    bins = sorted(bins, key=lambda b: b["input_px"])
    f = lambda k, default=0.0: np.array([b[k] if b[k] is not None else default for b in bins], float)
    return SizeProfile(f("input_px"), f("recall"), np.maximum(f("sigma_center", 0.05), 0.01),
                       np.maximum(f("sigma_log_size", 0.05), 0.01), float(m["fp_per_frame"]))


def input_scale(image_w: int, image_h: int, tiled: bool, model_size: int = 416) -> float:
    """Network input px per native px for a small object in an image of this size."""
    if tiled:
        return 1.0
    return min(1.0, model_size / image_w, model_size / image_h)


def reliable_range_m(profile: SizeProfile, fy_px: float, image_w: int, image_h: int, tiled: bool,
                     object_height_m: float, model_size: int = 416) -> float:
    """Distance up to which a vehicle of ``object_height_m`` is reliably detected."""
    h_in = profile.reliable_input_px()
    if not math.isfinite(h_in):
        return 0.0
    h_native = h_in / input_scale(image_w, image_h, tiled, model_size)
    return fy_px * object_height_m / h_native


def models_for(profile: dict, image_w: int, image_h: int, tiled: bool, rng, tile_band=None) -> "DetectorModel":
    """The detector model of one camera with the car and two-wheeler curves of ``profile``."""
    mode = "tiled" if tiled else "letterbox"
    return DetectorModel(size_profile(profile, mode, "car"), image_w, image_h, tiled, rng, tile_band=tile_band,
                         letterbox_profile=size_profile(profile, "letterbox", "car"),
                         two_wheeler=(size_profile(profile, mode, "bicycle"),
                                      size_profile(profile, "letterbox", "bicycle")))


def reliable_range_all_m(profile: dict, fy_px: float, image_w: int, image_h: int, tiled: bool,
                         car_height_m: float, model_size: int = 416) -> tuple[float, str]:
    """The shortest reliable range over cars and two-wheelers, and which one limits it."""
    mode = "tiled" if tiled else "letterbox"
    car = reliable_range_m(size_profile(profile, mode, "car"), fy_px, image_w, image_h, tiled, car_height_m, model_size)
    two = reliable_range_m(size_profile(profile, mode, "bicycle"), fy_px, image_w, image_h, tiled,
                           TWO_WHEELER_HEIGHT_M, model_size)
    return (car, "car") if car <= two else (two, "two-wheeler")


@dataclass
class TrueBox:
    """A vehicle as the camera sees it: box in px, class, and the visible share of the box."""

    object_id: int
    class_name: str
    box_xyxy: tuple[float, float, float, float]
    visible_fraction: float = 1.0     # share not hidden by nearer objects
    in_image_fraction: float = 1.0    # share of the (unclipped) box inside the image


class DetectorModel:
    """True boxes -> detections with measured misses, jitter and false positives."""

    def __init__(self, profile: SizeProfile, image_w: int, image_h: int, tiled: bool = False,
                 rng: np.random.Generator | None = None, correlation: float = MISS_CORRELATION,
                 model_size: int = 416, tile_band: tuple[float, float] | None = None,
                 letterbox_profile: SizeProfile | None = None,
                 two_wheeler: tuple[SizeProfile, SizeProfile] | None = None) -> None:
        """``profile`` is the mode's measured car profile; with a ``tile_band`` (tiled mode), boxes
        outside the band are seen only by the whole-frame pass (``letterbox_profile``).
        ``two_wheeler``: (mode profile, letterbox profile) measured on the bicycle, used for
        bicycles and motorcycles (YOLOX-Nano needs them much bigger than cars)."""
        self.p = profile
        self.p_frame = letterbox_profile or profile
        self.p2 = two_wheeler
        self.w, self.h = image_w, image_h
        self.tiled = tiled
        self.scale = input_scale(image_w, image_h, tiled, model_size)
        self.frame_scale = input_scale(image_w, image_h, False, model_size)
        self.tile_band = tile_band
        self.rng = rng or np.random.default_rng(0)
        self.rho = float(correlation)
        self._latent: dict[int, float] = {}

    def _detected(self, object_id: int, recall: float) -> bool:
        from statistics import NormalDist

        z_obj = self._latent.get(object_id)
        if z_obj is None:
            z_obj = self._latent[object_id] = float(self.rng.standard_normal())
        # Slowly drifting latent (AR(1)) so an object is not hidden or seen forever.
        z_obj = 0.95 * z_obj + math.sqrt(1 - 0.95 ** 2) * float(self.rng.standard_normal())
        self._latent[object_id] = z_obj
        z = math.sqrt(self.rho) * z_obj + math.sqrt(1 - self.rho) * float(self.rng.standard_normal())
        return NormalDist().cdf(z) < recall

    def detect(self, truths: list[TrueBox]) -> list[tuple[str, float, tuple[float, float, float, float], int | None]]:
        """Returns (class_name, score, box_xyxy, true object id or None for a false positive)."""
        out = []
        for t in truths:
            x1, y1, x2, y2 = t.box_xyxy
            x1, y1, x2, y2 = max(0.0, x1), max(0.0, y1), min(float(self.w), x2), min(float(self.h), y2)
            bw, bh = x2 - x1, y2 - y1
            if bw < 1 or bh < 1 or t.visible_fraction < MIN_VISIBLE_FRACTION:
                continue
            if t.in_image_fraction < MIN_IN_IMAGE_FRACTION and bw < MIN_TRUNCATED_WIDTH_FRACTION * self.w:
                continue
            p_mode, p_frame = self.p, self.p_frame
            if self.p2 is not None and t.class_name in TWO_WHEELERS:
                p_mode, p_frame = self.p2
            prof, scale = p_mode, self.scale
            cy_rel = (y1 + y2) / 2 / self.h
            if self.tiled and self.tile_band is not None and not (self.tile_band[0] <= cy_rel <= self.tile_band[1]):
                prof, scale = p_frame, self.frame_scale
            h_in = bh * scale
            if not self._detected(t.object_id, prof.recall_at(h_in)):
                continue
            sc = float(np.interp(h_in, prof.input_px, prof.sigma_center))
            ss = float(np.interp(h_in, prof.input_px, prof.sigma_log_size))
            cx = (x1 + x2) / 2 + self.rng.normal(0, sc) * bh
            cy = (y1 + y2) / 2 + self.rng.normal(0, sc) * bh
            w = bw * math.exp(self.rng.normal(0, ss))
            h = bh * math.exp(self.rng.normal(0, ss))
            score = float(np.clip(0.3 + 0.6 * prof.recall_at(h_in) + self.rng.normal(0, 0.05), 0.3, 0.99))
            out.append((t.class_name, score, (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2), t.object_id))
        for _ in range(int(self.rng.poisson(self.p.fp_per_frame))):
            h = float(self.rng.uniform(10, 60))
            w = h * float(self.rng.uniform(0.8, 2.0))
            x = float(self.rng.uniform(0, self.w - w))
            y = float(self.rng.uniform(0, self.h - h))
            out.append(("car", float(self.rng.uniform(0.3, 0.5)), (x, y, x + w, y + h), None))
        return out


# ------------------------------------------------------------------------------------------------
# Measurement on real images with the real model
# ------------------------------------------------------------------------------------------------

def _backgrounds() -> list[np.ndarray]:
    import cv2

    folder = shared_dir() / "data" / "rgbd" / "slambook2-ch5" / "rgb"
    imgs = [cv2.imread(str(p)) for p in sorted(folder.glob("*.png"))]
    imgs = [cv2.resize(i, (640, 480)) for i in imgs if i is not None]
    if not imgs:
        raise InputError(f"detector profile: expected real background frames in {folder}")
    return imgs + [cv2.flip(i, 1) for i in imgs]


def _objects(detector) -> dict[str, np.ndarray]:
    """Crops of the real pickup and bicycle from dog.jpg, boxes found by the real model."""
    import cv2

    path = shared_dir() / "data" / "images" / "dog.jpg"
    img = cv2.imread(str(path))
    if img is None:
        raise InputError(f"detector profile: expected the real image {path}")
    dets = detector.detect(img, tiling=False)
    crops = {}
    for name, classes in (("car", ("car", "truck")), ("bicycle", ("bicycle",))):
        best = next((d for d in dets if d.class_name in classes), None)
        if best is None:
            raise InputError(f"detector profile: the model found no {name} in {path}")
        x1, y1, x2, y2 = (int(round(v)) for v in best.box_xyxy)
        crops[name] = img[y1:y2, x1:x2].copy()
    return crops


def _measure_mode(detector, crops, backgrounds, tiled: bool, rng, trials: int, heights) -> dict:
    import cv2
    from services.crossroad.detector import VEHICLE_CLASSES, iou_xyxy

    mode = {"tiled": tiled, "frame_px": [640, 480], "objects": {}}
    fp_total, frames, ms = 0, 0, []
    for bg in backgrounds:  # false positives on the bare real backgrounds
        dets = detector.detect(bg, tiling=tiled)
        fp_total += sum(1 for d in dets if d.class_id in VEHICLE_CLASSES)
        frames += 1
    for name, crop in crops.items():
        bins = []
        for h in heights:
            w = max(2, int(round(crop.shape[1] * h / crop.shape[0])))
            if w >= 620 or h >= 460:
                continue
            small = cv2.resize(crop, (w, h), interpolation=cv2.INTER_AREA)
            found, center_err, size_err, scores = 0, [], [], []
            for _ in range(trials):
                bg = backgrounds[int(rng.integers(len(backgrounds)))].copy()
                x0 = int(rng.integers(0, 640 - w))
                y0 = int(rng.integers(0, 480 - h))
                bg[y0:y0 + h, x0:x0 + w] = small
                truth = (x0, y0, x0 + w, y0 + h)
                t0 = time.perf_counter()
                dets = detector.detect(bg, tiling=tiled)
                ms.append((time.perf_counter() - t0) * 1000)
                vehicles = [d for d in dets if d.class_id in VEHICLE_CLASSES]
                match = max(vehicles, key=lambda d: iou_xyxy(d.box_xyxy, truth), default=None)
                ok = match is not None and iou_xyxy(match.box_xyxy, truth) >= MATCH_IOU
                fp_total += len(vehicles) - (1 if ok else 0)
                frames += 1
                if ok:
                    found += 1
                    b = match.box_xyxy
                    center_err += [((b[0] + b[2]) / 2 - (x0 + w / 2)) / h, ((b[1] + b[3]) / 2 - (y0 + h / 2)) / h]
                    size_err += [math.log((b[2] - b[0]) / w), math.log((b[3] - b[1]) / h)]
                    scores.append(match.score)
            scale = 1.0 if tiled else 416 / 640
            bins.append({
                "height_px": h, "input_px": round(h * scale, 2), "trials": trials, "found": found,
                "recall": found / trials,
                "sigma_center": float(np.std(center_err)) if len(center_err) > 3 else None,
                "sigma_log_size": float(np.std(size_err)) if len(size_err) > 3 else None,
                "mean_score": float(np.mean(scores)) if scores else None,
            })
            log.info("%s %s h=%3d px recall %.2f", "tiled" if tiled else "letterbox", name, h, found / trials)
        mode["objects"][name] = {"bins": bins}
    mode["fp_per_frame"] = fp_total / max(1, frames)
    mode["frames"] = frames
    mode["ms_per_frame_median"] = float(np.median(ms)) if ms else None
    return mode


def measure_profile(trials: int = MEASURE_TRIALS, seed: int = 0, heights=MEASURE_HEIGHTS_PX) -> dict:
    from services.crossroad.detector import Detector

    detector = Detector(threads=1)
    rng = np.random.default_rng(seed)
    crops = _objects(detector)
    bgs = _backgrounds()
    profile = {
        "model": detector.model_name, "model_input_px": detector.size,
        "score_threshold": detector.score_threshold, "match_iou": MATCH_IOU,
        "reliable_recall": RELIABLE_RECALL,
        "method": ("real YOLOX-Nano on real crops (pickup, bicycle) from ../shared/data/images/dog.jpg, "
                   "rescaled (INTER_AREA) and pasted at random positions on the real 640x480 frames of "
                   "../shared/data/rgbd/slambook2-ch5/rgb (and their mirrors)"),
        "assumed_not_measured": {"miss_correlation": MISS_CORRELATION,
                                 "note": "frame-to-frame correlation of misses; indoor backgrounds, one car"},
        "seed": seed, "modes": {},
    }
    for tiled in (False, True):
        profile["modes"]["tiled" if tiled else "letterbox"] = _measure_mode(detector, crops, bgs, tiled, rng,
                                                                            trials, heights)
    for name, mode in profile["modes"].items():
        sp = size_profile(profile, name, "car")
        mode["reliable_input_px_car"] = sp.reliable_input_px()
    return profile


def plot_profile(profile: dict, path: str | os.PathLike) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for mode, style in (("letterbox", "-o"), ("tiled", "--s")):
        for obj in ("car", "bicycle"):
            bins = profile["modes"][mode]["objects"][obj]["bins"]
            ax.plot([b["height_px"] for b in bins], [b["recall"] for b in bins], style,
                    label=f"{obj}, {mode} (640x480 frame)")
    ax.axhline(RELIABLE_RECALL, color="grey", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_xlabel("box height on the 640x480 frame [px]")
    ax.set_ylabel("recall (IoU >= 0.5)")
    ax.set_title("YOLOX-Nano size-recall, real crops from dog.jpg on real backgrounds")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def format_curve(profile: dict) -> str:
    lines = ["height_px  " + "  ".join(f"{m[:6]}/{o[:4]}" for m in ("letterbox", "tiled") for o in ("car", "bicycle"))]
    mode0 = profile["modes"]["letterbox"]["objects"]["car"]["bins"]
    for i, b in enumerate(mode0):
        row = [f"{b['height_px']:>9d}"]
        for m in ("letterbox", "tiled"):
            for o in ("car", "bicycle"):
                bins = {x["height_px"]: x for x in profile["modes"][m]["objects"][o]["bins"]}
                r = bins.get(b["height_px"])
                row.append(f"{r['recall']:>11.2f}" if r else f"{'-':>11}")
        lines.append("  ".join(row))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from wayguide.logs import setup_logging

    ap = argparse.ArgumentParser(description="measure the detector size profile on real images")
    ap.add_argument("--trials", type=int, default=MEASURE_TRIALS)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(DEFAULT_PROFILE_PATH))
    ap.add_argument("--plot", default=str(REPO_ROOT / "results" / "crossroad_size_recall.png"))
    args = ap.parse_args(argv)
    setup_logging()
    profile = measure_profile(args.trials, args.seed)
    Path(args.out).write_text(json.dumps(profile, indent=1) + "\n")
    plot_profile(profile, args.plot)
    print(format_curve(profile))
    print(f"wrote {args.out} and {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
