"""``wayguide eval obstacles <recording> --json OUT [--overlay-out PNG]``: offline evaluation.

Inputs:
- an MCAP recording of ours (``wayguide sim`` / ``wayguide record``): camera/front/{info,depth,imu,
  color} and, from the simulator, sim/truth (scored: recall and precision per hazard kind, distance
  error, false hazards on frames with nothing within reach);
- a RealSense ``.bag`` (pyrealsense2 playback, sensors on frame queues): depth is aligned to colour
  here, the service runs on it (no IMU in such a bag: the floor comes from the depth alone);
- ``sim:<scenario>[:seed[:duration_s]]``: the simulator run in-process (no file).

Truth (SimTruth.hazards): ``ahead_m`` is the forward distance to a hazard inside the simulator's
walking corridor, ``in_view`` whether it is seen. A frame's expected hazard is the nearest in-view
one with ``ahead_m`` in [MIN_SCORED_M, MAX_SCORED_M]; it is found when an "ahead" hazard of the
same group (raised / drop) is reported within max(MATCH_ABS_M, MATCH_REL * d) of it. Vehicles
(SimTruth.vehicles, seen with >= VEHICLE_MIN_PX front pixels) are raised hazards too; a frame with
the user inside a drop-off's footprint (range 0: on the road) is never clear floor. The height is
calibrated as the node does it (calibration.OnlineCalibration), unless ``--camera-height`` is given.

Frames whose result says head height is not in view (looking down steeply: ``head_in_view``
False, whatever the status) are counted under ``<status>+head_not_in_view`` in ``statuses`` and
``clear_frames_by_status``, never as a plain "ok": their "no hazard" says nothing about head
height. A raised hazard missed in such a frame is still a miss (recall is unchanged); how many
overhangs were missed where the user had been told head height is not checked is
``missed_with_head_not_in_view``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from pathlib import Path

import numpy as np

from schemas import images
from schemas.keys import split_key
from schemas.messages import Header
from services.obstacles.attitude import AttitudeEstimator
from services.obstacles.calibration import OnlineCalibration
from services.obstacles.config import ObstaclesConfig
from services.obstacles.detector import FrameResult, ObstacleDetector
from services.obstacles.floor import Intrinsics
from services.obstacles.hazards import GROUP
from services.obstacles.overlay import write_overlay
from wayguide.config import config_path, load_section, write_effective
from wayguide.errors import InputError, RecordingError, SchemaError
from wayguide.logs import setup_logging
from wayguide.node import entry_point

log = logging.getLogger(__name__)

MIN_SCORED_M = 0.5
MAX_SCORED_M = 4.0
MATCH_ABS_M = 0.35
MATCH_REL = 0.15
#: Frames whose truth has nothing within this horizontal range count as clear floor.
CLEAR_RANGE_M = 5.0
#: A vehicle of SimTruth.vehicles counts as seen with at least this many pixels in the front
#: camera (a car passing right in front of the kerb fills most of the view: it is a real
#: obstacle, not a false alarm on a "clear" frame).
VEHICLE_MIN_PX = 2000
#: How long playback may take to deliver the frames of a bag before giving up.
BAG_TIMEOUT_S = 10.0
#: Suffix of the status key of a frame whose view does not reach head height (FrameResult.head_in_view).
HEAD_NOT_IN_VIEW_KEY = "+head_not_in_view"


def status_key(result: FrameResult) -> str:
    """The frame's status as counted: with HEAD_NOT_IN_VIEW_KEY where head height is not in view."""
    return result.status + (HEAD_NOT_IN_VIEW_KEY if result.head_in_view is False else "")


# ------------------------------------------------------------------------------------------
# RealSense bag
# ------------------------------------------------------------------------------------------


