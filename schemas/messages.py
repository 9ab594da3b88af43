"""Every message of wayguide, defined once. Key expressions bind to them in ``schemas.keys``.

Units are in the names: ``_m`` metres, ``_s`` seconds, ``_ns`` nanoseconds, ``_mps`` metres per
second, ``_mps2`` m/s^2, ``_radps`` rad/s, ``_deg`` degrees, ``_px`` pixels.
Frames: camera optical frame (x right, y down, z forward); world frame of the odometry is the
camera frame at start-up with gravity removed from pitch/roll by the IMU (see odometry docs).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from schemas.base import Message
from wayguide.errors import SchemaError

ColorEncoding = Literal["bgr8", "jpeg"]
DepthEncoding = Literal["16UC1", "png"]
MaskEncoding = Literal["mono8", "png"]
CameraName = Literal["front", "left", "right"]
Priority = Literal["urgent", "high", "normal", "low"]
HazardKind = Literal["obstacle", "drop_off", "overhang", "wall", "unknown"]
Sector = Literal["left", "ahead", "right"]
CrossingDecision = Literal["NO_ROAD", "WAIT", "CROSS", "UNKNOWN", "CROSSING", "ARRIVED"]

#: Bytes per pixel of the raw encodings.
_RAW_BPP = {"bgr8": 3, "16UC1": 2, "mono8": 1}


@dataclass
class Header(Message):
    """Sequence number, capture time and the frame the data are expressed in."""

    SCHEMA = "Header"
    seq: int
    stamp_ns: int
    frame_id: str

    def check(self) -> None:
        if self.seq < 0:
            raise SchemaError(f"Header.seq: expected >= 0, got {self.seq}")
        if self.stamp_ns < 0:
            raise SchemaError(f"Header.stamp_ns: expected >= 0, got {self.stamp_ns}")


def _check_image(schema: str, width: int, height: int, encoding: str, data: bytes) -> None:
    if width <= 0 or height <= 0:
        raise SchemaError(f"{schema}: expected positive width/height, got {width}x{height}")
    bpp = _RAW_BPP.get(encoding)
    if bpp is not None and len(data) != width * height * bpp:
        raise SchemaError(
            f"{schema}.data: expected {width * height * bpp} bytes for {width}x{height} {encoding}, got {len(data)}"
        )
    if bpp is None and not data:
        raise SchemaError(f"{schema}.data: expected a compressed {encoding} image, got 0 bytes")


@dataclass
class ColorImage(Message):
    """Colour frame, raw BGR8 on one host or JPEG across hosts."""

    SCHEMA = "ColorImage"
    header: Header
    width: int
    height: int
    encoding: ColorEncoding
    data: bytes

    def check(self) -> None:
        _check_image(self.SCHEMA, self.width, self.height, self.encoding, self.data)


@dataclass
class DepthImage(Message):
    """Depth frame, uint16 times ``depth_units_m``; 0 means no depth. Raw or lossless PNG."""

    SCHEMA = "DepthImage"
    header: Header
    width: int
    height: int
    depth_units_m: float
    encoding: DepthEncoding
    data: bytes

    def check(self) -> None:
        _check_image(self.SCHEMA, self.width, self.height, self.encoding, self.data)
        if not 0 < self.depth_units_m < 1:
            raise SchemaError(f"DepthImage.depth_units_m: expected in (0, 1), got {self.depth_units_m}")


@dataclass
class MaskImage(Message):
    """A uint8 label or mask image (dynamic-object mask, obstacle labels)."""

    SCHEMA = "MaskImage"
    header: Header
    width: int
    height: int
    encoding: MaskEncoding
    data: bytes
    labels: dict[str, int] = field(default_factory=dict)

    def check(self) -> None:
        _check_image(self.SCHEMA, self.width, self.height, self.encoding, self.data)


@dataclass
class CameraInfo(Message):
    """Pinhole intrinsics (Brown-Conrady coefficients where known) of one camera."""

    SCHEMA = "CameraInfo"
    header: Header
    camera: CameraName
    width: int
    height: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion_model: str = "none"
    coeffs: list[float] = field(default_factory=list)
    depth_units_m: float | None = None
    # Rotation (row-major 3x3) and translation of the IMU frame expressed in this camera frame.
    imu_to_camera_rotation: list[float] = field(default_factory=lambda: [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0])

    def check(self) -> None:
        if self.fx_px <= 0 or self.fy_px <= 0:
            raise SchemaError(f"CameraInfo.fx_px/fy_px: expected > 0, got {self.fx_px}, {self.fy_px}")
        if len(self.imu_to_camera_rotation) != 9:
            raise SchemaError(
                f"CameraInfo.imu_to_camera_rotation: expected 9 values, got {len(self.imu_to_camera_rotation)}"
            )


@dataclass
class ImuBatch(Message):
    """IMU samples since the last batch, in the camera optical frame (x right, y down, z forward).

    ``accel_mps2`` includes gravity (a camera at rest, level, reads about (0, -9.81, 0)).
    """

    SCHEMA = "ImuBatch"
    header: Header
    stamps_ns: list[int]
    accel_mps2: list[list[float]]
    gyro_radps: list[list[float]]

    def check(self) -> None:
        n = len(self.stamps_ns)
        if len(self.accel_mps2) != n or len(self.gyro_radps) != n:
            raise SchemaError(
                f"ImuBatch: expected {n} accel and gyro samples (one per stamp), "
                f"got {len(self.accel_mps2)} and {len(self.gyro_radps)}"
            )
        for name in ("accel_mps2", "gyro_radps"):
            for i, v in enumerate(getattr(self, name)):
                if len(v) != 3:
                    raise SchemaError(f"ImuBatch.{name}[{i}]: expected 3 values, got {len(v)}")


@dataclass
class CameraControl(Message):
    """Ask capture to enable or disable a side camera."""

    SCHEMA = "CameraControl"
    header: Header
    camera: CameraName
    enable: bool
    requested_by: str
    reason: str = ""


@dataclass
class CameraState(Message):
    """What capture says about one camera: enabled, frames sent, frames dropped and why."""

    SCHEMA = "CameraState"
    header: Header
    camera: CameraName
    enabled: bool
    source: str
    frames_sent: int
    frames_dropped: int
    last_error: str = ""


@dataclass
class Odometry(Message):
    """Pose of the camera in the odometry world frame, walked distance and heading."""

    SCHEMA = "Odometry"
    header: Header
    position_m: list[float]
    orientation_xyzw: list[float]
    distance_m: float
    heading_deg: float
    method: str
    reason: str
    confidence: float
    valid: bool
    step_m: float = 0.0
    speed_mps: float | None = None

    def check(self) -> None:
        if len(self.position_m) != 3:
            raise SchemaError(f"Odometry.position_m: expected 3 values, got {len(self.position_m)}")
        if len(self.orientation_xyzw) != 4:
            raise SchemaError(f"Odometry.orientation_xyzw: expected 4 values, got {len(self.orientation_xyzw)}")
        if not 0.0 <= self.confidence <= 1.0:
            raise SchemaError(f"Odometry.confidence: expected in [0, 1], got {self.confidence}")


@dataclass
class Hazard(Message):
    """The nearest hazard in one sector."""

    SCHEMA = "Hazard"
    sector: Sector
    kind: HazardKind
    distance_m: float
    bearing_deg: float
    height_m: float
    confidence: float
    frames_seen: int = 1


@dataclass
class Obstacles(Message):
    """Per frame: nearest hazard per sector, and what the service could see.

    ``status`` other than "ok" means the service is degraded; it never reports clear when
    ``floor_visible`` is false. ``head_in_view`` False: looking down steeply, the top of the
    view is below the head within the reach where hazards are spoken, so overhangs (a branch, a
    sign, a truck mirror) cannot be seen and no hazard there does not mean clear at head height
    (the detail says how high the view reaches); None: not judged (no floor plane, no depth).
    """

    SCHEMA = "Obstacles"
    header: Header
    hazards: list[Hazard]
    status: Literal["ok", "no_depth", "imu_stale", "no_imu", "floor_not_in_view", "uncalibrated"]
    floor_visible: bool
    camera_height_m: float
    pitch_deg: float | None
    roll_deg: float | None
    corridor_width_m: float
    clear_ahead_m: float | None = None
    detail: str = ""
    head_in_view: bool | None = None


@dataclass
class Detection(Message):
    """One detector box, pixel coordinates in the source image."""

    SCHEMA = "Detection"
    class_id: int
    class_name: str
    score: float
    box_xyxy_px: list[float]

    def check(self) -> None:
        if len(self.box_xyxy_px) != 4:
            raise SchemaError(f"Detection.box_xyxy_px: expected 4 values, got {len(self.box_xyxy_px)}")


@dataclass
class VehicleDetections(Message):
    SCHEMA = "VehicleDetections"
    header: Header
    camera: CameraName
    detections: list[Detection]
    model: str
    inference_ms: float
    image_width: int
    image_height: int


@dataclass
class Track(Message):
    """A tracked vehicle with distance, speed and time to reach the safety margin."""

    SCHEMA = "Track"
    track_id: int
    class_name: str
    box_xyxy_px: list[float]
    age_frames: int
    distance_m: float | None
    distance_sigma_m: float | None
    speed_mps: float | None
    speed_sigma_mps: float | None
    approaching: bool
    direction: Literal["left_to_right", "right_to_left", "towards", "away", "unknown"]
    time_to_margin_s: float | None
    time_to_margin_sigma_s: float | None
    distance_source: str = "pinhole"


@dataclass
class VehicleTracks(Message):
    SCHEMA = "VehicleTracks"
    header: Header
    camera: CameraName
    tracks: list[Track]
    tracker: str


@dataclass
class CrossingState(Message):
    """The crossing assistant's decision and why."""

    SCHEMA = "CrossingState"
    header: Header
    decision: CrossingDecision
    reason: str
    road_in_view: bool
    active_camera: Literal["left", "right", "none"]
    crossing_time_s: float
    road_width_m: float
    sight_needed_m: float
    sight_available_m: float | None
    clear_for_s: float | None = None
    progress_m: float | None = None
    heading_error_deg: float | None = None
    blocking_track_id: int | None = None


