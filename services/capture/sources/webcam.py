"""USB webcams (left/right side cameras, or a colour-only front) through OpenCV ``VideoCapture``.

``spec`` is a device index ("0", "/dev/video2") or a video file. A device that fails to read is
reopened with backoff (DeviceError -> Reopener); a video file ends (or rewinds with ``loop``).
Uncalibrated webcams get nominal intrinsics from their horizontal field of view.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import cv2

from services.capture.sources.base import Frame, FrameError, Intrinsics, Pacer, Source
from wayguide.errors import DeviceError

log = logging.getLogger(__name__)

#: A video file without a usable FPS tag is paced at this rate.
DEFAULT_FILE_FPS = 30.0


def is_device(spec: str) -> bool:
    return spec.isdigit() or spec.startswith("/dev/video")


class WebcamSource(Source):
    def __init__(self, spec: str, camera: str = "left", width: int = 640, height: int = 480,
                 hfov_deg: float = 60.0, realtime: bool = True, loop: bool = False,
                 stop: threading.Event | None = None):
        self.spec = str(spec)
        self.camera = camera
        self.name = f"webcam:{camera}"
        self.reopenable = is_device(self.spec)  # a video file that fails, fails for good
        self.width, self.height = width, height
        self.hfov_deg = hfov_deg
        self.loop = loop
        self.stop = stop or threading.Event()
        self.pacer = Pacer(realtime and not is_device(self.spec), self.stop)
        self._cap = None
        self._seq = 0
        self._fps = DEFAULT_FILE_FPS
        self._file_t0_ns = 0
        self.intrinsics: dict[str, Intrinsics] = {}

    def open(self) -> None:
        if is_device(self.spec):
            target = int(self.spec) if self.spec.isdigit() else self.spec
            cap = cv2.VideoCapture(target)
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        else:
            if not Path(self.spec).is_file():
                raise DeviceError(f"webcam {self.camera}: expected a device index or a video file, got {self.spec!r}")
            cap = cv2.VideoCapture(self.spec)
        if not cap.isOpened():
            cap.release()
            raise DeviceError(f"webcam {self.camera}: cannot open {self.spec!r}")
        self._cap = cap
        fps = cap.get(cv2.CAP_PROP_FPS)
        self._fps = fps if fps and fps > 0 else DEFAULT_FILE_FPS
        w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)) or self.width
        h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)) or self.height
        self.intrinsics = {self.camera: Intrinsics.from_fov(w, h, self.hfov_deg)}
        self._file_t0_ns = time.time_ns()
        self.pacer.reset()
        log.info("webcam %s: %s open, %dx%d @ %.1f fps", self.camera, self.spec, w, h, self._fps)

    def read(self) -> Frame | None:
        if self._cap is None:
            raise DeviceError(f"webcam {self.camera}: not open")
        try:
            ok, img = self._cap.read()
        except cv2.error as exc:
            raise FrameError(f"webcam {self.camera}: decode error ({exc})") from None
        if not ok or img is None:
            if is_device(self.spec):
                raise DeviceError(f"webcam {self.camera}: read failed (unplugged?)")
            if self.loop:
                self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                ok, img = self._cap.read()
                self.pacer.reset()
                self._file_t0_ns = time.time_ns()
            if not ok or img is None:
                return None
        if is_device(self.spec):
            stamp = time.time_ns()
        else:
            pos = self._cap.get(cv2.CAP_PROP_POS_FRAMES)
            stamp = self._file_t0_ns + int(max(0.0, pos - 1) / self._fps * 1e9)
            self.pacer.wait(stamp)
        intr = self.intrinsics.get(self.camera)
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        if intr is not None and img.shape[:2] != (intr.height, intr.width):
            raise FrameError(f"webcam {self.camera}: expected {intr.width}x{intr.height}, got {img.shape[1]}x{img.shape[0]}")
        frame = Frame(self._seq, stamp, img, intrinsics=dict(self.intrinsics))
        self._seq += 1
        return frame

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
