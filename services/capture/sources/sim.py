"""The simulator (``services.capture.sim.Simulator``) as a capture source, with ground truth.

Side-camera images come inside each frame (``Frame.side``); capture publishes them only while the
camera is enabled. Paced at the simulated 30 Hz in real time, or as fast as possible.
"""

from __future__ import annotations

import logging
import threading

import numpy as np

from services.capture.sources.base import Frame, Intrinsics, Pacer, Source
from wayguide.errors import DeviceError

log = logging.getLogger(__name__)

SIDE_CAMERAS = ("left", "right")


def _truth_dict(truth) -> dict | None:
    if truth is None:
        return None
    if isinstance(truth, dict):
        return dict(truth)
    import dataclasses

    if dataclasses.is_dataclass(truth):
        return {f.name: getattr(truth, f.name) for f in dataclasses.fields(truth)}
    return dict(vars(truth))


class SimSource(Source):
    name = "sim"
    reopenable = False
    side_cameras = SIDE_CAMERAS

    def __init__(self, scenario: str, seed: int = 0, duration_s: float = 60.0, realtime: bool = True,
                 loop: bool = False, stop: threading.Event | None = None,
                 render_sides: tuple[str, ...] = SIDE_CAMERAS, speed: float = 1.0, params: dict | None = None):
        self.scenario, self.seed, self.duration_s = scenario, seed, duration_s
        #: Simulator parameter overrides (SimParams and the scenario's own, e.g. side_width).
        self.params = dict(params or {})
        # Side images are rendered for these cameras (cost CPU even while disabled: the simulator
        # fixes its cameras at start), and published only while enabled.
        self.render_sides = tuple(render_sides)
        self.loop = loop
        self.stop = stop or threading.Event()
        self.pacer = Pacer(realtime, self.stop, speed)
        self._sim = None
        self._frames = None
        self.intrinsics: dict[str, Intrinsics] = {}
        self.depth_units_m = 0.001
        self.has_imu = True
        self._seq_offset = 0
        self._last_seq = -1

    def open(self) -> None:
        try:
            from services.capture.sim import Simulator
        except ImportError as exc:
            raise DeviceError(f"sim source: services.capture.sim is not available ({exc})") from None
        self._sim = Simulator(self.scenario, self.seed, self.duration_s, **self.params)  # ConfigError names the problem
        self.intrinsics = {name: Intrinsics.coerce(i) for name, i in self._sim.intrinsics.items()}
        self.depth_units_m = float(self._sim.depth_units_m)
        sides = tuple(c for c in self.render_sides if c in self.intrinsics)
        self.side_cameras = sides
        self._frames = iter(self._sim.frames(side_cameras=sides))
        self.pacer.reset()
        log.info("sim: scenario %s seed %d, %.1f s, cameras %s", self.scenario, self.seed, self.duration_s,
                 sorted(self.intrinsics))

    def read(self) -> Frame | None:
        while True:
            sf = next(self._frames, None)
            if sf is not None:
                break
            if not self.loop or self.stop.is_set():
                return None
            self._seq_offset = self._last_seq + 1
            self.open()
        self.pacer.wait(int(sf.stamp_ns))
        imu = [(int(t), tuple(map(float, a)), tuple(map(float, g))) for t, a, g in (sf.imu or [])]
        seq = self._seq_offset + int(sf.seq)
        self._last_seq = seq
        depth = sf.depth_mm
        if depth is not None and depth.dtype != np.uint16:
            depth = depth.astype(np.uint16)
        return Frame(seq, int(sf.stamp_ns), sf.color_bgr, depth, self.depth_units_m, dict(self.intrinsics),
                     imu, dict(getattr(sf, "side", {}) or {}), _truth_dict(getattr(sf, "truth", None)))

    def close(self) -> None:
        self._frames = None
        self._sim = None
