"""Capture configuration: section ``[capture]`` of the TOML file, env ``WAYGUIDE_CAPTURE_*``, flags."""

from __future__ import annotations

from dataclasses import dataclass, field

from wayguide.errors import ConfigError

SOURCES = ("realsense", "bag", "webcam", "sim", "replay")


@dataclass
class CaptureConfig:
    source: str = "realsense"
    #: bag/replay file, or the webcam spec (index, /dev/videoN or a video file) of --source webcam.
    file: str = ""
    #: Pace files at their recorded rate; False: as fast as the consumers take them.
    realtime: bool = True
    #: Playback speed of files when real time (1 = as recorded, 2 = twice as fast, 0 = as fast as possible).
    speed: float = 1.0
    loop: bool = False
    #: Replay: move every time stamp so the recording plays as if captured now (what services
    #: with freshness checks need: voice drops a warning whose frame is older than its ttl).
    #: Off (the default): payloads go out byte for byte, with their recorded stamps.
    restamp: bool = False
    #: Stay up (heartbeat, state, control) after the end of a file instead of exiting.
    hold: bool = False
    #: Side webcams: device index, /dev/videoN or a video file; "" = none.
    left: str = ""
    right: str = ""
    #: Nominal horizontal field of view of uncalibrated webcams (typical USB webcam ~60-78 deg).
    webcam_hfov_deg: float = 60.0
    width: int = 640
    height: int = 480
    fps: int = 30
    serial: str = ""
    imu: bool = True
    #: Simulator scenario/seed/duration, and which side images it renders.
    scenario: str = "corridor"
    seed: int = 0
    duration_s: float = 60.0
    sim_sides: list[str] = field(default_factory=lambda: ["left", "right"])
    #: Simulator parameter overrides, "NAME=VALUE" (JSON value), as ``wayguide sim --param``:
    #: e.g. "side_width=1920", "side_height=1080", "side_hfov_deg=30" for a tele side lens.
    sim_params: list[str] = field(default_factory=list)
    #: Stop after this many front frames (0 = no limit).
    max_frames: int = 0
    #: Wait this long after start-up before the first frame (lets subscribers connect).
    start_delay_s: float = 0.0
    #: CameraInfo period (also sent at start and when a camera is enabled).
    info_period_s: float = 1.0
    #: camera/state period (also sent on every change).
    state_period_s: float = 1.0
    #: Longest wait between reopen attempts of a lost device.
    reconnect_max_backoff_s: float = 5.0

    def sim_param_values(self) -> dict:
        """``sim_params`` as a dict (values parsed as JSON where they are JSON, else strings)."""
        import json

        out = {}
        for item in self.sim_params:
            k, v = item.split("=", 1)
            try:
                out[k.strip()] = json.loads(v)
            except json.JSONDecodeError:
                out[k.strip()] = v
        return out

    def validate(self) -> None:
        if self.source not in SOURCES:
            raise ConfigError(f"config [capture].source: expected one of {list(SOURCES)}, got {self.source!r}")
        if self.source in ("bag", "replay", "webcam") and not self.file:
            raise ConfigError(f"capture --source {self.source}: expected --file (a recording, or a webcam index/video)")
        for name in ("left", "right"):
            if getattr(self, name) and self.source in ("sim", "replay"):
                raise ConfigError(f"capture --{name}: the {self.source} source brings its own side cameras")
        for s in self.sim_sides:
            if s not in ("left", "right"):
                raise ConfigError(f"config [capture].sim_sides: expected 'left'/'right', got {s!r}")
        for item in self.sim_params:
            if "=" not in item:
                raise ConfigError(f"config [capture].sim_params: expected NAME=VALUE, got {item!r}")
        if self.speed < 0:
            raise ConfigError(f"capture --speed: expected >= 0 (0 = as fast as possible), got {self.speed}")
        if self.info_period_s <= 0 or self.state_period_s <= 0:
            raise ConfigError("config [capture].info_period_s/state_period_s: expected > 0")
        if self.width <= 0 or self.height <= 0 or self.fps <= 0:
            raise ConfigError(f"config [capture]: expected positive width/height/fps, got {self.width}x{self.height}@{self.fps}")
