"""Write a small RealSense ``.db3`` recording (depth + colour + accel + gyro) without a camera.

``rs.software_device`` + ``rs.recorder`` (pyrealsense2 2.59 records only rosbag2 ``.db3``); used as a
test fixture generated at test time, and to try the bag source with motion streams. Depth is a
plane at ``depth_mm`` (+ the frame index, so frames differ), colour a gradient with the index in
the blue channel, the IMU at rest (gravity along -y of the camera) with a small yaw rate.
"""

from __future__ import annotations

import gc
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.capture.sources.rs_common import import_rs

W, H = 640, 480
DEPTH_FX_PX, COLOR_FX_PX = 390.0, 610.0
#: Depth->colour baseline of a D4xx (about 15 mm), so alignment has real work to do.
BASELINE_M = 0.015
GRAVITY_MPS2 = 9.81
YAW_RATE_RADPS = 0.1


@dataclass
class SyntheticSpec:
    frames: int = 10
    fps: int = 30
    imu_hz: int = 200
    depth_mm: int = 1500
    with_imu: bool = True


def write_synthetic_db3(path: str | os.PathLike, spec: SyntheticSpec = SyntheticSpec()) -> Path:
    rs = import_rs()
    path = Path(path)
    if path.exists():
        path.unlink()
    dev = rs.software_device()
    depth_s = dev.add_sensor("Stereo Module")
    color_s = dev.add_sensor("RGB Camera")
    motion_s = dev.add_sensor("Motion Module") if spec.with_imu else None

    def intr(fx):
        i = rs.intrinsics()
        i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = W, H, fx, fx, W / 2, H / 2
        i.model, i.coeffs = rs.distortion.none, [0.0] * 5
        return i

    def video(st, uid, fmt, bpp, fx):
        v = rs.video_stream()
        v.type, v.index, v.uid, v.width, v.height, v.fps, v.bpp, v.fmt = st, 0, uid, W, H, spec.fps, bpp, fmt
        v.intrinsics = intr(fx)
        return v

    dp = depth_s.add_video_stream(video(rs.stream.depth, 0, rs.format.z16, 2, DEPTH_FX_PX))
    depth_s.add_read_only_option(rs.option.depth_units, 0.001)
    cp = color_s.add_video_stream(video(rs.stream.color, 1, rs.format.rgb8, 3, COLOR_FX_PX))
    ext = rs.extrinsics()
    ext.rotation, ext.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], [BASELINE_M, 0, 0]
    dp.register_extrinsics_to(cp, ext)
    ap = gp = None
    if motion_s is not None:
        profiles = []
        for st, uid in ((rs.stream.accel, 2), (rs.stream.gyro, 3)):
            m = rs.motion_stream()
            m.type, m.index, m.uid, m.fps, m.fmt = st, 0, uid, spec.imu_hz, rs.format.motion_xyz32f
            profiles.append(motion_s.add_motion_stream(m))
        ap, gp = profiles
    rec = rs.recorder(str(path), dev)
    sensors = list(rec.query_sensors())
    for s in sensors:
        s.open(s.get_stream_profiles())
        s.start(lambda f: None)
    keep = []  # librealsense reads the pixel buffers after on_video_frame returns
    t0_ms = 1000.0
    per_frame = max(1, spec.imu_hz // spec.fps)
    for i in range(spec.frames):
        ts = t0_ms + i * 1000.0 / spec.fps
        depth = np.full((H, W), spec.depth_mm + i, np.uint16)
        color = np.zeros((H, W, 3), np.uint8)
        color[..., 0] = np.linspace(0, 255, W, dtype=np.uint8)[None, :]
        color[..., 2] = i % 256
        keep += [depth, color]
        for sensor, prof, pixels, bpp in ((depth_s, dp, depth, 2), (color_s, cp, color, 3)):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride, f.timestamp = pixels, bpp, W * bpp, ts
            f.domain, f.frame_number, f.profile = rs.timestamp_domain.hardware_clock, i, prof.as_video_stream_profile()
            if bpp == 2:
                f.depth_units = 0.001
            sensor.on_video_frame(f)
        if motion_s is not None:
            for k in range(per_frame):
                for prof, xyz in ((ap, (0.0, -GRAVITY_MPS2, 0.0)), (gp, (0.0, YAW_RATE_RADPS, 0.0))):
                    v = rs.vector()
                    v.x, v.y, v.z = xyz
                    m = rs.software_motion_frame()
                    m.data, m.timestamp = v, ts + k * 1000.0 / spec.imu_hz
                    m.domain, m.frame_number = rs.timestamp_domain.hardware_clock, i * per_frame + k
                    m.profile = prof.as_motion_stream_profile()
                    motion_s.on_motion_frame(m)
    for s in sensors:
        s.stop()
    for s in sensors:
        s.close()
    del s, sensors, rec  # the recorder writes the file out when destroyed
    gc.collect()
    return path
