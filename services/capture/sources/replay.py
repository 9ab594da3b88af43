"""Our own MCAP recordings as a capture source: payloads re-published byte for byte.

Only what capture itself publishes is forwarded (camera images, info, IMU, sim truth): the
recording's camera/state, health and control messages, and other services' outputs, are not.
Side-camera topics pass only while that camera is enabled, so a crossroad service that enables
a camera works on a replay as on the device. Keys are remapped to our device when the recording
was made on another one.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from schemas.keys import ROOT, split_key
from services.capture.recording import read_metadata, read_recording
from wayguide.errors import RecordingError, SchemaError

log = logging.getLogger(__name__)

#: Topic suffixes capture forwards from a recording.
FORWARDED = ("camera/front/color", "camera/front/depth", "camera/front/info", "camera/front/imu",
             "camera/left/color", "camera/left/info", "camera/right/color", "camera/right/info", "sim/truth")


@dataclass
class ReplayItem:
    key: str  # remapped to our device
    suffix: str
    camera: str | None  # "left"/"right" for side topics
    log_time_ns: int
    payload: bytes


def camera_of(suffix: str) -> str | None:
    parts = suffix.split("/")
    if len(parts) >= 3 and parts[0] == "camera" and parts[1] in ("front", "left", "right"):
        return parts[1]
    return None


class ReplaySource:
    name = "replay"

    def __init__(self, path: str | Path, device: str, loop: bool = False, stop: threading.Event | None = None):
        self.path = Path(path)
        self.device = device
        self.loop = loop
        self.stop = stop or threading.Event()
        self.errors: list[str] = []
        self.recorded_device: str | None = None
        self.skipped: dict[str, int] = {}
        self.loops = 0

    def open(self) -> None:
        if not self.path.is_file():
            raise RecordingError(f"replay: expected an existing MCAP recording, got {str(self.path)!r}")
        meta = read_metadata(self.path)
        self.recorded_device = meta.get("device")
        if self.recorded_device and self.recorded_device != self.device:
            log.info("replay: recording made on device %r, published as %r", self.recorded_device, self.device)

    def _on_error(self, text: str) -> None:
        self.errors.append(text)

    def items(self) -> Iterator[ReplayItem]:
        """Every forwarded message in recorded order (repeats with ``loop``)."""
        while not self.stop.is_set():
            n = 0
            for rec in read_recording(self.path, on_error=self._on_error):
                if self.stop.is_set():
                    return
                try:
                    device, suffix = split_key(rec.key)
                except SchemaError:
                    self.skipped[rec.key] = self.skipped.get(rec.key, 0) + 1
                    continue
                if suffix not in FORWARDED:
                    self.skipped[suffix] = self.skipped.get(suffix, 0) + 1
                    continue
                n += 1
                yield ReplayItem(f"{ROOT}/{self.device}/{suffix}", suffix, camera_of(suffix), rec.log_time_ns,
                                 rec.payload)
            if not self.loop or n == 0:
                return
            self.loops += 1
            log.info("replay: end of %s, looping (%d)", self.path.name, self.loops)

    def close(self) -> None:
        """Nothing held open between items."""
