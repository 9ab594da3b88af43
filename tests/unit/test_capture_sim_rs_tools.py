"""The sim source through the service (truth, side gating), the live RealSense code on playback,
and the pure parts of the bus tools."""

import threading
import os
from pathlib import Path

import numpy as np
import pytest

from schemas.images import color_msg, depth_msg
from schemas.keys import decode_for_key
from schemas.messages import CameraState, Header
from services.capture.config import CaptureConfig
from services.capture.node import CaptureService
from services.capture.sources.base import Reopener
from wayguide.bus import FakeBus, FakeNetwork
from wayguide.tools import TopicStats, describe

REPO = Path(__file__).resolve().parents[2]
SHARED = Path(os.environ.get("WAYGUIDE_SHARED_DIR", REPO.parent / "shared"))
BAG = SHARED / "data" / "realsense" / "single_depth_color_640x480.bag"


def test_sim_source_publishes_truth_imu_and_only_enabled_sides():
    from services.capture.sources.sim import SimSource

    net = FakeNetwork()
    svc = CaptureService(FakeBus("wg0", net), CaptureConfig(source="sim"), threading.Event(), "sim")
    src = SimSource("corridor", seed=3, duration_s=0.1, realtime=False, render_sides=("left",))
    svc.side_available["left"] = "sim"
    svc.cameras["left"].enabled = True
    svc.start()
    assert svc.run_source(Reopener(src, 1.0, svc.stop)) == "end"
    by_key = {}
    for _, k, p in net.log:
        by_key.setdefault(k.split("/", 2)[2], []).append(decode_for_key(k, p))
    n = len(by_key["camera/front/color"])
    assert n >= 2
    assert len(by_key["sim/truth"]) == n and len(by_key["camera/front/imu"]) == n
    assert [t.header.seq for t in by_key["sim/truth"]] == [c.header.seq for c in by_key["camera/front/color"]]
    assert len(by_key["camera/left/color"]) == n and "camera/right/color" not in by_key
    assert by_key["camera/left/info"][0].camera == "left"
    imu = by_key["camera/front/imu"][-1]
    assert imu.stamps_ns and abs(np.linalg.norm(imu.accel_mps2[0]) - 9.81) < 3.0  # gravity, walking


def test_realsense_pipeline_code_on_playback():
    from services.capture.sources.realsense import RealSenseSource

    src = RealSenseSource(playback_file=str(BAG))
    src.open()
    try:
        f = src.read()
    finally:
        src.close()
    assert f.color_bgr.shape == (480, 640, 3) and f.depth.shape == (480, 640)
    assert abs(float(np.median(f.depth[238:243, 318:323])) * f.depth_units_m - 1.5) < 0.15
    assert f.imu is None and not src.has_imu
    assert f.intrinsics["front"].fx_px == pytest.approx(613.2, abs=0.1)


def test_describe_summarises_images_and_reports_bad_payloads():
    hdr = Header(1, 2, "f")
    depth = np.full((4, 6), 1500, np.uint16)
    d = describe("wayguide/wg0/camera/front/depth", depth_msg(hdr, depth, 0.001).encode())
    assert d["image"]["shape"] == [4, 6] and d["image"]["centre_m"] == 1.5 and "data" not in d
    c = describe("wayguide/wg0/camera/front/color", color_msg(hdr, np.zeros((4, 6, 3), np.uint8), True).encode())
    assert c["image"]["encoding"] == "jpeg" and c["image"]["shape"] == [4, 6, 3]
    bad = describe("wayguide/wg0/camera/state", b"\x00")
    assert "error" in bad
    s = describe("wayguide/wg0/camera/state", CameraState(hdr, "left", False, "x", 0, 0).encode())
    assert s["camera"] == "left" and s["schema"] == "CameraState"


def test_topic_stats_rate_and_schema_check():
    st = TopicStats()
    payload = CameraState(Header(0, 0, "f"), "left", False, "x", 0, 0).encode()
    for _ in range(3):
        st.on_raw("wayguide/wg0/camera/state", payload)
    st.on_raw("wayguide/wg0/camera/control", payload)  # wrong schema on a known key
    rows = {r["key"]: r for r in st.rows(1.0)}
    assert rows["wayguide/wg0/camera/state"]["count"] == 3
    assert rows["wayguide/wg0/camera/state"]["schema"] == "CameraState v1"
    assert "expected CameraControl" in rows["wayguide/wg0/camera/control"]["schema"]


def test_realsense_lost_camera_is_a_device_error_for_the_reopener():
    import pyrealsense2 as rs

    from services.capture.sources.realsense import RealSenseSource
    from wayguide.errors import DeviceError

    class Unplugged:
        def try_wait_for_frames(self, timeout_ms):
            raise RuntimeError("Frame didn't arrive within 2000")

        def stop(self):
            pass

    class Silent(Unplugged):
        def try_wait_for_frames(self, timeout_ms):
            return False, None

    src = RealSenseSource()
    src.rs = rs
    for pipe, text in ((Unplugged(), "read failed"), (Silent(), "no frame for")):
        src._pipe = pipe
        with pytest.raises(DeviceError, match=text):
            src.read()
    src.close()
    assert src._pipe is None


class _StalledPipe:
    """A pipeline whose playback gives no frameset for a while: ``status`` says whether it ended."""

    def __init__(self, rs, status):
        self.rs, self.status, self.waits = rs, status, 0

    def try_wait_for_frames(self, timeout_ms):
        self.waits += 1
        return False, None

    def get_active_profile(self):
        pipe = self

        class _Dev:
            def as_playback(self):
                return self

            def current_status(self):
                return pipe.status

        class _Profile:
            def get_device(self):
                return _Dev()

        return _Profile()


def test_realsense_playback_slow_to_start_is_waited_for_not_taken_as_the_end(monkeypatch):
    # a CI run on a loaded machine read an empty recording when the first frameset took over the
    # timeout: a timeout means the end only once the playback says it stopped
    import pyrealsense2 as rs

    from services.capture.sources import realsense as mod
    from wayguide.errors import DeviceError

    monkeypatch.setattr(mod, "FRAME_TIMEOUT_MS", 10)
    monkeypatch.setattr(mod, "PLAYBACK_STALL_S", 0.05)
    src = mod.RealSenseSource(playback_file=str(BAG))
    src.rs = rs
    src._pipe = _StalledPipe(rs, rs.playback_status.playing)
    with pytest.raises(DeviceError, match="has not stopped"):
        src.read()
    assert src._pipe.waits == 5  # waited 5 x 10 ms before calling it a stall
    src._pipe = _StalledPipe(rs, rs.playback_status.stopped)
    assert src.read() is None and src._pipe.waits == 1
    src._pipe = _StalledPipe(rs, rs.playback_status.playing)
    src.stop.set()  # asked to stop while waiting: the end, not an error
    assert src.read() is None and src._pipe.waits == 1
