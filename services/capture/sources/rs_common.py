"""pyrealsense2 helpers shared by the live and the playback sources (imported lazily)."""

from __future__ import annotations

import logging

import cv2
import numpy as np

from services.capture.sources.base import FrameError, Intrinsics
from services.capture.sources.imu import rs_rotation
from wayguide.errors import DeviceError

log = logging.getLogger(__name__)


def import_rs():
    try:
        import pyrealsense2 as rs
    except ImportError as exc:  # e.g. libusb-1.0 missing (see docs: apt-get install libusb-1.0-0)
        raise DeviceError(f"pyrealsense2 is not importable ({exc}); install it and libusb-1.0-0") from None
    return rs


def color_to_bgr(rs, frame) -> np.ndarray:
    """A colour video frame -> HxWx3 BGR uint8 (copied); FrameError for an unknown format."""
    vf = frame.as_video_frame()
    fmt = vf.profile.format()
    data = np.asanyarray(vf.get_data())
    h, w = vf.get_height(), vf.get_width()
    try:
        if fmt == rs.format.rgb8:
            return cv2.cvtColor(data.reshape(h, w, 3), cv2.COLOR_RGB2BGR)
        if fmt == rs.format.bgr8:
            return data.reshape(h, w, 3).copy()
        if fmt == rs.format.rgba8:
            return cv2.cvtColor(data.reshape(h, w, 4), cv2.COLOR_RGBA2BGR)
        if fmt == rs.format.bgra8:
            return cv2.cvtColor(data.reshape(h, w, 4), cv2.COLOR_BGRA2BGR)
        if fmt == rs.format.yuyv:
            return cv2.cvtColor(data.reshape(h, w, 2), cv2.COLOR_YUV2BGR_YUYV)
    except ValueError as exc:  # reshape of a short buffer
        raise FrameError(f"colour frame {vf.get_frame_number()}: {w}x{h} {fmt} but {data.size} values ({exc})") from None
    raise FrameError(f"colour frame: expected rgb8/bgr8/rgba8/bgra8/yuyv, got {fmt}")


def depth_to_array(frame) -> np.ndarray:
    vf = frame.as_video_frame()
    data = np.asanyarray(vf.get_data())
    h, w = vf.get_height(), vf.get_width()
    if data.dtype != np.uint16 or data.size != h * w:
        raise FrameError(f"depth frame {vf.get_frame_number()}: expected {w}x{h} uint16, got {data.shape} {data.dtype}")
    return data.reshape(h, w).copy()


def extrinsics_rt(src_profile, dst_profile) -> tuple[np.ndarray, np.ndarray] | None:
    """Rotation (row-major 3x3) and translation from one stream to another, None if unknown."""
    try:
        e = src_profile.get_extrinsics_to(dst_profile)
    except RuntimeError:
        return None
    return rs_rotation(e), np.asarray(e.translation, np.float64)


def imu_rotation(profiles: dict, rs) -> tuple[np.ndarray, str]:
    """IMU->colour-camera rotation and where it came from (extrinsics, chained, or identity)."""
    accel = profiles.get(rs.stream.accel) or profiles.get(rs.stream.gyro)
    color = profiles.get(rs.stream.color)
    depth = profiles.get(rs.stream.depth)
    if accel is None:
        return np.eye(3), "no IMU"
    target = color or depth
    if target is not None:
        rt = extrinsics_rt(accel, target)
        if rt is not None:
            return rt[0], "extrinsics accel->camera"
    if color is not None and depth is not None:
        a = extrinsics_rt(accel, depth)
        b = extrinsics_rt(depth, color)
        if a is not None and b is not None:
            return b[0] @ a[0], "extrinsics accel->depth->colour"
    log.warning("no IMU->camera extrinsics in this stream: assuming the IMU axes are the camera's "
                "(true for the D4xx, whose motion data are reported in the depth optical frame)")
    return np.eye(3), "identity (no extrinsics)"


def intrinsics_of(profile) -> Intrinsics:
    return Intrinsics.from_rs(profile.as_video_stream_profile().get_intrinsics())
