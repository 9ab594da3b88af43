"""Offline inputs for odometry: TUM RGB-D folders, our MCAP recordings, RealSense .bag files, the simulator.

Every reader gives the same thing: ``intrinsics`` (:class:`Intrinsics`), ``frames()`` yielding
:class:`Frame` (colour BGR, depth in metres, IMU samples since the previous frame, ground truth
pose where known) and ``groundtruth`` (list of ``(stamp_s, T_w_c)``).
"""

from __future__ import annotations

import bisect
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from services.odometry import pose as se3
from wayguide.errors import InputError
from wayguide.geometry import Intrinsics

log = logging.getLogger(__name__)

#: TUM RGB-D depth PNGs: 5000 units per metre.
TUM_DEPTH_UNITS_PER_M = 5000.0
#: The TUM "ROS default" intrinsics, used when a folder has no calibration.txt.
TUM_DEFAULT_INTRINSICS = (525.0, 525.0, 319.5, 239.5)
#: Colour and depth stamps closer than this are one frame (TUM's associate.py uses 0.02 s).
ASSOCIATE_MAX_DT_S = 0.02
#: Ground truth further than this from a frame's stamp is not used for that frame.
GT_MAX_DT_S = 0.02

ImuSample = tuple[int, tuple[float, float, float] | None, tuple[float, float, float] | None]


@dataclass
class Frame:
    seq: int
    stamp_ns: int
    color_bgr: np.ndarray
    depth_m: np.ndarray  # float32, 0 = no depth
    imu: list[ImuSample] = field(default_factory=list)  # (stamp_ns, accel or None, gyro or None)
    truth: np.ndarray | None = None  # T_w_c of the ground truth, when known
    truth_distance_m: float | None = None


def _read_list(path: Path) -> list[tuple[float, list[str]]]:
    rows = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            rows.append((float(parts[0]), parts[1:]))
        except ValueError:
            raise InputError(f"{path}: expected 'timestamp ...' lines, got {line!r}") from None
    return rows


def read_tum_trajectory(path: str | Path) -> list[tuple[float, np.ndarray]]:
    """A TUM trajectory file -> [(stamp_s, T_w_c)]."""
    out = []
    for stamp, vals in _read_list(Path(path)):
        if len(vals) != 7:
            raise InputError(f"{path}: expected 'timestamp tx ty tz qx qy qz qw', got {len(vals) + 1} columns")
        out.append((stamp, se3.from_tum([float(v) for v in vals])))
    return out


def _nearest(stamps: list[float], t: float) -> int:
    i = bisect.bisect_left(stamps, t)
    if i == 0:
        return 0
    if i == len(stamps):
        return len(stamps) - 1
    return i if stamps[i] - t < t - stamps[i - 1] else i - 1


class TumFolder:
    """A TUM RGB-D / ETH3D style folder: rgb.txt, depth.txt, [groundtruth.txt, accelerometer.txt, calibration.txt]."""

    def __init__(self, folder: str | Path, depth_units_per_m: float = TUM_DEPTH_UNITS_PER_M):
        self.folder = Path(folder)
        for name in ("rgb.txt", "depth.txt"):
            if not (self.folder / name).is_file():
                raise InputError(f"TUM folder {self.folder}: expected {name}, it is missing")
        self.depth_scale = 1.0 / depth_units_per_m
        self.rgb = _read_list(self.folder / "rgb.txt")
        self.depth = _read_list(self.folder / "depth.txt")
        if not self.rgb or not self.depth:
            raise InputError(f"TUM folder {self.folder}: expected frames in rgb.txt and depth.txt, got none")
        calib = self.folder / "calibration.txt"
        if calib.is_file():
            vals = [float(v) for v in calib.read_text().split()[:4]]
            if len(vals) != 4:
                raise InputError(f"{calib}: expected 'fx fy cx cy', got {calib.read_text()!r}")
            fx, fy, cx, cy = vals
        else:
            fx, fy, cx, cy = TUM_DEFAULT_INTRINSICS
        first = cv2.imread(str(self.folder / self.rgb[0][1][0]), cv2.IMREAD_COLOR)
        if first is None:
            raise InputError(f"TUM folder {self.folder}: cannot read {self.rgb[0][1][0]}")
        self.intrinsics = Intrinsics(first.shape[1], first.shape[0], fx, fy, cx, cy)
        gt = self.folder / "groundtruth.txt"
        self.groundtruth = read_tum_trajectory(gt) if gt.is_file() else []
        acc = self.folder / "accelerometer.txt"
        self.accel = [(t, tuple(float(v) for v in vals[:3])) for t, vals in _read_list(acc)] if acc.is_file() else []
        self.pairs = self._associate()

    def _associate(self) -> list[tuple[float, str, str]]:
        dstamps = [t for t, _ in self.depth]
        pairs = []
        for t, vals in self.rgb:
            j = _nearest(dstamps, t)
            if abs(dstamps[j] - t) <= ASSOCIATE_MAX_DT_S:
                pairs.append((t, vals[0], self.depth[j][1][0]))
        if not pairs:
            raise InputError(f"TUM folder {self.folder}: no rgb/depth pair within {ASSOCIATE_MAX_DT_S} s")
        return pairs

    def truth_at(self, stamp_s: float) -> np.ndarray | None:
        if not self.groundtruth:
            return None
        stamps = [t for t, _ in self.groundtruth]
        j = _nearest(stamps, stamp_s)
        return self.groundtruth[j][1] if abs(stamps[j] - stamp_s) <= GT_MAX_DT_S else None

    def frames(self) -> Iterator[Frame]:
        astamps = [t for t, _ in self.accel]
        prev_t = None
        for seq, (t, rgb_name, depth_name) in enumerate(self.pairs):
            color = cv2.imread(str(self.folder / rgb_name), cv2.IMREAD_COLOR)
            depth = cv2.imread(str(self.folder / depth_name), cv2.IMREAD_UNCHANGED)
            if color is None or depth is None or depth.dtype != np.uint16:
                raise InputError(f"TUM folder {self.folder}: frame {seq}: cannot read {rgb_name} / {depth_name} "
                                 "(expected 8-bit colour and 16-bit depth PNGs)")
            imu: list[ImuSample] = []
            if self.accel:
                lo = bisect.bisect_right(astamps, prev_t) if prev_t is not None else 0
                hi = bisect.bisect_right(astamps, t)
                imu = [(int(self.accel[k][0] * 1e9), self.accel[k][1], None) for k in range(lo, hi)]
            prev_t = t
            yield Frame(seq, int(round(t * 1e9)), color, depth.astype(np.float32) * np.float32(self.depth_scale), imu,
                        self.truth_at(t))


