"""CaptureService on a FakeBus: what is published, side-camera switching, bad input survived."""

import logging
import threading

import msgpack
import numpy as np
import pytest

from schemas.images import color_array, depth_array
from schemas.keys import decode_for_key
from schemas.messages import CameraControl, ColorImage, Header
from services.capture.config import CaptureConfig
from services.capture.node import CaptureService
from services.capture.recording import RecordingWriter
from services.capture.sources.base import Frame, FrameError, Intrinsics, Reopener, Source
from services.capture.sources.replay import ReplaySource
from wayguide.bus import FakeBus, FakeNetwork

K = Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
SIDE_K = Intrinsics(32, 24, 30.0, 30.0, 16.0, 12.0)


def frame(i, imu=True, side=True, bad=False):
    color = np.full((48, 64, 3), i, np.uint8)
    if bad:
        color = np.zeros((10, 10, 3), np.uint8)
    depth = np.full((48, 64), 1000 + i, np.uint16)
    samples = [(i * 1000 + k, (0.0, -9.81, 0.0), (0.0, 0.0, 0.1)) for k in range(3)] if imu else None
    sides = {"left": np.full((24, 32, 3), 100 + i, np.uint8), "right": np.full((24, 32, 3), 200, np.uint8)} if side else {}
    return Frame(i, 1_000_000 + i, color, depth, 0.001, {"front": K, "left": SIDE_K, "right": SIDE_K}, samples, sides)


class ListSource(Source):
    name = "list"
    side_cameras = ("left", "right")

    def __init__(self, items):
        self.items = list(items)

    def read(self):
        if not self.items:
            return None
        item = self.items.pop(0)
        if isinstance(item, Exception):
            raise item
        return item() if callable(item) else item


class Wire:
    """Everything published on a FakeNetwork, decoded."""

    def __init__(self, net):
        self.net = net

    def msgs(self, suffix):
        return [decode_for_key(k, p) for _, k, p in self.net.log if k.endswith(suffix)]


def make_service(cfg=None, compress=False):
    net = FakeNetwork()
    bus = FakeBus("wg0", net, compress_images=compress)
    svc = CaptureService(bus, cfg or CaptureConfig(source="sim"), threading.Event(), "list")
    svc.side_available.update({"left": "list", "right": "list"})
    return svc, bus, Wire(net), FakeBus("wg0", net)


def control(camera, enable):
    return CameraControl(Header(0, 1, "t"), camera, enable, "test")


def run(svc, items):
    return svc.run_source(Reopener(ListSource(items), 0.1, svc.stop))


def test_publishes_colour_depth_info_imu_and_state():
    svc, bus, wire, _ = make_service()
    svc.start()
    assert run(svc, [frame(0), frame(1)]) == "end"
    colors, depths = wire.msgs("front/color"), wire.msgs("front/depth")
    assert [m.header.seq for m in colors] == [0, 1] and len(depths) == 2
    assert color_array(colors[1])[0, 0, 0] == 1 and depth_array(depths[1])[0, 0] == 1001
    assert depths[0].depth_units_m == pytest.approx(0.001)
    info = wire.msgs("front/info")
    assert len(info) == 1 and info[0].fx_px == 50.0 and info[0].depth_units_m == pytest.approx(0.001)
    imu = wire.msgs("front/imu")
    assert len(imu) == 2 and len(imu[0].stamps_ns) == 3 and imu[0].accel_mps2[0] == [0.0, -9.81, 0.0]
    states = wire.msgs("camera/state")
    assert {s.camera for s in states} == {"front", "left", "right"}
    assert all(not s.enabled for s in states if s.camera != "front")
    assert wire.msgs("capture/health")
    assert not wire.msgs("left/color") and not wire.msgs("right/color"), "sides start disabled"
    svc.close()


def test_side_enabled_only_while_asked():
    svc, bus, wire, other = make_service()
    svc.start()
    items = [frame(0),
             lambda: (other.publish("camera/control", control("left", True)), frame(1))[1],
             frame(2),
             lambda: (other.publish("camera/control", control("left", False)), frame(3))[1],
             frame(4)]
    run(svc, items)
    left = wire.msgs("left/color")
    # controls are applied before each read: the one sent while frame 1 was read acts from frame 2 on
    assert [color_array(m)[0, 0, 0] for m in left] == [102, 103]
    assert not wire.msgs("right/color")
    assert len(wire.msgs("left/info")) == 1
    assert [s.enabled for s in wire.msgs("camera/state") if s.camera == "left"][-1] is False
    assert svc.counters["control_applied"] == 2