def align_depth_to_color(depth_m: np.ndarray, d_intr, c_intr, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """Reproject a depth image (depth intrinsics) into the colour camera (nearest wins)."""
    h, w = depth_m.shape
    vs, us = np.nonzero(depth_m > 0)
    z = depth_m[vs, us].astype(np.float64)
    p = np.stack([(us - d_intr.ppx) / d_intr.fx * z, (vs - d_intr.ppy) / d_intr.fy * z, z], axis=1)
    q = p @ rot.T + trans
    ok = q[:, 2] > 0.05
    q = q[ok]
    u = np.rint(q[:, 0] / q[:, 2] * c_intr.fx + c_intr.ppx).astype(int)
    v = np.rint(q[:, 1] / q[:, 2] * c_intr.fy + c_intr.ppy).astype(int)
    inside = (u >= 0) & (u < c_intr.width) & (v >= 0) & (v < c_intr.height)
    u, v, zc = u[inside], v[inside], q[inside, 2]
    out = np.full((c_intr.height, c_intr.width), np.inf)
    np.minimum.at(out, (v, u), zc)
    out[~np.isfinite(out)] = 0.0
    # Colour has the longer focal length here: one depth pixel covers several colour pixels.
    # Close the pinholes with a 3x3 max of the valid neighbours (nearest-surface kept by min above).
    import cv2

    filled = cv2.dilate(out.astype(np.float32), np.ones((3, 3), np.uint8))
    holes = out == 0
    out = out.astype(np.float32)
    out[holes] = filled[holes]
    return out


#: Playback of a one-frame bag sometimes delivers a stream's frame before its sensor started
#: (seen under heavy load): the bag is opened again, up to this many times.
BAG_ATTEMPTS = 3


def read_bag(path: Path):
    """(color_bgr, depth aligned to colour in metres, colour Intrinsics) of the first frames."""
    last: RecordingError | None = None
    for attempt in range(BAG_ATTEMPTS):
        try:
            return _read_bag_once(path)
        except RecordingError as exc:
            last = exc
            log.warning("bag %s, attempt %d of %d: %s", path, attempt + 1, BAG_ATTEMPTS, exc)
    raise last


def _read_bag_once(path: Path):
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        raise InputError(f"reading {path}: pyrealsense2 is not importable ({exc}); install libusb-1.0-0") from None
    import cv2

    ctx = rs.context()
    try:
        dev = ctx.load_device(str(path))
    except RuntimeError as exc:
        raise RecordingError(f"bag {path}: cannot open ({exc})") from None
    playback = dev.as_playback()
    playback.set_real_time(False)
    playback.pause()  # start every sensor before playback runs, or the first frames are lost
    queues = []
    for s in dev.query_sensors():
        profiles = [p for p in s.get_stream_profiles() if p.stream_type() in (rs.stream.depth, rs.stream.color)]
        if not profiles:
            continue
        q = rs.frame_queue(16, keep_frames=True)
        s.open(profiles[0])
        s.start(q)
        queues.append((s, q))
    playback.resume()
    got = {}
    t0 = time.monotonic()
    try:
        while len(got) < 2 and time.monotonic() - t0 < BAG_TIMEOUT_S:
            for _, q in queues:
                f = q.poll_for_frame()
                if f:
                    got.setdefault(f.get_profile().stream_type(), f)
            time.sleep(0.005)
        if rs.stream.depth not in got or rs.stream.color not in got:
            raise RecordingError(f"bag {path}: expected a depth and a colour frame, got {sorted(str(k) for k in got)}")
        d, c = got[rs.stream.depth], got[rs.stream.color]
        d_intr = d.get_profile().as_video_stream_profile().get_intrinsics()
        c_intr = c.get_profile().as_video_stream_profile().get_intrinsics()
        units = d.as_depth_frame().get_units()
        ext = d.get_profile().get_extrinsics_to(c.get_profile())
        depth = np.asanyarray(d.get_data()).astype(np.float32) * np.float32(units)
        color = np.asanyarray(c.get_data())
        if c.get_profile().format() == rs.format.rgb8:
            color = cv2.cvtColor(color, cv2.COLOR_RGB2BGR)
        else:
            color = color.copy()
        rot = np.asarray(ext.rotation, float).reshape(3, 3).T  # librealsense stores column-major
        trans = np.asarray(ext.translation, float)
    finally:
        for s, _ in queues:
            s.stop()
            s.close()
    aligned = align_depth_to_color(depth, d_intr, c_intr, rot, trans)
    intr = Intrinsics(c_intr.width, c_intr.height, c_intr.fx, c_intr.fy, c_intr.ppx, c_intr.ppy)
    return color, aligned, intr


# ------------------------------------------------------------------------------------------
# Scoring
# ------------------------------------------------------------------------------------------


def vehicle_truth(vehicles: list[dict], camera_xy: tuple[float, float] | None, heading_deg: float | None) -> list[dict]:
    """SimTruth.vehicles as raised hazards: nearest point of the vehicle's footprint (horizontal),
    "ahead" when the footprint crosses the walking line. Vehicles run along x (the road)."""
    if camera_xy is None or heading_deg is None:
        return []
    out = []
    c, s_ = math.cos(math.radians(heading_deg)), math.sin(math.radians(heading_deg))
    for v in vehicles:
        px = (v.get("visible_px") or {}).get("front") or 0
        x, y = v["position_m"][0] - camera_xy[0], v["position_m"][1] - camera_xy[1]
        f, l = x * c + y * s_, -x * s_ + y * c  # forward, left of the walker
        # Axis-aligned footprint (length along x, width along y), in the walker's frame for the
        # usual headings along y: the nearest point of the rectangle.
        dx = max(0.0, abs(x) - v["length_m"] / 2)
        dy = max(0.0, abs(y) - v["width_m"] / 2)
        rng = math.hypot(dx, dy)
        ahead = math.hypot(dx, dy) if f > 0 and abs(l) <= v["length_m"] / 2 + 0.45 else None
        out.append({"id": v["id"], "kind": "obstacle", "subtype": "vehicle", "range_m": rng, "ahead_m": ahead,
                    "in_view": px >= VEHICLE_MIN_PX})
    return out


class Scorer:
    """Per-frame scoring against SimTruth.

    Precision is split: reports in the *ahead* sector (what the user walks into) and in the side
    sectors, where things the truth does not list (the posts of an overhang, side walls, kerbs of
    a side street) are real but unscored; a side report is counted true only when a listed hazard
    is at its distance. ``false_hazard_frames_pct``: frames with no listed hazard within
    CLEAR_RANGE_M that report one *ahead*; ``false_any_sector_frames_pct`` counts every sector.
    """

    def __init__(self) -> None:
        self.per: dict[str, dict] = {}
        self.clear_frames = 0
        self.clear_false_ahead = 0
        self.clear_false_any = 0
        self.rep = {"ahead": [0, 0], "side": [0, 0]}  # [reports, true]
        self.reports_by_kind: dict[str, int] = {}
        self.err_at_2m: list[float] = []
        self.frames = 0
        self.false_examples: list[dict] = []
        self.false_by_kind: dict[str, int] = {}
        self.missed_examples: list[dict] = []
        self.clear_by_status: dict[str, int] = {}

    def _rec(self, kind: str) -> dict:
        return self.per.setdefault(kind, {"expected": 0, "found": 0, "errors": [], "edge_in_view": 0,
                                          "found_edge_in_view": 0, "missed_head_not_in_view": 0})

    def add(self, result: FrameResult, truth: list[dict], seq: int | None = None,
            vehicles: list[dict] | None = None, camera_xy: tuple[float, float] | None = None,
            heading_deg: float | None = None, bottom_view_m: float | None = None) -> None:
        """``bottom_view_m``: where the lowest image row meets the ground (true pose): a drop-off
        edge nearer than that is below the view (its lower side may be seen, its edge is not)."""
        self.frames += 1
        truth = list(truth) + vehicle_truth(vehicles or [], camera_xy, heading_deg)
        visible = [t for t in truth if t.get("in_view")]
        # range 0 = the user is inside the hazard's footprint (on the road below a kerb): the way
        # out is a step up wherever the user looks, so such a frame is never clear floor.
        near = [t for t in truth if t.get("range_m") is not None and (
            (t.get("in_view") and t["range_m"] <= CLEAR_RANGE_M) or t["range_m"] == 0.0)]
        reported = list(result.hazards)
        ahead = [h for h in reported if h.sector == "ahead"]
        if not near:
            self.clear_frames += 1
            self.clear_false_ahead += int(bool(ahead))
            self.clear_false_any += int(bool(reported))
            key = status_key(result)
            self.clear_by_status[key] = self.clear_by_status.get(key, 0) + 1
            for h in ahead:
                self.false_by_kind[h.kind] = self.false_by_kind.get(h.kind, 0) + 1
            if ahead and len(self.false_examples) < 10:
                self.false_examples.append({"seq": seq, "status": status_key(result),
                                            "reported": [(h.sector, h.kind, h.distance_m) for h in reported]})
        for grp in ("raised", "drop"):
            cands = [t for t in visible if GROUP.get(t["kind"], "raised") == grp and t.get("ahead_m") is not None
                     and MIN_SCORED_M <= t["ahead_m"] <= MAX_SCORED_M]
            if not cands:
                continue
            t = min(cands, key=lambda x: x["ahead_m"])
            rec = self._rec(t.get("subtype") or t["kind"])
            rec["expected"] += 1
            d = t["ahead_m"]
            m = [h for h in ahead if GROUP[h.kind] == grp and abs(h.distance_m - d) <= max(MATCH_ABS_M, MATCH_REL * d)]
            edge_seen = grp == "drop" and bottom_view_m is not None and d >= bottom_view_m
            rec["edge_in_view"] += int(edge_seen)
            rec["found_edge_in_view"] += int(edge_seen and bool(m))
            if m:
                rec["found"] += 1
                rec["errors"].append(m[0].distance_m - d)
                if 1.5 <= d <= 2.5:
                    self.err_at_2m.append(abs(m[0].distance_m - d))
                continue
            # Missed; an overhang missed with head height out of view is one the user was told is
            # not checked (a box or a pole at the feet is not excused by it)
            rec["missed_head_not_in_view"] += int(t["kind"] == "overhang" and result.head_in_view is False)
            if len(self.missed_examples) < 40:
                self.missed_examples.append({"seq": seq, "kind": t.get("subtype") or t["kind"], "ahead_m": round(d, 3),
                                             "status": status_key(result),
                                             "reported": [(h.sector, h.kind, h.distance_m) for h in reported]})
        for h in reported:
            self.reports_by_kind[h.kind] = self.reports_by_kind.get(h.kind, 0) + 1
            tol = max(0.5, 0.2 * h.distance_m)
            ok = any(GROUP.get(t["kind"], "raised") == GROUP[h.kind] and (
                abs(h.distance_m - (t["range_m"] if t.get("range_m") is not None else 1e9)) <= tol
                or (h.sector == "ahead" and t.get("ahead_m") is not None and abs(h.distance_m - t["ahead_m"]) <= tol))
                for t in visible)
            r = self.rep["ahead" if h.sector == "ahead" else "side"]
            r[0] += 1
            r[1] += int(ok)

    def summary(self) -> dict:
        out: dict = {"recall": {}, "distance_error_median_m": {}, "frames_expected": {}}
        for kind, rec in self.per.items():
            out["recall"][kind] = round(100.0 * rec["found"] / rec["expected"], 2) if rec["expected"] else None
            out["distance_error_median_m"][kind] = (round(float(np.median(np.abs(rec["errors"]))), 4)
                                                    if rec["errors"] else None)
            out["frames_expected"][kind] = rec["expected"]
            if rec["missed_head_not_in_view"]:
                out.setdefault("missed_with_head_not_in_view", {})[kind] = rec["missed_head_not_in_view"]
            if rec["edge_in_view"]:
                out.setdefault("recall_edge_in_view", {})[kind] = round(
                    100.0 * rec["found_edge_in_view"] / rec["edge_in_view"], 2)
                out.setdefault("frames_edge_in_view", {})[kind] = rec["edge_in_view"]
        pct = lambda a, b: round(100.0 * a / b, 2) if b else None  # noqa: E731
        out["precision"] = {"ahead": pct(self.rep["ahead"][1], self.rep["ahead"][0]),
                            "side_sectors": pct(self.rep["side"][1], self.rep["side"][0])}
        out["reports"] = {"ahead": self.rep["ahead"][0], "side_sectors": self.rep["side"][0]}
        out["reports_by_kind"] = self.reports_by_kind
        out["clear_frames"] = self.clear_frames
        out["false_hazard_frames_pct"] = pct(self.clear_false_ahead, self.clear_frames)
        out["false_any_sector_frames_pct"] = pct(self.clear_false_any, self.clear_frames)
        out["false_examples"] = self.false_examples
        out["missed_examples"] = self.missed_examples
        out["false_ahead_reports_by_kind"] = self.false_by_kind
        out["clear_frames_by_status"] = self.clear_by_status
        out["distance_error_m_at_2m"] = round(float(np.mean(self.err_at_2m)), 4) if self.err_at_2m else None
        out["frames_scored"] = self.frames
        return out


# ------------------------------------------------------------------------------------------
# Running over inputs
# ------------------------------------------------------------------------------------------


class Runner:
    """Feeds frames to the detector as the node does (IMU filter, stamps, and the same online
    calibration: adopted from floor fits while walking, refreshed, replaced when the floor
    disagrees), collects results. ``camera_height_m`` given = a fixed height, as the node's
    ``--camera-height``; else a stored per-user height (``stored_height_m``) or none."""

    def __init__(self, cfg: ObstaclesConfig, camera_height_m: float | None = None, calibrated: bool = False,
                 stored_height_m: float | None = None) -> None:
        self.cfg = cfg
        self.fixed = camera_height_m is not None and calibrated
        start = camera_height_m if camera_height_m is not None else stored_height_m
        self.camera_height_m = start
        self.calibrated = calibrated or stored_height_m is not None
        self.online = OnlineCalibration(start if self.calibrated else None, cfg.default_camera_height_m(),
                                        cfg.refresh_calibration)
        self.calibration_events: list[dict] = []
        self.att = AttitudeEstimator(cfg.attitude_time_constant_s, cfg.imu_stale_s)
        self.det: ObstacleDetector | None = None
        self.times_ms: list[float] = []
        self.statuses: dict[str, int] = {}
        self.last: tuple[FrameResult, np.ndarray | None] | None = None
        self.best: tuple[int, FrameResult, np.ndarray | None] | None = None

    def intrinsics(self, intr: Intrinsics) -> None:
        if self.det is None or self.det.intr != intr:
            self.det = ObstacleDetector(self.cfg, intr, self.camera_height_m, self.calibrated)

    def frame(self, depth_m: np.ndarray, stamp_ns: int, color: np.ndarray | None) -> FrameResult:
        if self.det is None:
            raise InputError("obstacles eval: a depth frame came before any camera info")
        t0 = time.perf_counter()
        res = self.det.process(depth_m, stamp_ns, self.att.at(stamp_ns) if self.att.up is not None else None)
        self.times_ms.append((time.perf_counter() - t0) * 1e3)
        if not self.fixed:
            ev = self.online.update(res, stamp_ns * 1e-9)
            if ev is not None:
                self.det.set_height(self.online.height_m, self.online.calibrated)
                if ev.kind != "refreshed":
                    self.calibration_events.append({"frame": len(self.times_ms), "kind": ev.kind,
                                                    "height_m": round(ev.height_m, 4), "message": ev.message})
        key = status_key(res)
        self.statuses[key] = self.statuses.get(key, 0) + 1
        self.last = (res, color)
        score = len(res.hazards) * 10 + int(res.floor_visible)
        if color is not None and (self.best is None or score > self.best[0]):
            self.best = (score, res, color)
        return res


def _run_mcap(path: Path, runner: Runner, scorer: Scorer) -> None:
    from schemas.keys import decode_for_key
    from services.capture.recording import read_recording

    pending: dict[int, FrameResult] = {}
    truths: dict[int, list] = {}
    color = None
    held = None  # a depth frame waits until its frame's info and IMU (recorded after it) are in
    bad = 0

    def process(msg, col) -> None:
        if runner.det is None:
            log.warning("depth frame %d before any camera info: skipped", msg.header.seq)
            return
        pending[msg.header.seq] = runner.frame(images.depth_m(msg), msg.header.stamp_ns, col)

    for rec in read_recording(path):
        try:
            _, suffix = split_key(rec.key)
        except SchemaError:
            continue
        if suffix not in ("camera/front/info", "camera/front/imu", "camera/front/depth", "camera/front/color",
                          "sim/truth"):
            continue
        try:
            msg = decode_for_key(rec.key, rec.payload)
        except SchemaError as exc:
            bad += 1
            log.error("skipping a malformed %s message: %s", suffix, exc)
            continue
        if suffix == "camera/front/info":
            runner.intrinsics(Intrinsics.coerce(msg))
            runner.att.rotation = np.asarray(msg.imu_to_camera_rotation, float).reshape(3, 3)
        elif suffix == "camera/front/imu":
            runner.att.update(msg.stamps_ns, msg.accel_mps2, msg.gyro_radps)
        elif suffix == "camera/front/color":
            color = images.color_array(msg)
        elif suffix == "camera/front/depth":
            if held is not None:
                process(*held)
            held = (msg, color)
        elif suffix == "sim/truth":
            truths[msg.header.seq] = msg
        for seq in [s for s in pending if s in truths]:
            _score(scorer, pending.pop(seq), truths.pop(seq), seq, runner.det.intr if runner.det else None)
    if held is not None:
        process(*held)
        for seq in [s for s in pending if s in truths]:
            _score(scorer, pending.pop(seq), truths.pop(seq), seq, runner.det.intr if runner.det else None)
    if bad:
        log.warning("%d malformed messages skipped", bad)


def heading_from_orientation(q_xyzw) -> float | None:
    """Walking heading (deg, CCW from +x) from the camera orientation: its optical axis on the floor."""
    if not q_xyzw or len(q_xyzw) != 4:
        return None
    x, y, z, w = q_xyzw
    zx, zy = 2 * (x * z + y * w), 2 * (y * z - x * w)  # third column of R (camera z in the world)
    # Looking straight down the optical axis has no heading: use the image-up direction (-y).
    if math.hypot(zx, zy) < 0.2:
        zx, zy = -2 * (x * y - z * w), -(1 - 2 * (x * x + z * z))
    return math.degrees(math.atan2(zy, zx))


def bottom_view_ground_m(q_xyzw, camera_z_m: float, intr: Intrinsics | None) -> float | None:
    """Horizontal distance at which the lowest image row (centre column) meets the ground z = 0."""
    if intr is None or not q_xyzw or len(q_xyzw) != 4 or camera_z_m <= 0:
        return None
    x, y, z, w = q_xyzw
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    d = R @ np.array([0.0, (intr.height - 1 - intr.cy_px) / intr.fy_px, 1.0])
    if d[2] >= -1e-6:
        return None
    t = camera_z_m / -d[2]
    return float(t * math.hypot(d[0], d[1]))


def _score(scorer: Scorer, res: FrameResult, truth, seq: int, intr: Intrinsics | None = None) -> None:
    pos = list(getattr(truth, "position_m", None) or [])
    q = getattr(truth, "orientation_xyzw", None)
    scorer.add(res, truth.hazards, seq, getattr(truth, "vehicles", None) or [],
               (pos[0], pos[1]) if len(pos) >= 2 else None, heading_from_orientation(q),
               bottom_view_ground_m(q, pos[2], intr) if len(pos) >= 3 else None)


class LabelTruth:
    """What the simulator's label image says is really there, per sector (precision, clear frames).

    SimTruth lists the course's hazards but not everything that stands in the way (side walls of
    an indoor course, the posts of an overhang, facades): a report of those is not false. From the
    label image and the true depth: "raised" = any non-floor primitive below head height, "drop"
    = floor surface more than DROP_MIN_M below the ground the user stands on; per sector the
    nearest horizontal distance (the service's sector definition).
    """

    DROP_MIN_M = 0.05
    STEP_PX = 4

    def __init__(self, sim, cfg: ObstaclesConfig) -> None:
        self.cfg = cfg
        self.tags = np.array(["none"] + [p.tag for p in sim.world.prims])
        k = sim.true_intrinsics["front"]
        self.k = k
        v, u = np.mgrid[0:k.height:self.STEP_PX, 0:k.width:self.STEP_PX]
        self.u, self.v = u.ravel(), v.ravel()
        self.frames = 0
        self.clear_ahead = 0
        self.false_ahead = 0
        self.rep = {"ahead": [0, 0], "side": [0, 0]}
        self.false_examples: list[dict] = []

    def truth(self, fr) -> dict[str, dict[str, float]]:
        from services.obstacles.hazards import _sector_of

        t = fr.truth
        x, y, z, w = t["orientation_xyzw"]
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        cam = np.asarray(t["position_m"], float)
        ground = cam[2] - t["camera_height_m"]
        d = fr.depth_true_m[self.v, self.u].astype(np.float64)
        lab = fr.labels[self.v, self.u]
        ok = d > 0
        k = self.k
        pc = np.stack([(self.u[ok] - k.cx_px) / k.fx_px * d[ok], (self.v[ok] - k.cy_px) / k.fy_px * d[ok], d[ok]], 1)
        pw = pc @ R.T + cam
        tags = self.tags[lab[ok]]
        up_c = R.T @ np.array([0.0, 0.0, 1.0])
        from services.obstacles.classify import floor_axes

        fwd_c, right_c = floor_axes(up_c)
        fwd, right = (R @ fwd_c)[:2], (R @ right_c)[:2]
        fwd, right = fwd / np.linalg.norm(fwd), right / np.linalg.norm(right)
        rel = pw[:, :2] - cam[:2]
        f, l = rel @ fwd, rel @ right
        hz = np.hypot(f, l)
        hgt = pw[:, 2] - ground
        head = self.cfg.user_height_m + self.cfg.head_margin_m
        ground_like = np.isin(tags, ("floor", "stairs"))
        # Raised: anything standing below head height, and ground higher than the user's own
        # (the far kerb seen from the road: a step up is a real obstacle).
        raised = ((~np.isin(tags, ("floor", "ceiling", "sky")) | (ground_like & (hgt > self.DROP_MIN_M * 2)))
                  & (hgt < head) & (f > 0))
        drop = ground_like & (hgt < -self.DROP_MIN_M) & (f > 0)
        out: dict[str, dict[str, float]] = {"raised": {}, "drop": {}}
        for sector, m in _sector_of(l, self.cfg).items():
            for name, sel in (("raised", raised), ("drop", drop)):
                mm = m & sel
                if mm.sum() >= 3:
                    out[name][sector] = float(np.percentile(hz[mm], 1))
        return out

    def add(self, result: FrameResult, fr) -> None:
        tr = self.truth(fr)
        self.frames += 1
        reach = self.cfg.max_hazard_distance_m
        ahead_busy = any(tr[g].get("ahead", 1e9) <= reach + 0.5 for g in ("raised", "drop"))
        ahead_rep = [h for h in result.hazards if h.sector == "ahead"]
        if not ahead_busy:
            self.clear_ahead += 1
            self.false_ahead += int(bool(ahead_rep))
        for h in result.hazards:
            grp = GROUP[h.kind]
            ok = False
            if grp == "raised":
                dt = tr["raised"].get(h.sector)
                ok = dt is not None and abs(h.distance_m - dt) <= max(MATCH_ABS_M, MATCH_REL * dt)
            elif grp == "drop":
                dt = tr["drop"].get(h.sector)  # the nearest lower point lies beyond the edge
                ok = dt is not None and h.distance_m <= dt + MATCH_ABS_M
            else:  # unknown: true when something is really there (or nothing could be seen; head
                # height out of view is no excuse: status stays "ok" then, the floor was seen)
                ok = result.status != "ok" or h.sector in tr["raised"] or h.sector in tr["drop"]
            r = self.rep["ahead" if h.sector == "ahead" else "side"]
            r[0] += 1
            r[1] += int(ok)
            if not ok and h.sector == "ahead" and len(self.false_examples) < 20:
                self.false_examples.append({"seq": fr.seq, "status": status_key(result),
                                            "report": (h.sector, h.kind, h.distance_m, h.height_m),
                                            "truth": {g: {k: round(v, 2) for k, v in d.items()} for g, d in tr.items()}})

    def summary(self) -> dict:
        pct = lambda a, b: round(100.0 * a / b, 2) if b else None  # noqa: E731
        return {"label_truth": {
            "false_ahead_examples": self.false_examples,
            "precision_ahead_pct": pct(self.rep["ahead"][1], self.rep["ahead"][0]),
            "precision_side_pct": pct(self.rep["side"][1], self.rep["side"][0]),
            "reports_ahead": self.rep["ahead"][0], "reports_side": self.rep["side"][0],
            "clear_ahead_frames": self.clear_ahead,
            "false_hazard_frames_pct": pct(self.false_ahead, self.clear_ahead),
        }}


def _run_sim(spec: str, runner: Runner, scorer: Scorer) -> dict:
    from services.capture.sim import Simulator

    parts = spec.split(":")
    scenario = parts[1] if len(parts) > 1 and parts[1] else "hazards"
    seed = int(parts[2]) if len(parts) > 2 else 0
    duration = float(parts[3]) if len(parts) > 3 else 20.0
    sim = Simulator(scenario, seed, duration)
    k = sim.intrinsics["front"]
    runner.intrinsics(Intrinsics(k.width, k.height, k.fx_px, k.fy_px, k.cx_px, k.cy_px))
    labels = LabelTruth(sim, runner.cfg)
    for fr in sim.frames(keep_labels=True):
        if fr.imu:
            runner.att.update([s[0] for s in fr.imu], [s[1] for s in fr.imu], [s[2] for s in fr.imu])
        res = runner.frame(fr.depth_mm.astype(np.float32) * np.float32(sim.depth_units_m), fr.stamp_ns, fr.color_bgr)
        t = fr.truth
        pos = t.get("position_m") or [0.0, 0.0]
        q = t.get("orientation_xyzw")
        scorer.add(res, t.get("hazards", []), fr.seq, t.get("vehicles") or [], (pos[0], pos[1]),
                   heading_from_orientation(q), bottom_view_ground_m(q, pos[2], runner.det.intr) if len(pos) >= 3 else None)
        labels.add(res, fr)
    return labels.summary()


def evaluate(source: str, cfg: ObstaclesConfig, camera_height_m: float | None = None,
             stored_height_m: float | None = None) -> tuple[dict, Runner]:
    scorer = Scorer()
    calibrated = camera_height_m is not None
    runner = Runner(cfg, camera_height_m, calibrated, stored_height_m)
    extra: dict = {}
    if source.startswith("sim:"):
        extra = _run_sim(source, runner, scorer)
    else:
        path = Path(source)
        if not path.is_file():
            raise InputError(f"obstacles eval: expected a recording file (.mcap, .bag) or sim:<scenario>, got {source!r}")
        if path.suffix == ".bag":
            color, depth, intr = read_bag(path)
            runner.intrinsics(intr)
            runner.frame(depth, 0, color)
        else:
            _run_mcap(path, runner, scorer)
    if not runner.times_ms:
        raise InputError(f"obstacles eval: {source} holds no front depth frames")
    t = np.array(runner.times_ms)
    out = scorer.summary()
    out.update(extra)
    out.update({
        "source": source,
        "frames": len(t),
        "ms_per_frame_median": round(float(np.median(t)), 3),
        "ms_per_frame_p99": round(float(np.percentile(t, 99)), 3),
        "statuses": runner.statuses,
        "calibration": {"fixed_height_m": camera_height_m, "final_height_m": round(runner.det.camera_height_m, 4),
                        "calibrated": runner.det.calibrated, "events": runner.calibration_events},
    })
    if runner.last is not None:
        res = runner.last[0]
        out["last_frame"] = {
            "status": res.status, "floor_visible": res.floor_visible, "detail": res.detail,
            "clear_ahead_m": res.clear_ahead_m, "head_in_view": res.head_in_view,
            "hazards": [h.to_dict() for h in res.hazards],
            "candidates": [{"sector": c.sector, "kind": c.kind, "distance_m": round(c.distance_m, 3),
                            "bearing_deg": round(c.bearing_deg, 1), "height_m": round(c.height_m, 3), "cells": c.cells}
                           for c in res.candidates],
            "floor": None if res.plane is None else {"height_m": round(res.plane.height_m, 3),
                                                     "pitch_roll_deg": [round(a, 2) for a in res.plane.angles_deg()],
                                                     "source": res.plane.source},
        }
    return out, runner


def overlay_bag(bag: str | Path, out_png: str | Path, cfg: ObstaclesConfig | None = None) -> dict:
    """Run the service on a RealSense bag's frame and draw the result over its colour frame.

    Returns the frame's result summary (status, floor, hazards or, for a single frame, the
    untracked candidates). Used by ``wayguide demo``.
    """
    cfg = cfg or ObstaclesConfig()
    color, depth, intr = read_bag(Path(bag))
    runner = Runner(cfg)
    runner.intrinsics(intr)
    res = runner.frame(depth, 0, color)
    write_overlay(color, res, out_png)
    return {"status": res.status, "floor_visible": res.floor_visible, "detail": res.detail,
            "hazards": [h.to_dict() for h in res.hazards],
            "candidates": [(c.sector, c.kind, round(c.distance_m, 3)) for c in res.candidates]}


@entry_point
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="wayguide eval obstacles", description="evaluate the obstacles service offline")
    ap.add_argument("recording", help="MCAP recording, RealSense .bag, or sim:<scenario>[:seed[:duration_s]]")
    ap.add_argument("--json", help="write the results here (JSON)")
    ap.add_argument("--overlay-out", help="write a PNG of floor and hazards over the colour frame")
    ap.add_argument("--camera-height", type=float, help="known camera height (m); else estimated from the depth")
    ap.add_argument("--user", help="start from this user's stored calibration (read, never written), as the node")
    ap.add_argument("--calibration-dir", help="where per-user calibrations live")
    ap.add_argument("--config", help="wayguide TOML config file")
    args = ap.parse_args(argv)
    setup_logging()
    overrides = {"user": args.user, "calibration_dir": args.calibration_dir}
    cfg = load_section(ObstaclesConfig, "obstacles", config_path(args.config), overrides)
    stored = None
    if args.user:
        from services.obstacles.calibration import HeightStore

        got = HeightStore(cfg.calibration_dir or None).load(cfg.user)
        stored = got.camera_height_m if got else None
    out, runner = evaluate(args.recording, cfg, args.camera_height, stored)
    if args.overlay_out:
        pick = runner.best[1:] if runner.best is not None else runner.last
        if pick is None or pick[1] is None:
            raise InputError("obstacles eval --overlay-out: the input has no colour frame")
        write_overlay(pick[1], pick[0], args.overlay_out)
        out["overlay"] = str(args.overlay_out)
    text = json.dumps(out, indent=2, default=_plain)
    if args.json:
        p = Path(args.json)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text + "\n")
        write_effective(p.with_name(p.stem + ".config.json"), {"obstacles": cfg})
    print(text)
    return 0


def _plain(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, Header):
        return o.to_dict()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
