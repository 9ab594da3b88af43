"""Bag playback (real bag and a .db3 with IMU made at test time), webcam file, reopen with backoff."""

import logging
import threading
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.capture.sources.bag import BagSource
from services.capture.sources.base import Frame, Reopener, Source
from services.capture.sources.rs_synthetic import SyntheticSpec, write_synthetic_db3
from services.capture.sources.webcam import WebcamSource
from wayguide.errors import DeviceError

REPO = Path(__file__).resolve().parents[2]
SHARED = Path(os.environ.get("WAYGUIDE_SHARED_DIR", REPO.parent / "shared"))
BAG = SHARED / "data" / "realsense" / "single_depth_color_640x480.bag"
N_FRAMES = 12


def read_all(src, limit=1000):
    src.open()
    try:
        frames = []
        while len(frames) < limit:
            f = src.read()
            if f is None:
                break
            frames.append(f)
        return frames
    finally:
        src.close()


@pytest.fixture(scope="module")
def db3(tmp_path_factory):
    return write_synthetic_db3(tmp_path_factory.mktemp("rs") / "synthetic.db3", SyntheticSpec(frames=N_FRAMES))


def test_real_bag_gives_aligned_depth_and_no_imu(caplog):
    caplog.set_level(logging.WARNING)
    frames = read_all(BagSource(BAG, realtime=False))
    assert len(frames) >= 1
    f = frames[0]
    assert f.color_bgr.shape == (480, 640, 3) and f.depth.shape == (480, 640)
    assert f.imu is None
    assert abs(float(f.depth[240, 320]) * f.depth_units_m - 1.5) < 0.15
    assert f.intrinsics["front"].fx_px == pytest.approx(613.2, abs=0.1)
    assert sum("has no accel or gyro stream" in r.message for r in caplog.records) == 1


def test_db3_every_frame_and_motion_sample(db3):
    frames = read_all(BagSource(db3, realtime=False))
    assert [f.seq for f in frames] == list(range(N_FRAMES))
    # depth plane 1500 + i mm, seen through the 15 mm baseline: the centre keeps its value
    assert [int(f.depth[240, 320]) for f in frames] == [1500 + i for i in range(N_FRAMES)]
    assert [int(f.color_bgr[0, 0, 0]) for f in frames] == [i % 256 for i in range(N_FRAMES)]  # rgb8 -> BGR
    samples = [s for f in frames for s in f.imu]
    per_frame = 200 // 30
    # all but the gyro samples newer than the last accel (they wait for one more)
    assert len(samples) >= per_frame * (N_FRAMES - 1)
    stamps = [s[0] for s in samples]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    assert all(s[1] == pytest.approx((0.0, -9.81, 0.0), abs=1e-4) for s in samples)
    assert all(s[2] == pytest.approx((0.0, 0.1, 0.0), abs=1e-6) for s in samples)
    # stamps: frames 1/30 s apart on the same clock as the IMU
    assert (frames[1].stamp_ns - frames[0].stamp_ns) == pytest.approx(1e9 / 30, abs=1e5)
    assert frames[0].stamp_ns <= samples[0][0] + 1e9 / 30


def test_db3_loop_repeats(db3):
    stop = threading.Event()
    src = BagSource(db3, realtime=False, loop=True, stop=stop)
    frames = read_all(src, limit=N_FRAMES + 3)
    assert len(frames) == N_FRAMES + 3 and src.loops == 1
    assert frames[N_FRAMES].stamp_ns > frames[N_FRAMES - 1].stamp_ns


def test_missing_bag_is_a_device_error(tmp_path):
    with pytest.raises(DeviceError, match="expected an existing"):
        BagSource(tmp_path / "none.bag").open()


def test_webcam_video_file(tmp_path):
    path = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (160, 120))
    for i in range(5):
        w.write(np.full((120, 160, 3), i * 40, np.uint8))
    w.release()
    frames = read_all(WebcamSource(str(path), "left", realtime=False))
    assert len(frames) == 5
    assert frames[0].color_bgr.shape == (120, 160, 3)
    assert frames[0].intrinsics["left"].width == 160
    assert frames[4].stamp_ns > frames[0].stamp_ns


class Flaky(Source):
    name = "flaky"

    def __init__(self):
        self.opens = 0
        self.reads = 0

    def open(self):
        self.opens += 1
        if self.opens == 2:
            raise DeviceError("still unplugged")

    def read(self):
        self.reads += 1
        if self.reads == 2:
            raise DeviceError("unplugged")
        return Frame(self.reads, self.reads, None) if self.reads < 5 else None


def test_reopener_reopens_with_backoff(monkeypatch):
    import services.capture.sources.base as base

    monkeypatch.setattr(base, "FIRST_BACKOFF_S", 0.01)
    states = []
    r = Reopener(Flaky(), 0.02, threading.Event(), lambda s, d: states.append(s))
    got = []
    while (f := r.read()) is not None:
        got.append(f.seq)
    assert got == [1, 3, 4]
    assert r.reopens == 1 and r.source.opens == 3
    assert states == ["ok", "error", "error", "ok"]


def test_db3_in_real_time_skips_frames_it_is_too_late_for(tmp_path):
    import time

    n = 45  # 1.5 s at 30 Hz
    path = write_synthetic_db3(tmp_path / "rt.db3", SyntheticSpec(frames=n))
    src = BagSource(path, realtime=True)
    src.open()
    try:
        frames = [src.read()]
        time.sleep(0.25)  # a stalled consumer: ~7 frame periods
        while (f := src.read()) is not None:
            frames.append(f)
    finally:
        src.close()
    seqs = [f.seq for f in frames]
    assert seqs[0] == 0 and seqs == sorted(seqs) and seqs[-1] <= n - 1
    assert src.late_skipped >= 3, "the frames due while the consumer stalled are skipped"
    assert len(frames) + src.late_skipped == n, "every frame is either published or counted as skipped"
    assert seqs[1] > 1, "a gap in seq shows the skip"
    # the IMU samples of skipped frames go with the next published frame: no gap in the stream
    # (samples every 5 ms, 8.3 ms between the last of one frame and the first of the next)
    stamps = [s[0] for f in frames for s in f.imu]
    assert len(stamps) > (seqs[-1] - 1) * (200 // 30)
    assert max(np.diff(stamps)) < 10e6