class McapRecording:
    """One of our MCAP recordings: camera/front/{color,depth,info,imu} and sim/truth, matched by seq."""

    def __init__(self, path: str | Path, device: str | None = None):
        from schemas.keys import split_key

        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"recording: expected an existing .mcap file, got {str(self.path)!r}")
        self.device = device
        self._split = split_key
        self.intrinsics: Intrinsics | None = None
        self.groundtruth: list[tuple[float, np.ndarray]] = []
        # One pass for intrinsics and ground truth (frames are streamed again in frames()).
        for suffix, msg in self._messages(only=("camera/front/info", "sim/truth")):
            if suffix == "camera/front/info" and self.intrinsics is None:
                self.intrinsics = Intrinsics(msg.width, msg.height, msg.fx_px, msg.fy_px, msg.cx_px, msg.cy_px)
            elif suffix == "sim/truth":
                T = se3.make(se3.R_from_quat(msg.orientation_xyzw), msg.position_m)
                self.groundtruth.append((msg.header.stamp_ns * 1e-9, T))
        if self.intrinsics is None:
            raise InputError(f"recording {self.path}: expected camera/front/info messages, found none")

    def _messages(self, only: tuple[str, ...]):
        from schemas.keys import decode_for_key
        from services.capture.recording import read_recording
        from wayguide.errors import SchemaError

        for rec in read_recording(self.path):
            try:
                device, suffix = self._split(rec.key)
            except SchemaError:
                continue
            if suffix not in only or (self.device and device != self.device):
                continue
            try:
                yield suffix, decode_for_key(rec.key, rec.payload)
            except SchemaError as exc:
                log.warning("recording %s: skipped a malformed %s message: %s", self.path, suffix, exc)

    def frames(self) -> Iterator[Frame]:
        """Frames in seq order; a frame is complete once a message of a later seq shows up (so its
        IMU batch and ground truth, written after the images, are in)."""
        from schemas.images import color_array, depth_m

        parts: dict[int, dict] = {}
        imu: list[ImuSample] = []
        wanted = ("camera/front/color", "camera/front/depth", "camera/front/imu", "sim/truth")
        names = {"camera/front/color": "color", "camera/front/depth": "depth", "sim/truth": "truth"}

        def flush(before: int | None):
            nonlocal imu
            for seq in sorted(k for k in parts if before is None or k < before):
                got = parts.pop(seq)
                if "color" not in got or "depth" not in got:
                    continue
                c, d, t = got["color"], got["depth"], got.get("truth")
                stamp = c.header.stamp_ns
                now = [x for x in imu if x[0] <= stamp]
                imu = [x for x in imu if x[0] > stamp]
                T = se3.make(se3.R_from_quat(t.orientation_xyzw), t.position_m) if t is not None else None
                yield Frame(seq, stamp, color_array(c), depth_m(d), now, T,
                            t.distance_walked_m if t is not None else None)

        for suffix, msg in self._messages(only=wanted):
            seq = msg.header.seq
            yield from flush(seq)
            if suffix == "camera/front/imu":
                imu.extend((s_, tuple(a), tuple(g)) for s_, a, g in zip(msg.stamps_ns, msg.accel_mps2, msg.gyro_radps))
            else:
                parts.setdefault(seq, {})[names[suffix]] = msg
        yield from flush(None)


