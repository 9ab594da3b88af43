"""The odometry node on the FakeBus: pairs frames, publishes poses, survives bad input."""

import numpy as np
import pytest

from schemas.images import color_msg, depth_msg, mask_array
from schemas.messages import CameraInfo, Header, ImuBatch, Odometry
from services.odometry import pose as se3
from services.odometry.config import OdometryConfig
from services.odometry.node import OdometryNode
from services.odometry.synth import Scene, default_intrinsics, room
from wayguide.bus import FakeBus, FakeNetwork

FRAME_NS = 33_333_333
T0_NS = 1_000_000_000
DEPTH_UNITS_M = 0.001
G = 9.81


@pytest.fixture(scope="module")
def frames():
    intr = default_intrinsics(320, 240)
    scene = Scene(room(seed=7), intr)
    out = []
    for k in range(4):
        T = se3.make(np.eye(3), [0.0, 0.0, 0.04 * k])  # 1.2 m/s straight ahead
        out.append(scene.render(T))
    return intr, out


def _imu_batch(k, behind_ns=0):
    """Frame k's IMU batch: six still samples over its interval, ending ``behind_ns`` before it."""
    stamp = T0_NS + k * FRAME_NS
    stamps = [stamp - behind_ns - FRAME_NS + i * FRAME_NS // 6 for i in range(1, 7)]
    return ImuBatch(Header(k, stamp, "camera_front"), stamps, [[0.0, -G, 0.0]] * 6, [[0.0, 0.0, 0.0]] * 6)


def _publish_frame(bus, intr, k, color, depth_m, imu=True, imu_behind_ns=0):
    stamp = T0_NS + k * FRAME_NS
    if imu:
        bus.publish("camera/front/imu", _imu_batch(k, imu_behind_ns))
    depth = np.round(depth_m / DEPTH_UNITS_M).astype(np.uint16)
    bus.publish("camera/front/depth", depth_msg(Header(k, stamp, "camera_front"), depth, DEPTH_UNITS_M))
    bus.publish("camera/front/color", color_msg(Header(k, stamp, "camera_front"), color))


def _node_and_camera(intr, info=True):
    """A node on a FakeBus and the camera's bus beside it (with its camera info sent)."""
    net = FakeNetwork()
    cam = FakeBus("wg0", net)
    node = OdometryNode(FakeBus("wg0", net), OdometryConfig()).start(threaded=False)
    if info:
        cam.publish("camera/front/info", _info(intr))
    return node, cam


def _info(intr):
    return CameraInfo(Header(0, T0_NS, "camera_front"), "front", intr.width, intr.height, intr.fx_px, intr.fy_px,
                      intr.cx_px, intr.cy_px, depth_units_m=DEPTH_UNITS_M)


def test_node_publishes_poses_and_mask(frames):
    intr, imgs = frames
    net = FakeNetwork()
    cam, other = FakeBus("wg0", net), FakeBus("wg0", net)
    poses, masks, alive = [], [], []
    other.subscribe("odometry/pose", lambda k, m: poses.append(m))
    other.subscribe("odometry/dynamic_mask", lambda k, m: masks.append(m))
    other.watch_alive(lambda s, a: alive.append((s, a)))
    node = OdometryNode(FakeBus("wg0", net), OdometryConfig(mask_every_n=2)).start(threaded=False)
    cam.publish("camera/front/info", _info(intr))
    for k, (c, d) in enumerate(imgs):
        _publish_frame(cam, intr, k, c, d)
        assert node.run_once() is not None
    assert ("odometry", True) in alive
    assert len(poses) == 4 and all(isinstance(p, Odometry) for p in poses)
    last = poses[-1]
    assert last.valid and last.method == "flow"
    assert abs(last.distance_m - 0.12) < 0.02  # three steps of 4 cm (one chord under the anchor length)
    assert abs(np.linalg.norm(last.position_m) - 0.12) < 0.01
    assert abs(last.heading_deg) < 1.0
    assert masks and mask_array(masks[0]).shape == (intr.height, intr.width)
    node.close()


def test_node_survives_bad_frames_and_missing_info(frames):
    intr, imgs = frames
    node, cam = _node_and_camera(intr, info=False)
    c, d = imgs[0]
    _publish_frame(cam, intr, 0, c, d)
    assert node.run_once() is None  # no camera info yet: counted, not processed
    assert node.counters["frames_without_info"] == 1
    cam.publish("camera/front/info", _info(intr))
    small = c[: intr.height // 2]
    _publish_frame(cam, intr, 1, small, d[: intr.height // 2])
    assert node.run_once() is None
    assert node.counters["bad_frames"] == 1
    _publish_frame(cam, intr, 2, c, d, imu=False)  # no IMU: still works, counted
    assert node.run_once() is not None
    assert node.counters["frames_without_imu"] == 1
    node.close()


def test_node_reports_darkness_as_invalid_without_motion(frames):
    intr, _ = frames
    net = FakeNetwork()
    cam, other = FakeBus("wg0", net), FakeBus("wg0", net)
    poses = []
    other.subscribe("odometry/pose", lambda k, m: poses.append(m))
    node = OdometryNode(FakeBus("wg0", net), OdometryConfig()).start(threaded=False)
    cam.publish("camera/front/info", _info(intr))
    rng = np.random.default_rng(0)
    for k in range(5):
        dark = rng.integers(0, 4, (intr.height, intr.width, 3), dtype=np.uint8)  # sensor noise in the dark
        depth = np.zeros((intr.height, intr.width), np.float32)
        _publish_frame(cam, intr, k, dark, depth)
        node.run_once()
    assert all(not p.valid for p in poses[1:])
    assert "dark" in poses[-1].reason
    assert np.linalg.norm(poses[-1].position_m) == 0.0 and poses[-1].distance_m == 0.0
    node.close()


def test_node_waits_briefly_for_the_imu_batch_that_ends_at_a_frame(frames):
    # the IMU travels on its own key: a batch can arrive just after its frame's images. The node
    # waits for it (node.IMU_WAIT_S) so the gyro's rotation is this step's; a batch that does not
    # come is counted and the frame goes on without it
    import threading

    from services.odometry.node import IMU_WAIT_S

    assert IMU_WAIT_S > 0.01  # the batch below comes 10 ms after its images

    intr, imgs = frames
    node, cam = _node_and_camera(intr)
    c, d = imgs[0]
    _publish_frame(cam, intr, 0, c, d)
    assert node.run_once() is not None
    c, d = imgs[1]
    _publish_frame(cam, intr, 1, c, d, imu=False)
    stamp1 = T0_NS + FRAME_NS
    late = threading.Timer(0.01, lambda: cam.publish("camera/front/imu", _imu_batch(1)))
    late.start()
    assert node.run_once() is not None
    late.join()
    assert node.odo.gyro_last_ns == stamp1  # this frame's own samples were in its step
    assert node.counters["imu_late"] == 0
    c, d = imgs[2]
    _publish_frame(cam, intr, 2, c, d, imu=False)  # this one's never comes
    assert node.run_once() is not None
    assert node.counters["imu_late"] == 1
    node.close()


def test_node_stops_waiting_for_an_imu_that_never_reaches_its_frames(frames):
    # a source whose IMU batches end well before their frames (an IMU clock behind the frames'):
    # waiting would cost most of a frame period every time, so after a few vain waits the node
    # stops waiting, and starts again when a batch reaches its frame
    import time

    from services.odometry.node import IMU_LATE_RUN_MAX, IMU_WAIT_S

    intr, imgs = frames
    node, cam = _node_and_camera(intr)
    behind_ns = 20_000_000
    spent = []
    for k in range(IMU_LATE_RUN_MAX + 3):
        _publish_frame(cam, intr, k, *imgs[k % len(imgs)], imu_behind_ns=behind_ns)
        t0 = time.monotonic()
        assert node.run_once() is not None
        spent.append(time.monotonic() - t0)
    assert node.counters["imu_late"] == IMU_LATE_RUN_MAX
    assert all(s >= IMU_WAIT_S for s in spent[:IMU_LATE_RUN_MAX])
    assert node._imu_late_run == IMU_LATE_RUN_MAX  # and the later frames did not wait
    # a batch that reaches its frame again: waiting resumes for the next late one
    k = IMU_LATE_RUN_MAX + 3
    _publish_frame(cam, intr, k, *imgs[0])
    assert node.run_once() is not None
    assert node._imu_late_run == 0
    node.close()


def test_heartbeat_says_degraded_when_frames_come_but_no_pose(frames):
    """After good frames, frames that all fail (the wrong size for the camera info here) give no
    pose: the heartbeat must not keep the last pose's "ok" (the crossroad relies on poses)."""
    from services.odometry import node as node_mod

    intr, imgs = frames
    node, cam = _node_and_camera(intr)
    for k, (c, d) in enumerate(imgs[:2]):
        _publish_frame(cam, intr, k, c, d)
        assert node.run_once() is not None
    node._counters()
    assert node.heartbeat.state == "ok"
    c, d = imgs[2]
    for k in range(2, 6):
        _publish_frame(cam, intr, k, c[: intr.height // 2], d[: intr.height // 2])
        assert node.run_once() is None
    node.last_pose_t -= node_mod.FRAME_TIMEOUT_S + 0.1  # the last pose is that old now
    node._counters()
    assert node.heartbeat.state == "degraded"
    assert "no pose" in node.heartbeat.detail and "expected 320x240" in node.heartbeat.detail
    _publish_frame(cam, intr, 6, c, d)
    assert node.run_once() is not None  # a good frame again: ok again
    assert node.heartbeat.state == "ok"
    node.close()
