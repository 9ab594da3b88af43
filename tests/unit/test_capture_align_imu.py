"""Pure parts of capture: depth->colour alignment (against librealsense) and IMU pairing."""

import os
from pathlib import Path

import numpy as np
import pytest

from services.capture.sources.align import align_depth_to_color
from services.capture.sources.base import Intrinsics, StampMapper, check_frame, Frame, FrameError
from services.capture.sources.imu import ImuPairer, MAX_GYRO_WAITING

REPO = Path(__file__).resolve().parents[2]
SHARED = Path(os.environ.get("WAYGUIDE_SHARED_DIR", REPO.parent / "shared"))
BAG = SHARED / "data" / "realsense" / "single_depth_color_640x480.bag"
PLAYBACK_WAITS = 15


def test_align_matches_librealsense_on_the_real_bag():
    import pyrealsense2 as rs
    from services.capture.sources.imu import rs_rotation

    pipe, cfg = rs.pipeline(), rs.config()
    cfg.enable_device_from_file(str(BAG), repeat_playback=False)
    pipe.start(cfg)
    try:
        # a loaded machine can take seconds to start the playback (a CI run timed out at 1 s)
        for _ in range(PLAYBACK_WAITS):
            ok, fs = pipe.try_wait_for_frames(2000)
            if ok:
                break
        assert ok, f"no frameset from {BAG} in {PLAYBACK_WAITS * 2} s"
        ref = np.asanyarray(rs.align(rs.stream.color).process(fs).get_depth_frame().get_data()).copy()
        d, c = fs.get_depth_frame(), fs.get_color_frame()
        raw = np.asanyarray(d.get_data()).copy()
        e = d.profile.get_extrinsics_to(c.profile)
        di = Intrinsics.from_rs(d.profile.as_video_stream_profile().get_intrinsics())
        ci = Intrinsics.from_rs(c.profile.as_video_stream_profile().get_intrinsics())
    finally:
        pipe.stop()
    ours = align_depth_to_color(raw, di, ci, rs_rotation(e), np.array(e.translation), 0.001)
    both = (ours > 0) & (ref > 0)
    assert both.mean() > 0.95
    assert (ours > 0).mean() == pytest.approx((ref > 0).mean(), abs=0.01)
    equal = (ours[both] == ref[both]).mean()
    assert equal > 0.99, f"only {equal:.3f} of the pixels equal librealsense's"


def test_align_shifts_by_the_baseline_disparity():
    k = Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    depth = np.zeros((48, 64), np.uint16)
    depth[20:28, 30:34] = 1000  # 1 m
    out = align_depth_to_color(depth, k, k, np.eye(3), np.array([0.1, 0, 0]), 0.001)
    # x_color = x_depth + fx * tx / z = +5 px; librealsense's corner rule (both corners rounded,
    # inclusive) covers one more column when a corner lands exactly on a pixel edge.
    ys, xs = np.nonzero(out)
    assert xs.min() == 35 and xs.max() == 39
    assert set(np.unique(out[out > 0])) == {1000}


def test_align_nearest_depth_wins():
    k = Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    depth = np.zeros((48, 64), np.uint16)
    depth[24, 20] = 500    # near: shifts 0.05*50/0.5 = 5 px -> x 25
    depth[24, 22] = 1000   # far: shifts 2.5 px -> x ~24.5..25
    out = align_depth_to_color(depth, k, k, np.eye(3), np.array([0.05, 0, 0]), 0.001)
    assert out[24, 25] == 500


def test_imu_pairs_at_gyro_stamps_with_interpolated_accel():
    p = ImuPairer()
    p.add_accel(0, (0.0, -10.0, 0.0))
    p.add_accel(10, (2.0, -10.0, 0.0))
    p.add_gyro(5, (0.1, 0.2, 0.3))
    out = p.take()
    assert len(out) == 1
    t, a, g = out[0]
    assert t == 5 and a == pytest.approx((1.0, -10.0, 0.0)) and g == pytest.approx((0.1, 0.2, 0.3))


