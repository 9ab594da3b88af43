"""The real YOLOX-Nano model on a real photo, plus the pure pre/post-processing pieces."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from services.crossroad.detector import (Detector, KEPT_CLASSES, decode, letterbox, make_grids, nms,
                                         tile_origins)
from services.crossroad.lights import read_light
from wayguide.errors import InputError, ModelError

REPO = Path(__file__).resolve().parents[2]
DOG = REPO.parent / "shared" / "data" / "images" / "dog.jpg"


@pytest.fixture(scope="module")
def detector():
    return Detector()


@pytest.fixture(scope="module")
def dog():
    img = cv2.imread(str(DOG))
    assert img is not None, f"missing real test image {DOG}"
    return img


def test_real_model_finds_car_and_bicycle_in_dog_jpg(detector, dog):
    dets = detector.detect(dog)
    names = {d.class_name for d in dets if d.score >= 0.5}
    assert "bicycle" in names
    assert names & {"car", "truck"}, names
    car = next(d for d in dets if d.class_name in ("car", "truck"))
    # The pickup is in the upper right of the photo.
    x1, y1, x2, y2 = car.box_xyxy
    assert x1 > dog.shape[1] / 2 and y2 < dog.shape[0] / 2
    bike = next(d for d in dets if d.class_name == "bicycle")
    assert bike.height_px > 200
    # No dog in the output: only vehicle classes and traffic lights are kept.
    assert all(d.class_id in KEPT_CLASSES for d in dets)


def test_tiling_keeps_the_same_objects_without_cut_duplicates(detector, dog):
    plain = detector.detect(dog, tiling=False)
    tiled = detector.detect(dog, tiling=True)
    assert {d.class_name for d in plain if d.score > 0.5} <= {d.class_name for d in tiled}
    bikes = [d for d in tiled if d.class_name == "bicycle" and d.score > 0.5]
    assert len(bikes) == 1


def test_letterbox_is_top_left_with_pad_114():
    img = np.zeros((240, 640, 3), np.uint8)
    canvas, scale = letterbox(img, 416)
    assert scale == pytest.approx(0.65)
    assert canvas.shape == (416, 416, 3)
    assert canvas[0, 0, 0] == 0 and canvas[-1, -1, 0] == 114


def test_decode_uses_grid_offset_and_stride():
    grids, strides = make_grids(416)
    assert grids.shape == (3549, 2)
    out = np.zeros((3549, 85), np.float32)
    out[53, :2] = 0.5  # second row of the stride-8 grid, column 1
    d = decode(out, grids, strides)
    assert d[53, 0] == pytest.approx((0.5 + 1) * 8) and d[53, 1] == pytest.approx((0.5 + 1) * 8)
    assert d[53, 2] == pytest.approx(8.0)  # exp(0) * stride


def test_nms_and_tiles():
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60]], np.float32)
    assert nms(boxes, np.array([0.9, 0.8, 0.7]), 0.45) == [0, 2]
    origins = tile_origins(1280, 416)
    assert origins[0] == 0 and origins[-1] == 1280 - 416
    assert all(b - a <= 416 - 64 for a, b in zip(origins, origins[1:]))


def test_bad_input_and_missing_model(detector, tmp_path):
    with pytest.raises(InputError):
        detector.detect(np.zeros((10, 10), np.uint8))
    with pytest.raises(ModelError):
        Detector(tmp_path / "none.onnx")


def _light(color_bgr):
    img = np.full((60, 30, 3), 30, np.uint8)
    cv2.circle(img, (15, 15 if color_bgr[2] > 200 else 45), 9, color_bgr, -1)
    return img


def test_light_colour_reading():
    red = read_light(_light((30, 30, 255)), (0, 0, 30, 60))
    green = read_light(_light((80, 255, 40)), (0, 0, 30, 60))
    dark = read_light(np.full((60, 30, 3), 30, np.uint8), (0, 0, 30, 60))
    tiny = read_light(_light((30, 30, 255)), (0, 0, 5, 6))
    assert red.state == "red" and red.trusted
    assert green.state == "green" and green.trusted
    assert dark.state == "unknown" and not dark.trusted
    assert tiny.state == "unknown" and not tiny.trusted