@dataclass
class SpeechRequest(Message):
    """Something a service wants the user to hear.

    ``key`` groups repeats of the same situation ("obstacle:ahead"); ``magnitude`` (a distance,
    a time) lets voice say it again inside the cooldown when the situation changed enough.
    """

    SCHEMA = "SpeechRequest"
    header: Header
    request_id: str
    text: str
    priority: Priority
    category: str
    key: str
    ttl_s: float
    bearing_deg: float | None = None
    magnitude: float | None = None
    source: str = ""

    def check(self) -> None:
        if self.ttl_s <= 0:
            raise SchemaError(f"SpeechRequest.ttl_s: expected > 0, got {self.ttl_s}")
        if not self.text.strip():
            raise SchemaError("SpeechRequest.text: expected non-empty text, got ''")


@dataclass
class SpeechEvent(Message):
    """What voice did with a request, with timings (testable without a speaker)."""

    SCHEMA = "SpeechEvent"
    header: Header
    request_id: str
    event: Literal["started", "finished", "interrupted", "expired", "suppressed", "dropped", "earcon"]
    text: str
    priority: Priority
    category: str
    reason: str = ""
    latency_ms: float | None = None
    duration_s: float | None = None
    audio_path: str = ""


@dataclass
class ServiceHealth(Message):
    """Periodic heartbeat of a service (liveliness alone misses a frozen process)."""

    SCHEMA = "ServiceHealth"
    header: Header
    service: str
    state: Literal["ok", "degraded", "error", "stopping"]
    detail: str
    counters: dict[str, int] = field(default_factory=dict)
    period_s: float = 1.0


@dataclass
class SimTruth(Message):
    """Ground truth from the simulator for the frame with the same ``header.seq``.

    ``hazards`` and ``vehicles`` are lists of plain maps (documented in services/capture/sim).
    """

    SCHEMA = "SimTruth"
    header: Header
    scenario: str
    position_m: list[float]
    orientation_xyzw: list[float]
    distance_walked_m: float
    hazards: list[dict[str, Any]] = field(default_factory=list)
    vehicles: list[dict[str, Any]] = field(default_factory=list)
    events: list[str] = field(default_factory=list)


ALL_MESSAGES: tuple[type[Message], ...] = (
    ColorImage,
    DepthImage,
    MaskImage,
    CameraInfo,
    ImuBatch,
    CameraControl,
    CameraState,
    Odometry,
    Obstacles,
    VehicleDetections,
    VehicleTracks,
    CrossingState,
    SpeechRequest,
    SpeechEvent,
    ServiceHealth,
    SimTruth,
)

BY_NAME: dict[str, type[Message]] = {m.SCHEMA: m for m in ALL_MESSAGES}