def test_bad_control_messages_are_counted_and_survived(caplog):
    caplog.set_level(logging.ERROR)
    svc, bus, wire, other = make_service()
    svc.start()
    key = other.key("camera/control")
    body = control("left", True).to_dict()
    other.put_raw(key, b"\xc1garbage")
    other.put_raw(key, msgpack.packb({**body, "schema": "CameraControl", "v": 2}))
    other.put_raw(key, msgpack.packb({**body, "schema": "CameraState", "v": 1}))
    other.publish("camera/control", control("front", False))
    assert svc.counters["control_malformed"] == 3
    other.publish("camera/control", control("right", True))  # valid: acted on
    run(svc, [frame(0)])
    assert svc.counters["control_rejected"] == 1
    assert len(wire.msgs("right/color")) == 1
    assert any("malformed" in r.message for r in caplog.records)


def test_enable_of_an_absent_camera_is_rejected_and_reported():
    svc, bus, wire, other = make_service()
    svc.side_available.pop("right")
    svc.start()
    other.publish("camera/control", control("right", True))
    run(svc, [frame(0)])
    assert svc.counters["control_rejected"] == 1
    assert not wire.msgs("right/color")
    assert "no right camera" in [s for s in wire.msgs("camera/state") if s.camera == "right"][-1].last_error


def test_corrupt_frames_and_read_errors_are_dropped_counted_reported():
    svc, bus, wire, _ = make_service()
    svc.start()
    items = [frame(0), frame(1, bad=True), FrameError("decode error in frame 2"), RuntimeError("usb hiccup"),
             frame(3)]
    assert run(svc, items) == "end"
    assert [m.header.seq for m in wire.msgs("front/color")] == [0, 3]
    c = svc.counter_snapshot()
    assert c["frames_sent"] == 2 and c["frames_dropped"] == 3 and c["frames_corrupt"] == 2
    front = [s for s in wire.msgs("camera/state") if s.camera == "front"]
    assert front[-1].frames_dropped == 3 and front[-1].last_error
    assert "expected 64x48" in " ".join(s.last_error for s in front)
    # the corrupt frame's IMU samples are not lost with its image
    assert [m.header.seq for m in wire.msgs("front/imu")] == [0, 1, 3]


def test_the_imu_batch_goes_out_before_the_images_it_ends_at():
    # a subscriber woken by a frame's images finds the samples up to that frame already there
    # (odometry pairs the gyro's rotation with the frame's interval)
    svc, bus, wire, _ = make_service()
    svc.start()
    assert run(svc, [frame(0), frame(1)]) == "end"
    order = [(k.rsplit("/", 1)[-1], decode_for_key(k, p).header.seq) for _, k, p in wire.net.log
             if k.endswith(("front/imu", "front/color", "front/depth"))]
    for seq in (0, 1):
        mine = [name for name, s in order if s == seq]
        assert mine[0] == "imu" and set(mine) == {"imu", "color", "depth"}, order


def test_missing_imu_is_said_once_and_frames_go_on(caplog):
    caplog.set_level(logging.WARNING)
    svc, bus, wire, _ = make_service()
    svc.start()
    run(svc, [frame(i, imu=False) for i in range(3)])
    assert len(wire.msgs("front/color")) == 3 and not wire.msgs("front/imu")
    assert sum("no IMU stream" in r.message for r in caplog.records) == 1
    assert svc.heartbeat.state == "degraded"


def test_compressed_images():
    svc, bus, wire, _ = make_service(compress=True)
    svc.start()
    run(svc, [frame(5)])
    c, d = wire.msgs("front/color")[0], wire.msgs("front/depth")[0]
    assert c.encoding == "jpeg" and d.encoding == "png"
    assert np.array_equal(depth_array(d), np.full((48, 64), 1005, np.uint16))  # lossless
    assert abs(int(color_array(c)[10, 10, 0]) - 5) <= 2