def test_imu_gyro_newer_than_accel_waits_then_holds_when_accel_stalls():
    p = ImuPairer()
    p.add_accel(0, (0.0, -9.8, 0.0))
    p.add_gyro(5, (0.0, 0.0, 0.0))
    assert p.take() == []  # waits for an accel after it
    p.add_accel(10, (0.0, -9.8, 0.0))
    assert [s[0] for s in p.take()] == [5]
    for i in range(MAX_GYRO_WAITING + 1):
        p.add_gyro(20 + i, (0.0, 0.0, 0.0))
    out = p.take()
    assert len(out) == MAX_GYRO_WAITING + 1 and out[0][1] == pytest.approx((0.0, -9.8, 0.0))


def test_imu_gyro_far_from_any_accel_is_dropped_and_counted_not_paired_with_frozen_gravity():
    from services.capture.sources.imu import ACCEL_GAP_TOLERANCE_NS

    ms = 1_000_000
    p = ImuPairer()
    p.add_accel(0, (0.0, -9.8, 0.0))
    p.add_accel(4 * ms, (0.0, -9.8, 0.0))
    p.take()
    # the accelerometer stops; the gyro goes on at 200 Hz for a second
    stamps = [5 * ms * k for k in range(1, 201)]
    for t in stamps:
        p.add_gyro(t, (0.0, 0.0, 0.1))
    out = p.take()
    assert [s[0] for s in out] == [t for t in stamps if t - 4 * ms <= ACCEL_GAP_TOLERANCE_NS]
    assert p.stats()["accel_gaps"] == len(stamps) - len(out) > 0


def test_imu_buffers_stay_bounded_while_one_stream_is_silent():
    p = ImuPairer()
    for k in range(1000):  # no accel ever: gyro samples wait for the first, but not all of them
        p.add_gyro(k * 5_000_000, (0.0, 0.0, 0.0))
        assert p.take() == []
    assert len(p._gyro) <= MAX_GYRO_WAITING and p.stats()["accel_gaps"] == 1000 - MAX_GYRO_WAITING
    q = ImuPairer()
    for k in range(1000):  # no gyro: the accel history is trimmed too
        q.add_accel(k * 4_000_000, (0.0, -9.8, 0.0))
        assert q.take() == []
    assert len(q._accel) <= 4


def test_imu_rotation_into_camera_frame():
    # IMU x forward, y left, z up -> camera x right, y down, z forward
    rot = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], float)
    p = ImuPairer(rot)
    p.add_accel(0, (0.0, 0.0, 9.81))      # gravity reaction up in the IMU frame
    p.add_gyro(0, (0.0, 0.0, 0.5))        # yaw left about IMU up
    (_, a, g), = p.take()
    assert a == pytest.approx((0.0, -9.81, 0.0))
    assert g == pytest.approx((0.0, -0.5, 0.0))


def test_check_frame_rejects_wrong_shapes():
    k = Intrinsics(640, 480, 600.0, 600.0, 320.0, 240.0)
    good = Frame(0, 1, np.zeros((480, 640, 3), np.uint8), np.zeros((480, 640), np.uint16), 0.001, {"front": k})
    check_frame(good, k)
    with pytest.raises(FrameError, match="expected 640x480"):
        check_frame(Frame(0, 1, np.zeros((240, 320, 3), np.uint8)), k)
    with pytest.raises(FrameError, match="uint16"):
        check_frame(Frame(0, 1, good.color_bgr, np.zeros((480, 640), np.float32), 0.001), k)
    with pytest.raises(FrameError, match="aligned"):
        check_frame(Frame(0, 1, good.color_bgr, np.zeros((240, 320), np.uint16), 0.001), k)


def test_intrinsics_from_fov_and_stamp_mapper():
    k = Intrinsics.from_fov(640, 480, 90.0)
    assert k.fx_px == pytest.approx(320.0)
    m = StampMapper()
    a, b = m(1000.0), m(1033.0)
    assert b - a == 33_000_000
