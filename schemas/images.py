"""Image payload helpers: numpy <-> ColorImage / DepthImage / MaskImage, raw or compressed.

Raw on one host (no CPU spent), JPEG colour and lossless PNG depth across hosts.
"""

from __future__ import annotations

import cv2
import numpy as np

from schemas.messages import ColorImage, DepthImage, Header, MaskImage
from wayguide.errors import SchemaError

#: JPEG quality for colour across hosts: 90 keeps corners trackable for optical flow.
JPEG_QUALITY = 90
#: PNG compression level for depth: 1 is fast and still lossless.
PNG_LEVEL = 1


def color_msg(header: Header, bgr: np.ndarray, compress: bool = False) -> ColorImage:
    if bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
        raise SchemaError(f"ColorImage: expected HxWx3 uint8, got {bgr.shape} {bgr.dtype}")
    h, w = bgr.shape[:2]
    if compress:
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise SchemaError("ColorImage: JPEG encoding failed")
        return ColorImage(header, w, h, "jpeg", buf.tobytes())
    return ColorImage(header, w, h, "bgr8", np.ascontiguousarray(bgr).tobytes())


def color_array(msg: ColorImage) -> np.ndarray:
    if msg.encoding == "bgr8":
        return np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width, 3)
    img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
    if img is None or img.shape[:2] != (msg.height, msg.width):
        got = None if img is None else img.shape
        raise SchemaError(f"ColorImage.data: expected a {msg.width}x{msg.height} JPEG, got {got}")
    return img


def depth_msg(header: Header, depth: np.ndarray, depth_units_m: float, compress: bool = False) -> DepthImage:
    if depth.ndim != 2 or depth.dtype != np.uint16:
        raise SchemaError(f"DepthImage: expected HxW uint16, got {depth.shape} {depth.dtype}")
    h, w = depth.shape
    if compress:
        ok, buf = cv2.imencode(".png", depth, [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL])
        if not ok:
            raise SchemaError("DepthImage: PNG encoding failed")
        return DepthImage(header, w, h, depth_units_m, "png", buf.tobytes())
    return DepthImage(header, w, h, depth_units_m, "16UC1", np.ascontiguousarray(depth).tobytes())


def depth_array(msg: DepthImage) -> np.ndarray:
    """Raw uint16 depth (multiply by ``msg.depth_units_m`` for metres)."""
    if msg.encoding == "16UC1":
        return np.frombuffer(msg.data, np.uint16).reshape(msg.height, msg.width)
    img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint16 or img.shape != (msg.height, msg.width):
        got = None if img is None else (img.shape, img.dtype)
        raise SchemaError(f"DepthImage.data: expected a {msg.width}x{msg.height} uint16 PNG, got {got}")
    return img


def depth_m(msg: DepthImage) -> np.ndarray:
    """Depth in metres as float32; 0 where there is no depth."""
    return depth_array(msg).astype(np.float32) * np.float32(msg.depth_units_m)


def mask_msg(header: Header, mask: np.ndarray, labels: dict[str, int] | None = None, compress: bool = True) -> MaskImage:
    if mask.ndim != 2 or mask.dtype != np.uint8:
        raise SchemaError(f"MaskImage: expected HxW uint8, got {mask.shape} {mask.dtype}")
    h, w = mask.shape
    if compress:
        ok, buf = cv2.imencode(".png", mask, [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL])
        if not ok:
            raise SchemaError("MaskImage: PNG encoding failed")
        return MaskImage(header, w, h, "png", buf.tobytes(), labels or {})
    return MaskImage(header, w, h, "mono8", np.ascontiguousarray(mask).tobytes(), labels or {})


def mask_array(msg: MaskImage) -> np.ndarray:
    if msg.encoding == "mono8":
        return np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width)
    img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.shape != (msg.height, msg.width):
        raise SchemaError(f"MaskImage.data: expected a {msg.width}x{msg.height} PNG")
    return img


def summarize(msg) -> dict:
    """Short summary of an image message for `wayguide echo` (shape, dtype, min/max, centre)."""
    if isinstance(msg, ColorImage):
        arr = color_array(msg)
    elif isinstance(msg, DepthImage):
        arr = depth_array(msg)
    elif isinstance(msg, MaskImage):
        arr = mask_array(msg)
    else:
        raise SchemaError(f"summarize: expected an image message, got {type(msg).__name__}")
    centre = arr[arr.shape[0] // 2, arr.shape[1] // 2]
    out = {
        "shape": list(arr.shape),
        "dtype": str(arr.dtype),
        "encoding": msg.encoding,
        "bytes": len(msg.data),
        "min": arr.min().tolist(),
        "max": arr.max().tolist(),
        "centre": centre.tolist(),
    }
    if isinstance(msg, DepthImage):
        out["centre_m"] = round(float(centre) * msg.depth_units_m, 4)
    return out