def write_rec(path, n, device="dev9", width=4, height=2):
    rng = np.random.default_rng(0)
    with RecordingWriter(path, {"device": device}) as w:
        for i in range(n):
            hdr = Header(i, i, "x")
            t = 1_000_000 * i
            # noise so LZ4 cannot shrink big frames into one chunk
            data = bytes([i]) + rng.integers(0, 256, width * height * 3 - 1, np.uint8).tobytes()
            w.write(f"wayguide/{device}/camera/front/color", ColorImage(hdr, width, height, "bgr8", data).encode(), t)
            w.write(f"wayguide/{device}/camera/left/color",
                    ColorImage(hdr, 4, 2, "bgr8", bytes([100 + i]) * 24).encode(), t + 1)
            w.write(f"wayguide/{device}/capture/health", b"not forwarded", t + 2)
    return path


def test_replay_forwards_bytes_remaps_device_and_gates_sides(tmp_path):
    rec = write_rec(tmp_path / "r.mcap", 6)
    svc, bus, wire, other = make_service(CaptureConfig(source="replay", file=str(rec)))
    svc.side_available.clear()
    svc.start()
    src = ReplaySource(rec, "wg0")
    src.open()
    assert src.recorded_device == "dev9"
    items = iter(src.items())
    sent = []

    def put(key, payload):
        sent.append((key, payload))
        if len(sent) == 2:  # after the second front frame, a crossroad service enables left
            other.publish("camera/control", control("left", True))

    bus.put_raw, orig = put, bus.put_raw
    svc.run_replay(src, speed=0)
    keys = [k for k, _ in sent]
    assert all(k.startswith("wayguide/wg0/camera/") for k in keys)
    assert not any("health" in k for k in keys)
    front = [p for k, p in sent if k.endswith("front/color")]
    assert [decode_for_key("wayguide/wg0/camera/front/color", p).data[0] for p in front] == list(range(6))
    left = [decode_for_key("wayguide/wg0/camera/left/color", p).data[0] for k, p in sent if "left" in k]
    assert left and left[0] > 100 and left == list(range(left[0], 106)), left
    assert svc.counters["replay_skipped"] >= 1


def test_replay_of_a_truncated_recording_reports_and_keeps_what_was_read(tmp_path):
    rec = write_rec(tmp_path / "r.mcap", 12, width=640, height=480)  # ~11 MB: three 4 MiB chunks
    data = rec.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    svc, bus, wire, _ = make_service(CaptureConfig(source="replay", file=str(cut)))
    svc.start()
    src = ReplaySource(cut, "wg0")
    src.open()
    assert svc.run_replay(src, speed=0) == "end"
    n = len(wire.msgs("front/color"))
    assert 0 < n < 12
    assert src.errors and "truncated" in src.errors[0]
    assert "truncated" in [s for s in wire.msgs("camera/state") if s.camera == "front"][-1].last_error
    assert svc.heartbeat.state == "degraded"


def test_a_stuck_device_is_reopened_not_spun_on(monkeypatch):
    import services.capture.node as node

    monkeypatch.setattr(node, "FAILURE_BACKOFF_S", 0.0)
    svc, bus, wire, _ = make_service()
    svc.start()

    class Stuck(ListSource):
        opens = 0

        def open(self):
            Stuck.opens += 1

    items = [RuntimeError("usb stuck")] * node.REOPEN_AFTER_FAILURES + [frame(0)]
    r = Reopener(Stuck(items), 0.1, svc.stop)
    assert svc.run_source(r) == "end"
    assert Stuck.opens == 2
    assert len(wire.msgs("front/color")) == 1


