"""Record/replay over Zenoh: `wayguide record` + capture as processes, then capture --source replay
must give the recorded payloads back byte for byte, in order; a truncated recording is survived."""

import time

import numpy as np
import pytest

from schemas.messages import ColorImage, Header
from services.capture.recording import RecordingWriter, read_recording
from services.capture.sources.rs_synthetic import SyntheticSpec, write_synthetic_db3
from tests.integration.conftest import Collector, wait_for

pytestmark = pytest.mark.integration

N_FRAMES = 8
FRONT = "camera/front/"


def front_items(items):
    return [(k, p) for k, p in items if f"/{FRONT}" in k]


def per_topic(items):
    out: dict[str, list[bytes]] = {}
    for k, p in items:
        out.setdefault(k, []).append(p)
    return out


def test_record_and_replay_byte_for_byte(spawn_service, bus_client, zenoh_port, tmp_path):
    db3 = write_synthetic_db3(tmp_path / "walk.db3", SyntheticSpec(frames=N_FRAMES))
    out = tmp_path / "rec.mcap"
    bus = bus_client(zenoh_port)
    live = Collector(bus, "camera/front/**")
    rec = spawn_service("record", [str(out), "--topic", "camera/front/**"], zenoh_port)
    rec.wait_alive(bus)  # subscribed: a recorder slow to start (a loaded machine) would miss frames
    cap = spawn_service("capture", ["--source", "bag", "--file", str(db3), "--no-realtime", "--start-delay", "2"],
                        zenoh_port)  # every frame: real time would skip the late ones on a busy machine
    assert cap.wait_exit(30) == 0, cap.output()
    assert live.wait(N_FRAMES, timeout=5, suffix="front/depth"), cap.output()
    time.sleep(0.5)
    assert rec.stop() == 0, rec.output()
    recorded = [(r.key, r.payload) for r in read_recording(out)]
    kinds = {k.rsplit("/", 1)[-1] for k, _ in recorded}
    assert {"color", "depth", "info", "imu"} <= kinds, kinds
    assert sum(k.endswith("depth") for k, _ in recorded) == N_FRAMES
    assert per_topic(recorded) == per_topic(front_items(live.items)), "the recording holds what went over the bus"

    again = Collector(bus, "camera/front/**")
    live.handle.undeclare()
    rep = spawn_service("capture", ["--source", "replay", "--file", str(out), "--start-delay", "1.5"], zenoh_port)
    assert rep.wait_exit(30) == 0, rep.output()
    assert again.wait(len(recorded), timeout=5), (again.count(), len(recorded))
    # Byte for byte and in order per topic. Across topics Zenoh may reorder: images go with other
    # priority / express settings than info and IMU (wayguide.bus QoS), so the interleaving of
    # e.g. depth and color can differ from the recording's.
    assert per_topic(again.items) == per_topic(recorded), "replay must give every payload back byte for byte"


def test_truncated_recording_is_reported_and_replayed_as_far_as_it_goes(spawn_service, bus_client, zenoh_port,
                                                                        tmp_path):
    full = tmp_path / "full.mcap"
    rng = np.random.default_rng(1)
    n = 12
    with RecordingWriter(full, {"device": "other"}) as w:
        for i in range(n):
            data = rng.integers(0, 256, 640 * 480 * 3, np.uint8).tobytes()  # noise: LZ4 can't shrink it
            w.write("wayguide/other/camera/front/color",
                    ColorImage(Header(i, i, "camera_front_optical"), 640, 480, "bgr8", data).encode(), i * 33_000_000)
    cut = tmp_path / "cut.mcap"
    raw = full.read_bytes()
    cut.write_bytes(raw[: len(raw) * 2 // 3])
    readable = sum(1 for _ in read_recording(cut))
    assert 0 < readable < n

    bus = bus_client(zenoh_port)
    got = Collector(bus, "camera/**")
    cap = spawn_service("capture", ["--source", "replay", "--file", str(cut), "--loop"], zenoh_port)
    cap.wait_alive(bus)
    # looping over what could be read: more frames than the readable part, remapped to our device
    assert got.wait(readable + 2, timeout=15, suffix="front/color"), cap.output()
    assert all(k.startswith("wayguide/wg0/") for k, _ in got.items)
    assert wait_for(lambda: any("truncated" in s.last_error for s in got.decoded("camera/state")), 5)
    assert cap.running()
    assert "is truncated or damaged after" in cap.output()
    assert cap.stop() == 0
