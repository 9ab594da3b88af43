import msgpack
import numpy as np
import pytest

from schemas import keys
from schemas.images import color_array, color_msg, depth_array, depth_msg, mask_array, mask_msg, summarize
from schemas.messages import (
    ALL_MESSAGES, CameraControl, DepthImage, Hazard, Header, ImuBatch, Obstacles, Odometry, SpeechRequest,
)
from wayguide.errors import SchemaError


def hdr(seq=0):
    return Header(seq, 123_000_000, "front")


def test_every_topic_bound_to_a_known_schema():
    assert len({t.suffix for t in keys.TOPICS}) == len(keys.TOPICS)
    for t in keys.TOPICS:
        assert t.schema in ALL_MESSAGES
    assert keys.key("wg0", "camera/front/color") == "wayguide/wg0/camera/front/color"
    with pytest.raises(SchemaError, match="known topics"):
        keys.key("wg0", "camera/front/colour")


def test_roundtrip_nested_message():
    msg = Obstacles(hdr(), [Hazard("ahead", "drop_off", 1.0, 2.5, -0.15, 0.9)], "ok", True, 1.6, -20.0, 1.0, 0.8)
    back = Obstacles.decode(msg.encode())
    assert back == msg
    assert isinstance(back.hazards[0], Hazard)


def test_validation_on_build_says_field_expected_actual():
    with pytest.raises(SchemaError, match=r"Header.seq: expected int, got str"):
        Header("1", 0, "x")
    with pytest.raises(SchemaError, match=r"Odometry.position_m: expected 3 values, got 2"):
        Odometry(hdr(), [0.0, 1.0], [0, 0, 0, 1.0], 0.0, 0.0, "flow", "", 0.5, True)
    with pytest.raises(SchemaError, match="finite"):
        Hazard("ahead", "obstacle", float("nan"), 0.0, 0.5, 0.5)
    with pytest.raises(SchemaError, match="expected one of"):
        CameraControl(hdr(), "back", True, "test")


def test_decode_errors_name_the_problem():
    good = CameraControl(hdr(), "left", True, "test").encode()
    data = msgpack.unpackb(good)
    data["v"] = 2
    with pytest.raises(SchemaError, match=r"CameraControl.v: expected version 1, got 2"):
        CameraControl.decode(msgpack.packb(data))
    data["v"] = 1
    data["enable"] = "yes"
    with pytest.raises(SchemaError, match=r"CameraControl.enable: expected bool, got str"):
        CameraControl.decode(msgpack.packb(data))
    del data["enable"]
    with pytest.raises(SchemaError, match=r"CameraControl.enable: missing"):
        CameraControl.decode(msgpack.packb(data))
    with pytest.raises(SchemaError, match="not valid msgpack"):
        CameraControl.decode(b"\xc1garbage")
    with pytest.raises(SchemaError, match=r"schema: expected 'CameraControl', got 'Odometry'"):
        CameraControl.decode(Odometry(hdr(), [0.0] * 3, [0, 0, 0, 1.0], 0.0, 0.0, "x", "", 0.0, False).encode())
    data = msgpack.unpackb(good)
    data["extra"] = 1
    with pytest.raises(SchemaError, match="unexpected field"):
        CameraControl.decode(msgpack.packb(data))


def test_images_raw_and_compressed():
    rng = np.random.default_rng(0)
    bgr = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    assert np.array_equal(color_array(color_msg(hdr(), bgr)), bgr)
    jpeg = color_msg(hdr(), bgr, compress=True)
    assert jpeg.encoding == "jpeg" and color_array(jpeg).shape == bgr.shape
    depth = rng.integers(0, 10000, (48, 64), dtype=np.uint16)
    for compress in (False, True):
        msg = DepthImage.decode(depth_msg(hdr(), depth, 0.001, compress).encode())
        assert np.array_equal(depth_array(msg), depth)  # PNG depth is lossless
    mask = (rng.random((48, 64)) > 0.5).astype(np.uint8)
    assert np.array_equal(mask_array(mask_msg(hdr(), mask)), mask)
    s = summarize(depth_msg(hdr(), depth, 0.001))
    assert s["shape"] == [48, 64] and s["dtype"] == "uint16" and s["centre"] == int(depth[24, 32])


def test_image_size_mismatch_rejected():
    with pytest.raises(SchemaError, match=r"expected 6144 bytes for 64x48 16UC1, got 10"):
        DepthImage(hdr(), 64, 48, 0.001, "16UC1", b"0123456789")


def test_imu_batch_shapes():
    ImuBatch(hdr(), [1, 2], [[0, -9.8, 0]] * 2, [[0, 0, 0]] * 2)
    with pytest.raises(SchemaError, match="expected 2 accel and gyro samples"):
        ImuBatch(hdr(), [1, 2], [[0, -9.8, 0]], [[0, 0, 0]] * 2)


def test_speech_request_rules():
    with pytest.raises(SchemaError, match="ttl_s"):
        SpeechRequest(hdr(), "r1", "Stop.", "urgent", "obstacle", "obstacle:ahead", 0.0)