def test_replay_restamp_moves_every_stamp_to_now_and_keeps_the_spacing(tmp_path):
    import time

    from services.capture.recording import restamp_payload

    rec = write_rec(tmp_path / "r.mcap", 4)
    src_stamps = []
    for cfg_restamp in (False, True):
        svc, bus, wire, _ = make_service(CaptureConfig(source="replay", file=str(rec), restamp=cfg_restamp))
        svc.start()
        src = ReplaySource(rec, "wg0")
        src.open()
        t0 = time.time_ns()
        assert svc.run_replay(src, speed=0) == "end"
        stamps = [m.header.stamp_ns for m in wire.msgs("front/color")]
        if not cfg_restamp:
            src_stamps = stamps
            assert stamps[0] < t0 - 10**9  # recorded long ago
        else:
            assert len(stamps) == len(src_stamps) == 4
            assert t0 <= stamps[0] <= time.time_ns()  # as if captured now
            assert [b - a for a, b in zip(stamps, stamps[1:])] == [b - a for a, b in zip(src_stamps, src_stamps[1:])]
    # a payload that is not msgpack (a corrupt frame) is forwarded unchanged
    assert restamp_payload(b"\x00garbage", lambda s: s + 1) == b"\x00garbage"


def test_frame_errors_every_read_reopen_the_device_and_put_the_heartbeat_in_error(monkeypatch):
    # a camera whose every frameset lacks depth: reopened like a stuck one, and said (not "ok")
    import services.capture.node as node

    monkeypatch.setattr(node, "FAILURE_BACKOFF_S", 0.0)
    svc, bus, wire, _ = make_service()
    svc.start()
    states = []

    class NoDepth(ListSource):
        opens = 0

        def open(self):
            NoDepth.opens += 1

        def read(self):
            frame = super().read()
            if frame is not None:
                states.append(svc.heartbeat.state)  # the state while this read's error stood
            return frame

    bad = [FrameError("realsense: frameset without colour or depth")] * node.REOPEN_AFTER_FAILURES
    r = Reopener(NoDepth(bad + [frame(0), frame(1)]), 0.1, svc.stop, svc.on_source_state)
    assert svc.run_source(r) == "end"
    assert NoDepth.opens == 2  # reopened after the bad reads
    assert states[0] == "error"  # still in error after the reopen, until a good frame
    front = [s for s in wire.msgs("camera/state") if s.camera == "front"]
    assert any(f"{node.REOPEN_AFTER_FAILURES} bad reads in a row: realsense: frameset without colour or depth"
               in s.last_error for s in front)
    assert svc.counter_snapshot()["device_errors"] == 1
    assert svc.heartbeat.state == "ok" and len(wire.msgs("front/color")) == 2  # back to ok with frames


def test_a_side_camera_whose_thread_died_is_restarted_by_the_next_enable(caplog):
    from services.capture.node import SideWebcam
    from wayguide.errors import DeviceError

    svc, bus, wire, _ = make_service()
    svc.start()

    class Dying(Source):
        name = "dying"
        reopenable = False  # a DeviceError ends the thread (not retried by the Reopener)
        opens = 0

        def open(self):
            Dying.opens += 1

        def read(self):
            if Dying.opens == 1:
                raise DeviceError("webcam gone")
            return None  # the restarted thread: the end of the stream

    cam = SideWebcam(svc, "left", Dying())
    svc.side_webcams["left"] = cam
    svc.apply_control(control("left", True))
    cam._thread.join(timeout=3.0)
    assert not cam.alive and svc.cameras["left"].enabled
    with caplog.at_level(logging.WARNING):
        svc.apply_control(control("left", True))  # the crossing assistant asks again
    cam._thread.join(timeout=3.0)
    assert Dying.opens == 2  # started again
    assert any("restarting" in r.getMessage() for r in caplog.records)
    svc.close()


def test_a_file_with_a_long_run_of_bad_frames_is_read_on_not_reopened(monkeypatch):
    """A file source is not reopened after bad reads (that would start it again from its
    beginning and replay forever); the heartbeat still says error, the file is read to its end."""
    import services.capture.node as node

    monkeypatch.setattr(node, "FAILURE_BACKOFF_S", 0.0)
    svc, bus, wire, _ = make_service()
    svc.start()

    class BadFile(ListSource):
        reopenable = False
        opens = 0

        def open(self):
            BadFile.opens += 1

    bad = [FrameError("frame of the wrong size")] * (2 * node.REOPEN_AFTER_FAILURES)
    r = Reopener(BadFile(bad + [frame(0)]), 0.1, svc.stop, svc.on_source_state)
    assert svc.run_source(r) == "end"
    assert BadFile.opens == 1
    assert len(wire.msgs("front/color")) == 1  # read on to the good frame after them
