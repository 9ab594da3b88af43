"""YOLOX vehicle and traffic-light detector on onnxruntime (pure: image in, detections out).

The model layout (see ``models/LICENSE-yolox.md`` and ``../shared/data/README.md``): input
``images`` float32 [1, 3, S, S], BGR 0-255, letterboxed top-left with pad value 114; output
[1, N, 85] with, per grid cell of strides 8, 16 and 32, cx, cy, w, h (grid-relative, decoded with
the grid offset and exp), objectness and 80 class scores (already sigmoid).

Optional tiling runs the model also on native-resolution S x S tiles of the frame: small (far)
vehicles keep their pixels instead of being shrunk by the letterbox, which extends the range
(measured in ``detector_model``), at the cost of one inference per tile.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from wayguide.errors import InputError, ModelError

log = logging.getLogger(__name__)

#: The model shipped with the package.
DEFAULT_MODEL_PATH = Path(__file__).resolve().parent / "models" / "yolox_nano.onnx"
#: YOLOX output strides (feature map cell sizes in input pixels).
STRIDES = (8, 16, 32)
#: Letterbox pad value the model was trained with.
PAD_VALUE = 114
#: COCO class ids we care about.
VEHICLE_CLASSES: dict[int, str] = {1: "bicycle", 2: "car", 3: "motorcycle", 5: "bus", 7: "truck"}
TRAFFIC_LIGHT_CLASS: dict[int, str] = {9: "traffic light"}
KEPT_CLASSES: dict[int, str] = {**VEHICLE_CLASSES, **TRAFFIC_LIGHT_CLASS}
#: Score (objectness x class) below which a box is dropped; 0.3 keeps the far, faint vehicles
#: that the tracker needs to confirm over frames (the measured profile is made at this value).
DEFAULT_SCORE_THRESHOLD = 0.3
#: NMS IoU: YOLOX's own demo value.
DEFAULT_NMS_IOU = 0.45
#: Tiles overlap by at least this many native pixels so a vehicle on a seam is whole in one tile.
MIN_TILE_OVERLAP_PX = 64
#: Tile passes are there for small (far) objects: boxes taller than this share of the tile are
#: left to the whole-frame pass (a big object cut by a tile gives a partial box).
TILE_MAX_BOX_FRACTION = 0.4
#: A tile box this close to an inner tile edge is a cut object: dropped (it is whole elsewhere).
TILE_EDGE_PX = 2.0


@dataclass
class RawDetection:
    class_id: int
    class_name: str
    score: float
    box_xyxy: tuple[float, float, float, float]

    @property
    def height_px(self) -> float:
        return self.box_xyxy[3] - self.box_xyxy[1]

    @property
    def width_px(self) -> float:
        return self.box_xyxy[2] - self.box_xyxy[0]


def letterbox(image: np.ndarray, size: int) -> tuple[np.ndarray, float]:
    """Resize keeping aspect ratio into a ``size`` x ``size`` canvas (top-left), pad 114.

    Returns the canvas (HxWx3 uint8) and the scale applied (input px per source px).
    """
    h, w = image.shape[:2]
    scale = min(size / h, size / w)
    nh, nw = max(1, int(round(h * scale))), max(1, int(round(w * scale)))
    canvas = np.full((size, size, 3), PAD_VALUE, np.uint8)
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    canvas[:nh, :nw] = cv2.resize(image, (nw, nh), interpolation=interp)
    return canvas, scale


def make_grids(size: int, strides: tuple[int, ...] = STRIDES) -> tuple[np.ndarray, np.ndarray]:
    """Grid offsets (N, 2) and strides (N, 1) for decoding a ``size`` input."""
    grids, expanded = [], []
    for s in strides:
        n = size // s
        yv, xv = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        grids.append(np.stack((xv, yv), 2).reshape(-1, 2))
        expanded.append(np.full((n * n, 1), s))
    return np.concatenate(grids).astype(np.float32), np.concatenate(expanded).astype(np.float32)


def decode(output: np.ndarray, grids: np.ndarray, strides: np.ndarray) -> np.ndarray:
    """Raw YOLOX output (N, 85) -> (N, 85) with boxes as cx, cy, w, h in input pixels."""
    out = output.astype(np.float32, copy=True)
    out[:, :2] = (out[:, :2] + grids) * strides
    out[:, 2:4] = np.exp(np.clip(out[:, 2:4], -10, 10)) * strides
    return out


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> list[int]:
    """Greedy NMS over xyxy boxes; returns kept indices, best first."""
    order = np.argsort(-scores)
    keep: list[int] = []
    area = np.maximum(0, boxes[:, 2] - boxes[:, 0]) * np.maximum(0, boxes[:, 3] - boxes[:, 1])
    while order.size:
        i = int(order[0])
        keep.append(i)
        rest = order[1:]
        xx1 = np.maximum(boxes[i, 0], boxes[rest, 0])
        yy1 = np.maximum(boxes[i, 1], boxes[rest, 1])
        xx2 = np.minimum(boxes[i, 2], boxes[rest, 2])
        yy2 = np.minimum(boxes[i, 3], boxes[rest, 3])
        inter = np.maximum(0, xx2 - xx1) * np.maximum(0, yy2 - yy1)
        iou = inter / np.maximum(area[i] + area[rest] - inter, 1e-9)
        order = rest[iou <= iou_threshold]
    return keep


def iou_xyxy(a, b) -> float:
    x1, y1 = max(a[0], b[0]), max(a[1], b[1])
    x2, y2 = min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, x2 - x1) * max(0.0, y2 - y1)
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def tile_origins(length: int, tile: int, min_overlap: int = MIN_TILE_OVERLAP_PX) -> list[int]:
    """Start offsets of tiles of ``tile`` px covering ``length`` px with at least ``min_overlap``."""
    if length <= tile:
        return [0]
    n = int(np.ceil((length - min_overlap) / (tile - min_overlap)))
    return [int(round(i * (length - tile) / (n - 1))) for i in range(n)]


#: A box lying this much inside a better box of the same group is a part (a wheel), not a vehicle.
CONTAINED_FRACTION = 0.7


def drop_contained(dets: list[RawDetection]) -> list[RawDetection]:
    """Drop boxes mostly inside a higher-scoring box of the same group (input sorted by score)."""
    kept: list[RawDetection] = []
    for d in dets:
        a = d.box_xyxy
        area = max(1e-9, (a[2] - a[0]) * (a[3] - a[1]))
        inside = False
        for k in kept:
            if (k.class_id in VEHICLE_CLASSES) != (d.class_id in VEHICLE_CLASSES):
                continue
            b = k.box_xyxy
            inter = max(0.0, min(a[2], b[2]) - max(a[0], b[0])) * max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
            if inter / area > CONTAINED_FRACTION:
                inside = True
                break
        if not inside:
            kept.append(d)
    return kept


class Detector:
    """YOLOX on onnxruntime. ``detect(bgr)`` -> list of RawDetection in source pixels."""

    def __init__(self, model_path: str | os.PathLike | None = None, threads: int = 1,
                 score_threshold: float = DEFAULT_SCORE_THRESHOLD, nms_iou: float = DEFAULT_NMS_IOU,
                 tiling: bool = False, classes: dict[int, str] | None = None,
                 tile_band: tuple[float, float] | None = None) -> None:
        import onnxruntime as ort  # heavy import kept local so other modules stay light

        path = Path(model_path) if model_path else DEFAULT_MODEL_PATH
        if not path.is_file():
            raise ModelError(f"detector model: expected an ONNX file at {path}, found none")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own types; turn them into one clear error
            raise ModelError(f"detector model {path}: onnxruntime could not load it ({exc})") from None
        inp = self.session.get_inputs()[0]
        shape = inp.shape
        if len(shape) != 4 or shape[1] != 3 or not isinstance(shape[2], int) or shape[2] != shape[3]:
            raise ModelError(f"detector model {path}: expected input [1,3,S,S], got {shape}")
        self.input_name = inp.name
        self.size = int(shape[2])
        self.grids, self.strides = make_grids(self.size)
        out_shape = self.session.get_outputs()[0].shape
        n_cells = self.grids.shape[0]
        if len(out_shape) != 3 or (isinstance(out_shape[1], int) and out_shape[1] != n_cells) or out_shape[2] < 85:
            raise ModelError(f"detector model {path}: expected output [1,{n_cells},85], got {out_shape}")
        self.model_name = path.stem
        self.score_threshold = score_threshold
        self.nms_iou = nms_iou
        self.tiling = tiling
        # Tile only a horizontal band (fractions of the image height): on a side camera looking
        # along the road the far, small vehicles are near the horizon; the whole-frame pass
        # still covers the rest. None tiles the whole frame.
        self.tile_band = tile_band
        self.classes = dict(classes or KEPT_CLASSES)
        self.last_inference_ms = 0.0
        self.inferences = 0

    # -- one pass --------------------------------------------------------------------------
    def _infer(self, canvas: np.ndarray) -> np.ndarray:
        blob = np.ascontiguousarray(canvas.transpose(2, 0, 1)[None].astype(np.float32))
        out = self.session.run(None, {self.input_name: blob})[0][0]
        self.inferences += 1
        return decode(out, self.grids, self.strides)

    def _candidates(self, canvas: np.ndarray, scale: float, dx: float, dy: float,
                    tile: tuple[int, int, int, int] | None = None):
        """Boxes, scores, class ids of one pass; ``tile`` = (x0, y0, image w, image h) for tiles."""
        pred = self._infer(canvas)
        ids = np.fromiter(self.classes.keys(), int)
        cls_scores = pred[:, 5 + ids] * pred[:, 4:5]
        best = cls_scores.argmax(1)
        score = cls_scores[np.arange(len(best)), best]
        sel = score >= self.score_threshold
        if not np.any(sel):
            return np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, int)
        p = pred[sel]
        boxes = np.stack([p[:, 0] - p[:, 2] / 2, p[:, 1] - p[:, 3] / 2,
                          p[:, 0] + p[:, 2] / 2, p[:, 1] + p[:, 3] / 2], 1) / scale
        boxes[:, [0, 2]] += dx
        boxes[:, [1, 3]] += dy
        score, cls = score[sel], ids[best[sel]]
        if tile is not None:
            x0, y0, img_w, img_h = tile
            x1, y1 = x0 + self.size, y0 + self.size
            small = (boxes[:, 3] - boxes[:, 1]) < TILE_MAX_BOX_FRACTION * self.size
            cut = ((boxes[:, 0] < x0 + TILE_EDGE_PX) & (x0 > 0)) | ((boxes[:, 1] < y0 + TILE_EDGE_PX) & (y0 > 0)) \
                | ((boxes[:, 2] > x1 - TILE_EDGE_PX) & (x1 < img_w)) | ((boxes[:, 3] > y1 - TILE_EDGE_PX) & (y1 < img_h))
            keep = small & ~cut
            boxes, score, cls = boxes[keep], score[keep], cls[keep]
        return boxes, score, cls

    def detect(self, bgr: np.ndarray, tiling: bool | None = None) -> list[RawDetection]:
        """Detect vehicles and traffic lights; boxes in source pixels, clipped to the image."""
        if not isinstance(bgr, np.ndarray) or bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
            got = getattr(bgr, "shape", type(bgr).__name__)
            raise InputError(f"detector input: expected an HxWx3 uint8 BGR image, got {got}")
        t0 = time.perf_counter()
        h, w = bgr.shape[:2]
        canvas, scale = letterbox(bgr, self.size)
        parts = [self._candidates(canvas, scale, 0.0, 0.0)]
        use_tiles = self.tiling if tiling is None else tiling
        if use_tiles and (h > self.size or w > self.size):
            if self.tile_band is not None:
                ya, yb = self.tile_band[0] * h, self.tile_band[1] * h
                rows = [y for y in tile_origins(h, self.size) if y < yb and y + self.size > ya]
                if yb - ya <= self.size:
                    rows = [int(np.clip((ya + yb) / 2 - self.size / 2, 0, max(0, h - self.size)))]
            else:
                rows = tile_origins(h, self.size)
            for y0 in rows:
                for x0 in tile_origins(w, self.size):
                    crop = bgr[y0:y0 + self.size, x0:x0 + self.size]
                    tile_canvas, tile_scale = letterbox(crop, self.size) if crop.shape[:2] != (self.size, self.size) \
                        else (crop, 1.0)
                    parts.append(self._candidates(tile_canvas, tile_scale, float(x0), float(y0), (x0, y0, w, h)))
        boxes = np.concatenate([p[0] for p in parts])
        scores = np.concatenate([p[1] for p in parts])
        cls = np.concatenate([p[2] for p in parts])
        result: list[RawDetection] = []
        # Vehicles share one NMS (a pickup scored both "car" and "truck" is one vehicle, else the
        # tracker would see two); traffic lights have their own.
        vehicle = np.isin(cls, list(VEHICLE_CLASSES))
        for group in (vehicle, ~vehicle):
            idx = np.flatnonzero(group)
            if idx.size == 0:
                continue
            for k in nms(boxes[idx], scores[idx], self.nms_iou):
                i = idx[k]
                b = boxes[i]
                x1, y1 = float(np.clip(b[0], 0, w)), float(np.clip(b[1], 0, h))
                x2, y2 = float(np.clip(b[2], 0, w)), float(np.clip(b[3], 0, h))
                if x2 - x1 < 1 or y2 - y1 < 1:
                    continue
                result.append(RawDetection(int(cls[i]), self.classes[int(cls[i])], float(scores[i]), (x1, y1, x2, y2)))
        result.sort(key=lambda d: -d.score)
        result = drop_contained(result)
        self.last_inference_ms = (time.perf_counter() - t0) * 1000.0
        return result