class RealSenseBag:
    """A RealSense SDK recording (``.bag`` rosbag1, ``.db3`` rosbag2), depth aligned to colour.

    Read through the capture's :class:`~services.capture.sources.bag.BagSource` (sensors read
    directly, as fast as read): the pipeline's playback drops frame 0, carries one motion sample
    per frameset, and under load its first ``try_wait_for_frames`` can time out before playback
    has started, which read as an empty bag (seen once in CI; shared notes/dependencies.md).
    """

    def __init__(self, path: str | Path):
        from services.capture.sources.bag import BagSource
        from services.capture.sources.base import FrameError
        from wayguide.errors import DeviceError

        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"bag: expected an existing .bag or .db3 file, got {str(self.path)!r}")
        self.groundtruth: list[tuple[float, np.ndarray]] = []
        self.frame_errors = 0
        src = BagSource(self.path, realtime=False)
        try:
            src.open()
        except DeviceError as exc:
            raise InputError(f"bag {self.path}: {exc}") from None
        self._frames: list[Frame] = []
        try:
            if not (src.has_color and src.has_depth):
                raise InputError(f"bag {self.path}: expected colour and depth streams, "
                                 f"got colour={src.has_color} depth={src.has_depth}")
            self.intrinsics = src.intrinsics["front"]
            while True:
                try:
                    f = src.read()
                except FrameError as exc:
                    self.frame_errors += 1
                    log.warning("bag %s: frame skipped (%s)", self.path.name, exc)
                    continue
                if f is None:
                    break
                if f.color_bgr is None or f.depth is None:
                    self.frame_errors += 1
                    log.warning("bag %s: frame %d has no %s, skipped", self.path.name, f.seq,
                                "colour" if f.color_bgr is None else "depth")
                    continue
                depth = f.depth.astype(np.float32) * np.float32(f.depth_units_m)
                self._frames.append(Frame(f.seq, int(f.stamp_ns), f.color_bgr, depth, list(f.imu or [])))
        finally:
            src.close()
        if not self._frames:
            raise InputError(f"bag {self.path}: expected colour+depth framesets, found none")

    def frames(self) -> Iterator[Frame]:
        yield from self._frames


class SimulatedWalk:
    """Frames straight from ``services.capture.sim.Simulator`` (no files)."""

    def __init__(self, scenario: str, seed: int, duration_s: float, **params):
        from services.capture.sim import Simulator

        self.sim = Simulator(scenario, seed=seed, duration_s=duration_s, **params)
        k = self.sim.intrinsics["front"]
        if isinstance(k, (tuple, list)):
            w, h, fx, fy, cx, cy = k
        else:
            w, h, fx, fy, cx, cy = k.width, k.height, k.fx_px, k.fy_px, k.cx_px, k.cy_px
        self.intrinsics = Intrinsics(int(w), int(h), float(fx), float(fy), float(cx), float(cy))
        self.depth_units_m = float(self.sim.depth_units_m)
        self.groundtruth: list[tuple[float, np.ndarray]] = []

    def frames(self) -> Iterator[Frame]:
        for f in self.sim.frames():
            tr = f.truth
            T = se3.make(se3.R_from_quat(tr["orientation_xyzw"]), tr["position_m"])
            self.groundtruth.append((f.stamp_ns * 1e-9, T))
            imu = [(int(s), tuple(a), tuple(g)) for s, a, g in f.imu]
            yield Frame(f.seq, int(f.stamp_ns), f.color_bgr, f.depth_mm.astype(np.float32) * np.float32(self.depth_units_m),
                        imu, T, float(tr.get("distance_walked_m", 0.0)))


def open_input(spec: str):
    """``folder`` (TUM), ``file.mcap``, ``file.bag`` / ``file.db3`` or ``sim:<scenario>[:seed[:duration_s]]``."""
    if spec.startswith("sim:"):
        parts = spec.split(":")
        scenario = parts[1]
        seed = int(parts[2]) if len(parts) > 2 and parts[2] else 0
        duration = float(parts[3]) if len(parts) > 3 and parts[3] else 60.0
        return SimulatedWalk(scenario, seed, duration)
    p = Path(spec)
    if p.is_dir():
        return TumFolder(p)
    if p.suffix == ".mcap":
        return McapRecording(p)
    if p.suffix in (".bag", ".db3"):
        return RealSenseBag(p)
    raise InputError(f"input: expected a TUM folder, a .mcap, a .bag / .db3 or sim:<scenario>[:seed[:duration]], got {spec!r}")
