"""The live RealSense source against a fake pyrealsense2: device faults while opening."""

import types

import pytest

from services.capture.sources import realsense as mod
from wayguide.errors import DeviceError


class _Enum:
    def __init__(self, name):
        self.name = name

    def __repr__(self):
        return self.name


class _Intrinsics:
    width, height, fx, fy, ppx, ppy, model, coeffs = 64, 48, 50.0, 50.0, 32.0, 24.0, "none", [0.0] * 5


class _Profile:
    def __init__(self, stream, fps=30):
        self.stream, self._fps = stream, fps

    def stream_type(self):
        return self.stream

    def fps(self):
        return self._fps

    def as_video_stream_profile(self):
        return self

    def get_intrinsics(self):
        return _Intrinsics()

    def get_extrinsics_to(self, other):
        raise RuntimeError("no extrinsics")


class FakeRs:
    """Just enough of pyrealsense2 for RealSenseSource.open/close; ``fail`` names what raises."""

    def __init__(self, fail=()):
        self.fail = set(fail)
        self.log = []
        rs = self
        self.stream = types.SimpleNamespace(color=_Enum("color"), depth=_Enum("depth"), accel=_Enum("accel"),
                                            gyro=_Enum("gyro"))
        self.format = types.SimpleNamespace(bgr8=_Enum("bgr8"), z16=_Enum("z16"))
        self.camera_info = types.SimpleNamespace(name="name")

        def maybe_fail(what):
            rs.log.append(what)
            if what in rs.fail:
                raise RuntimeError(f"{what} failed (fake)")

        class Motion:
            def is_motion_sensor(self):
                return True

            def get_stream_profiles(self):
                return [_Profile(rs.stream.accel, 250), _Profile(rs.stream.gyro, 200)]

            def open(self, profiles):
                maybe_fail("motion.open")

            def start(self, queue):
                maybe_fail("motion.start")

            def stop(self):
                maybe_fail("motion.stop")

            def close(self):
                maybe_fail("motion.close")

        class DepthSensor:
            def is_motion_sensor(self):
                return False

            def get_depth_scale(self):
                maybe_fail("depth_scale")
                return 0.001

        class Device:
            def query_sensors(self):
                return [DepthSensor(), Motion()]

            def first_depth_sensor(self):
                return DepthSensor()

            def get_info(self, key):
                return "Fake D455"

        class PipelineProfile:
            def get_device(self):
                return Device()

            def get_streams(self):
                return [_Profile(rs.stream.color), _Profile(rs.stream.depth)]

        class Pipeline:
            def start(self, cfg):
                maybe_fail("pipe.start")
                return PipelineProfile()

            def stop(self):
                maybe_fail("pipe.stop")

        class Config:
            def enable_stream(self, *a):
                pass

            def enable_device(self, *a):
                pass

        class Context:
            def query_devices(self):
                return [object()]

        self.config, self.pipeline, self.context = Config, Pipeline, Context
        self.align = lambda stream: object()
        self.frame_queue = lambda n, keep: object()


@pytest.fixture
def fake_rs(monkeypatch):
    def make(fail=()):
        rs = FakeRs(fail)
        monkeypatch.setattr(mod, "import_rs", lambda: rs)
        return rs
    return make


@pytest.mark.parametrize("failing", ["motion.open", "motion.start"])
def test_a_motion_sensor_that_fails_to_start_leaves_colour_and_depth_running(fake_rs, failing, caplog):
    # an IMU fault must not take out colour + depth (all obstacle detection)
    rs = fake_rs({failing})
    src = mod.RealSenseSource()
    src.open()  # no exception: the camera goes on without the IMU
    assert not src.has_imu and src._motion_queue is None and src._motion_sensor is None
    assert src._pipe is not None and "pipe.stop" not in rs.log  # the pipeline is still running
    assert "motion.close" in rs.log  # only the motion sensor was closed
    assert any("without the IMU" in r.getMessage() and r.levelname == "ERROR" for r in caplog.records)
    src.close()
    assert rs.log.count("pipe.stop") == 1


def test_a_failure_after_the_pipeline_started_stops_it_and_is_a_device_error(fake_rs):
    rs = fake_rs({"depth_scale"})
    src = mod.RealSenseSource()
    with pytest.raises(DeviceError, match="setting it up failed.*depth_scale failed"):
        src.open()
    assert "pipe.stop" in rs.log and src._pipe is None  # not left holding the camera


def test_a_healthy_fake_camera_opens_with_the_imu(fake_rs):
    rs = fake_rs()
    src = mod.RealSenseSource()
    src.open()
    assert src.has_imu and "motion.start" in rs.log and "motion.close" not in rs.log
    src.close()
    assert "motion.close" in rs.log and "pipe.stop" in rs.log
