"""Key expressions, each bound to exactly one schema.

Every key is ``wayguide/<device>/<service>/<topic>``; this table holds the
``<service>/<topic>`` part. ``schemas/README.md`` is generated from it
(``python -m schemas`` prints the table).
"""

from __future__ import annotations

from dataclasses import dataclass

from schemas import messages as m
from schemas.base import Message
from wayguide.errors import SchemaError

ROOT = "wayguide"


@dataclass(frozen=True)
class Topic:
    suffix: str
    schema: type[Message]
    publisher: str
    doc: str


TOPICS: tuple[Topic, ...] = (
    Topic("camera/front/color", m.ColorImage, "capture", "D455 colour, 640x480 @ 30 Hz"),
    Topic("camera/front/depth", m.DepthImage, "capture", "D455 depth aligned to colour"),
    Topic("camera/front/info", m.CameraInfo, "capture", "front intrinsics (colour = aligned depth)"),
    Topic("camera/front/imu", m.ImuBatch, "capture", "D455 accel + gyro, batched per frame"),
    Topic("camera/left/color", m.ColorImage, "capture", "left webcam (only while enabled)"),
    Topic("camera/left/info", m.CameraInfo, "capture", "left webcam intrinsics"),
    Topic("camera/right/color", m.ColorImage, "capture", "right webcam (only while enabled)"),
    Topic("camera/right/info", m.CameraInfo, "capture", "right webcam intrinsics"),
    Topic("camera/control", m.CameraControl, "crossroad", "enable/disable a side camera"),
    Topic("camera/state", m.CameraState, "capture", "per-camera state and drop counters"),
    Topic("sim/truth", m.SimTruth, "capture", "simulator ground truth per frame"),
    Topic("odometry/pose", m.Odometry, "odometry", "pose, distance walked, heading, method"),
    Topic("odometry/dynamic_mask", m.MaskImage, "odometry", "pixels that do not fit (moving things)"),
    Topic("obstacles/hazards", m.Obstacles, "obstacles", "nearest hazard left/ahead/right"),
    Topic("obstacles/labels", m.MaskImage, "obstacles", "per-pixel class image (optional)"),
    Topic("crossroad/detections", m.VehicleDetections, "crossroad", "YOLO vehicle boxes per camera"),
    Topic("crossroad/tracks", m.VehicleTracks, "crossroad", "tracked vehicles with speed, TTA"),
    Topic("crossroad/state", m.CrossingState, "crossroad", "NO_ROAD / WAIT / CROSS / UNKNOWN ..."),
    Topic("voice/request", m.SpeechRequest, "any", "what a service wants said"),
    Topic("voice/event", m.SpeechEvent, "voice", "what voice said, cut, skipped"),
    Topic("capture/health", m.ServiceHealth, "capture", "heartbeat"),
    Topic("odometry/health", m.ServiceHealth, "odometry", "heartbeat"),
    Topic("obstacles/health", m.ServiceHealth, "obstacles", "heartbeat"),
    Topic("crossroad/health", m.ServiceHealth, "crossroad", "heartbeat"),
    Topic("voice/health", m.ServiceHealth, "voice", "heartbeat"),
    Topic("recorder/health", m.ServiceHealth, "recorder", "heartbeat"),
)

BY_SUFFIX: dict[str, Topic] = {t.suffix: t for t in TOPICS}

#: Liveliness tokens: ``wayguide/<device>/<service>/alive``.
ALIVE_TOPIC = "alive"


def key(device: str, suffix: str) -> str:
    """Full key expression for ``suffix`` on ``device``; the suffix must be a known topic."""
    if suffix not in BY_SUFFIX:
        raise SchemaError(f"key: expected one of the known topics, got {suffix!r}")
    if not device or "/" in device or "*" in device:
        raise SchemaError(f"device: expected a single key segment, got {device!r}")
    return f"{ROOT}/{device}/{suffix}"


def split_key(full_key: str) -> tuple[str, str]:
    """``wayguide/dev/camera/front/color`` -> ("dev", "camera/front/color")."""
    parts = str(full_key).split("/", 2)
    if len(parts) < 3 or parts[0] != ROOT:
        raise SchemaError(f"key: expected '{ROOT}/<device>/<service>/<topic>', got {full_key!r}")
    return parts[1], parts[2]


def topic_for_key(full_key: str) -> Topic:
    _, suffix = split_key(full_key)
    topic = BY_SUFFIX.get(suffix)
    if topic is None:
        raise SchemaError(f"key {full_key!r}: no schema is bound to '{suffix}'")
    return topic


def decode_for_key(full_key: str, payload: bytes) -> Message:
    """Decode ``payload`` with the schema bound to ``full_key`` (raises SchemaError)."""
    return topic_for_key(full_key).schema.decode(payload)


def markdown_table() -> str:
    lines = [
        "| key expression | schema | v | publisher | what |",
        "|---|---|---|---|---|",
    ]
    for t in TOPICS:
        lines.append(f"| `wayguide/<device>/{t.suffix}` | `{t.schema.SCHEMA}` | {t.schema.VERSION} | {t.publisher} | {t.doc} |")
    lines.append(f"| `wayguide/<device>/<service>/alive` | liveliness token | - | every service | present while the service runs |")
    return "\n".join(lines)
