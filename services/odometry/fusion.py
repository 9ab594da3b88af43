"""The automatic choice (paper V-VII, conclusion) and the pose/distance/heading bookkeeping.

Per frame, ``auto``:

1. the IMU gives the rotation since the last frame (gyro) and gravity (roll/pitch);
2. method 2 (tracked features, PnP) runs on every frame; it is used when its confidence (inlier
   count and share) clears ``flow_min_confidence``: it is the only full 6-DoF estimate; with
   ``gyro_gate`` (on) a step that turns off the gyro is a body moving past, not the walk (flow.py);
3. otherwise method 1 (X-shape) when a smooth static wall is in range, with the gyro's rotation;
4. otherwise method 3 (whole-frame fit), run only then (it costs more), with the gyro's roll;
5. otherwise nothing is trusted: the rotation still comes from the gyro, the position moves on at
   the recent measured velocity while the IMU says the wearer walks (at most
   ``DEAD_RECKON_MAX_S``), else holds, and the pose is published with ``valid = false`` and the
   reason (dark, blank wall too close, everything moving...).

With ``[odometry].gyro_fusion`` (off by default: measured no better, see the README),
``gyrofusion.GyroBiasFusion`` learns the gyro's bias while walking from the visual rotation (a
small Kalman filter); a flow step whose rotation disagrees with the bias-corrected gyro beyond its
innovation gate takes the gyro's rotation instead (the reason says so), and the X-shape / fit /
hold-still steps turn with the bias-corrected gyro.

The world is kept level (:class:`GravityAligner`): the mean specific force minus the mean
acceleration of the visual trajectory is gravity, and the attitude is turned toward it a little
every frame, so drift of the visual rotation cannot tilt the world (and send the walk uphill). While the IMU says the wearer stands still and the visual
step is tiny, the step is zero. The walked distance grows in horizontal chords of
``distance_anchor_m``, so jitter while standing does not add up.
"""

from __future__ import annotations

import logging
import time
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from services.odometry import pose as se3
from services.odometry.config import OdometryConfig
from services.odometry.fit import FrameFit, pitch_yaw_from_rotation, roll_from_rotation
from services.odometry.flow import PIXEL_SIGMA_PX, FlowOdometry, depth_sigma_m, to_gray
from services.odometry.gyrofusion import GyroBiasFusion, visual_rotation_sigma_rad
from services.odometry.imu import AttitudeFilter, GravityAligner, StandingDetector
from services.odometry.inputs import Intrinsics
from services.odometry.walls import WallHeading, vertical_plane_directions, yaw_about_vertical
from services.odometry.xshape import XShapeOdometry

log = logging.getLogger(__name__)

#: Below this the visual step counts as "not moving" when the IMU also says still (m per frame):
#: 3 mm (9 cm/s) is about twice the per-frame translation noise of flow (RMS 1.5-2.8 mm on the
#: simulated walks, less when still). It must stay below what a walker covers while the IMU
#: still says "standing": the accelerometer's window lags the first steps, when the walker
#: already moves 5-12 mm per frame. At 1 cm those steps were lost: -1.2 % distance on the
#: stop-and-go walk (tuning seed 100), -0.003 % at 3 mm.
STILL_STEP_M = 0.003
#: Image mean below this (grey levels) is darkness: no visual method is trusted.
DARK_MEAN_GRAY = 12.0
#: Share of pixels with depth under which the frame is "blank / too close" for every method.
MIN_DEPTH_SHARE = 0.05
#: After the flow saw a moving body hold its tracks (flow.py, gyro_gate), the whole-frame fit is not
#: trusted for this long: a body passing close by stays in view ~1 s (the slow corridor walk, seed
#: 101 at 0.3 m/s: 0.3 s of flow refused, then the fit took the body for the walk for 0.7 s).
MOVING_BODY_HOLD_S = 1.0
#: A weak flow step (too few points to be confident) still counts as valid above this confidence.
WEAK_FLOW_MIN_CONFIDENCE = 0.1
#: The gyro's rotation of a step judges the flow's (gyro_gate) only when its samples span the
#: frame interval to within this at both ends: at 200 Hz the last sample before a frame is up to
#: 5 ms older, plus 1 ms of stamp jitter; a 30 deg/s head turn in 8 ms is 0.24 deg, under the
#: gate's 0.3 deg. A batch that arrived late (its samples then come with the next frame) would
#: otherwise make good steps look like a body moving past (the replay tests walked short).
GYRO_SPAN_SLACK_NS = 8_000_000
#: A step nothing could measure (a body filling the view, darkness, a rejected step) while the
#: IMU says the wearer walks: the position goes on at the velocity of the last measured steps (a
#: walker does not stop dead within a frame) for at most this long after the last measured step,
#: then holds. 1 s is how long a body passing close by stays in view (MOVING_BODY_HOLD_S); a
#: walker who does stop in that second is over-counted by less than a stride.
DEAD_RECKON_MAX_S = 1.0
#: ... the velocity of the measured positions over the last half second: one step of a walk at
#: ~2 steps/s, so the head's surge within a step averages out; at least this much of it.
RECENT_VELOCITY_S = 0.5
RECENT_VELOCITY_MIN_S = 0.2


@dataclass
class Estimate:
    stamp_ns: int
    T_w_c: np.ndarray
    distance_m: float
    heading_deg: float
    method: str
    reason: str
    confidence: float
    valid: bool
    step_m: float
    speed_mps: float | None
    ms: float
    mask: np.ndarray | None = None


class DistanceMeter:
    """Walked distance: horizontal chords between anchors at least ``anchor_m`` apart (world y is down)."""

    def __init__(self, anchor_m: float):
        self.anchor_m = anchor_m
        self.anchor: np.ndarray | None = None
        self.total_m = 0.0

    def update(self, position_m: np.ndarray) -> float:
        p = np.asarray(position_m, float)[[0, 2]]
        if self.anchor is None:
            self.anchor = p
            return 0.0
        d = float(np.linalg.norm(p - self.anchor))
        if d >= self.anchor_m:
            self.total_m += d
            self.anchor = p
            d = 0.0
        return self.total_m + d


@dataclass
class Odometer:
    intr: Intrinsics
    cfg: OdometryConfig = field(default_factory=OdometryConfig)
    method: str = ""

    def __post_init__(self) -> None:
        self.method = self.method or self.cfg.method
        self.flow = FlowOdometry(self.intr, self.cfg, "paper" if self.method == "paper-flow" else "pnp")
        self.fit = FrameFit(self.intr, self.cfg)
        self.xshape = XShapeOdometry(self.intr, self.cfg)
        self.attitude = AttitudeFilter()
        self.standing = StandingDetector(self.cfg.still_window_s)
        self.is_standing = False
        self.gyrofusion = GyroBiasFusion()
        self.last_flow_inliers = 0
        self.gyro_checked = Counter()  # visual rotations that passed / failed the gyro check
        self.gravity = GravityAligner(self.cfg.gravity_window_s, self.cfg.gravity_correct_s)
        self.walls = WallHeading()
        self.T_w_c: np.ndarray | None = None
        self.meter = DistanceMeter(self.cfg.distance_anchor_m)
        self.chosen: Counter = Counter()
        self.prev_stamp_ns: int | None = None
        self.still_since_ns: int | None = None
        self.speed_hist: deque = deque(maxlen=10)
        self.moving_body_ns: int | None = None  # when the flow last saw a moving body hold its tracks
        self.gyro_last_ns: int | None = None  # the newest gyro sample integrated so far
        self._gyro_spans = False  # this step's gyro batch spans its frame interval
        self.gyro_gaps = 0  # steps whose gyro samples did not span the frame interval
        self.measured: deque = deque()  # (stamp_ns, world position) of the recent measured steps
        self.dead_reckoned = 0  # steps moved at the recent velocity (nothing measured them)
        self.frames = 0
        self.invalid = 0

    # -----------------------------------------------------------------------------------------
    def process(self, color_bgr: np.ndarray, depth_m: np.ndarray, stamp_ns: int, imu=(), want_mask: bool = False) -> Estimate:
        t0 = time.perf_counter()
        cfg = self.cfg
        imu = list(imu)
        R_gyro: np.ndarray | None = None
        gyro_ns = [int(s[0]) for s in imu if s[2] is not None]
        has_gyro = bool(gyro_ns)
        spans = self._gyro_spans_step(gyro_ns, stamp_ns)
        if gyro_ns:
            self.gyro_last_ns = max(gyro_ns) if self.gyro_last_ns is None else max(self.gyro_last_ns, max(gyro_ns))
        if imu:
            R_batch = self.attitude.update(imu)
            self.is_standing = self.standing.update(imu)
            R_gyro = R_batch if has_gyro else None
        att = self.attitude.state()
        gray = to_gray(color_bgr)
        first = self.T_w_c is None
        if first:
            R0 = att.R_w_c if att is not None else np.eye(3)
            self.T_w_c = se3.make(R0, np.zeros(3))
        dt_s = 1.0 / 30 if self.prev_stamp_ns is None else max((stamp_ns - self.prev_stamp_ns) * 1e-9, 1e-3)

        if not first and has_gyro and not spans:
            self.gyro_gaps += 1
        self._gyro_spans = spans
        step, method, reason, conf, ok, mask = self._choose(gray, depth_m, stamp_ns, R_gyro, att, first, want_mask)
        R_untrusted = None
        if step is not None and not ok and not first:
            # a step its own method does not trust (a weak flow step, too few points): on a slow
            # walk overtaken by a person its few points are on the person, and it moved the walker
            # 3 cm backwards per frame. Like every invalid step it moves on at the recent velocity
            # (or holds), turning with the gyro; its rotation only where there is no gyro
            R_untrusted = step[:3, :3]
            step = None
            reason += "; its motion not used"
        R_gyro_corr = None
        if R_gyro is not None and cfg.gyro_fusion and not first:
            # the gyro with the bias learnt from the visual rotation (gyrofusion.py); a flow step's
            # rotation is checked against it (replaced by it when off), the other methods' is the gyro's
            self.gyrofusion.predict(dt_s)
            R_gyro_corr = self.gyrofusion.corrected(R_gyro, self.attitude.bias, dt_s)
            if step is not None and method == "flow" and ok:
                sigma = visual_rotation_sigma_rad(self.last_flow_inliers, self.intr.fx_px, PIXEL_SIGMA_PX)
                R_use, passed = self.gyrofusion.fuse(R_gyro_corr, step[:3, :3], sigma, dt_s)
                self.gyro_checked["passed" if passed else "failed"] += 1
                if not passed:
                    step = se3.make(R_use, step[:3, 3])
                    reason += "; rotation off the gyro's: the gyro's used"
            elif step is not None:
                step = se3.make(R_gyro_corr, step[:3, 3])
        if step is not None and not first:
            # paper V-D / VI-C: a body-speed gate on the fused step. A step faster than a walker
            # can move (a dynamic body that fooled the method, a bad match after dropped frames)
            # is rejected: the gyro keeps the rotation, the position goes on at the recent
            # velocity (or holds: _recent_velocity), the message says so.
            speed_mps = float(np.linalg.norm(step[:3, 3])) / dt_s
            if speed_mps > cfg.max_walk_speed_mps:
                reason = f"step rejected: implausible speed {speed_mps:.1f} m/s ({method}: {reason})"
                step, ok, conf = None, False, 0.0
        # standing still: zero-velocity when the IMU is still and the visual step is tiny
        if self.is_standing and step is not None and np.linalg.norm(step[:3, 3]) < STILL_STEP_M:
            step = step.copy()
            step[:3, 3] = 0.0
        v_w = None
        if step is None:
            R_hold = next((R for R in (R_gyro_corr, R_gyro, R_untrusted) if R is not None), np.eye(3))
            step = se3.make(R_hold, np.zeros(3))
            if not first:
                v_w = self._recent_velocity(stamp_ns)
                reason += "; position held" if v_w is None else \
                    f"; moving on at the last measured {float(np.linalg.norm(v_w)):.1f} m/s"
        T = self.T_w_c @ step
        if v_w is not None:
            T[:3, 3] = T[:3, 3] + v_w * dt_s
            self.dead_reckoned += 1
        accel = [s[1] for s in imu if s[1] is not None]
        if accel and cfg.gravity_correct_s > 0:
            # keep the world level; the position is rotated about the current point (history stays)
            Rc = self.gravity.update(T[:3, :3], T[:3, 3] if ok else None, accel, dt_s)
            T[:3, :3] = Rc @ T[:3, :3]
        step_m = float(np.linalg.norm(step[:3, 3])) if v_w is None else float(np.linalg.norm(v_w)) * dt_s
        if cfg.wall_heading and self.method == "auto" and not first and att is not None:
            # the heading held to the walls in view (walls.py): turned about the vertical through
            # the current position, so the path so far stays and the steps from now on turn.
            # Only with an IMU: "vertical" needs gravity (without it the world is the first
            # camera frame, however tilted)
            planes = vertical_plane_directions(depth_m, self.intr, T[:3, :3], cfg.min_depth_m, cfg.max_depth_m,
                                               depth_sigma_m)
            turned_deg = abs(float(np.degrees(se3.log_so3(step[:3, :3])[1])))
            corr_deg, why = self.walls.update(planes, step_m, turned_deg)
            if why:
                T[:3, :3] = yaw_about_vertical(corr_deg) @ T[:3, :3]
                reason += f"; {why}"
        u, _, vt = np.linalg.svd(T[:3, :3])
        T[:3, :3] = u @ vt
        self.T_w_c = T
        if ok:
            self.measured.append((stamp_ns, T[:3, 3].copy()))
            while stamp_ns - self.measured[0][0] > RECENT_VELOCITY_S * 1e9:
                self.measured.popleft()
        distance = self.meter.update(T[:3, 3])
        self.speed_hist.append(step_m / dt_s)
        self.prev_stamp_ns = stamp_ns
        self.frames += 1
        self.chosen[method] += 1
        if not ok:
            self.invalid += 1
        ms = (time.perf_counter() - t0) * 1e3
        return Estimate(stamp_ns, T.copy(), distance, se3.heading_deg(T[:3, :3]), method, reason,
                        float(np.clip(conf, 0.0, 1.0)), bool(ok), step_m,
                        float(np.median(self.speed_hist)) if not first else None, ms, mask)

    def _recent_velocity(self, stamp_ns: int) -> np.ndarray | None:
        """World velocity (m/s) of the last measured steps, for a step nothing measured; None
        (hold) while the IMU says the wearer stands, too long after the last measured step, or
        with too short a history."""
        if self.is_standing or len(self.measured) < 2:
            return None
        (t0, p0), (t1, p1) = self.measured[0], self.measured[-1]
        if (stamp_ns - t1) * 1e-9 > DEAD_RECKON_MAX_S or (t1 - t0) * 1e-9 < RECENT_VELOCITY_MIN_S:
            return None
        return (p1 - p0) / ((t1 - t0) * 1e-9)

    def _gyro_spans_step(self, gyro_ns: list[int], stamp_ns: int) -> bool:
        """Whether this batch's gyro rotation (from the newest sample integrated before it to its
        own newest) covers the interval from the previous frame to this one."""
        if not gyro_ns or self.prev_stamp_ns is None or self.gyro_last_ns is None:
            return False
        return abs(self.gyro_last_ns - self.prev_stamp_ns) <= GYRO_SPAN_SLACK_NS and \
            abs(stamp_ns - max(gyro_ns)) <= GYRO_SPAN_SLACK_NS

    # -----------------------------------------------------------------------------------------
    def _choose(self, gray, depth_m, stamp_ns, R_gyro, att, first, want_mask):
        """(step or None, method, reason, confidence, valid, mask)."""
        cfg = self.cfg
        m = self.method
        roll = roll_from_rotation(R_gyro) if R_gyro is not None else 0.0
        prior = pitch_yaw_from_rotation(R_gyro) if R_gyro is not None else (0.0, 0.0)
        rate = att.gyro_rate_radps if att is not None else 0.0
        if first:
            self.flow.step(gray, depth_m, stamp_ns, R_gyro, rate)
            self.fit.remember(gray, depth_m)
            self.xshape.step(depth_m, stamp_ns, R_gyro)
            return np.eye(4), m if m != "auto" else "start", "first frame", 1.0, True, None
        if m in ("flow", "paper-flow"):
            r = self.flow.step(gray, depth_m, stamp_ns, R_gyro, rate, gyro_judges=self._gyro_spans)
            self.last_flow_inliers = r.inliers
            return (r.T_prev_cur if r.ok else None), "flow" if m == "flow" else m, r.reason, r.confidence, r.ok, None
        if m == "fit":
            r = self.fit.step(gray, depth_m, roll, prior, want_mask=want_mask)
            step = r.T_prev_cur if r.ok else None
            if step is not None and R_gyro is not None:
                step = se3.make(R_gyro, step[:3, 3])  # the gyro's rotation is better than the fitted shift
            return step, m, r.reason, r.confidence, r.ok, r.mask
        if m == "xshape":
            r = self.xshape.step(depth_m, stamp_ns, R_gyro)
            return (r.T_prev_cur if r.ok else None), m, r.reason, r.confidence, r.ok, None

        # ---- auto ----
        mean = float(gray.mean())
        depth_share = float(np.mean((depth_m >= cfg.min_depth_m) & (depth_m <= cfg.max_depth_m)))
        fl = self.flow.step(gray, depth_m, stamp_ns, R_gyro, rate, gyro_judges=self._gyro_spans)
        self.last_flow_inliers = fl.inliers
        if fl.moving_body:
            # recorded whatever is chosen below: a body seen on a frame the X-shape or the
            # darkness branch decides still holds the fit off for the next frames
            self.moving_body_ns = stamp_ns
        xs = self.xshape.step(depth_m, stamp_ns, R_gyro)
        if mean < DARK_MEAN_GRAY and not xs.ok:
            self.fit.remember(gray, depth_m)
            return None, "none", f"too dark to see (mean grey {mean:.0f})", 0.0, False, None
        if fl.ok and fl.confidence >= cfg.flow_min_confidence:
            mask = None
            if want_mask:
                r3 = self.fit.step(gray, depth_m, roll, prior, want_mask=True)
                mask = r3.mask
            else:
                self.fit.remember(gray, depth_m)
            return fl.T_prev_cur, "flow", f"{fl.inliers} tracked points agree ({fl.source})", fl.confidence, True, mask
        if xs.ok:
            self.fit.remember(gray, depth_m)
            return xs.T_prev_cur, "xshape", f"wall at {xs.wall.mean_depth_m:.1f} m; flow: {fl.reason}", \
                xs.confidence, True, None
        if depth_share < MIN_DEPTH_SHARE:
            self.fit.remember(gray, depth_m)
            return None, "none", f"no depth ({depth_share:.0%} of pixels): too close or blank", 0.0, False, None
        if self.moving_body_ns is not None and stamp_ns - self.moving_body_ns < MOVING_BODY_HOLD_S * 1e9:
            # what the flow's tracks saw move against the gyro fills the view: the whole-frame fit
            # would take it for the walker's motion too. The flow's own weak steps still pass
            # the gyro's check
            self.fit.remember(gray, depth_m)
            if fl.ok:
                return fl.T_prev_cur, "flow", f"weak: only {fl.inliers} points (a moving body in view)", \
                    fl.confidence, fl.confidence > WEAK_FLOW_MIN_CONFIDENCE, None
            return None, "none", f"a moving body fills the view: {fl.reason}; wall: {xs.reason}", 0.0, False, None
        r3 = self.fit.step(gray, depth_m, roll, prior, want_mask=want_mask)
        if r3.ok:
            step = r3.T_prev_cur
            if R_gyro is not None:
                step = se3.make(R_gyro, step[:3, 3])
            return step, "fit", f"whole-frame fit; flow: {fl.reason}; wall: {xs.reason}", r3.confidence, True, r3.mask
        if fl.ok:  # weak but the only thing that agrees with itself
            return fl.T_prev_cur, "flow", f"weak: only {fl.inliers} points", fl.confidence, fl.confidence > WEAK_FLOW_MIN_CONFIDENCE, None
        return None, "none", f"nothing to trust: flow: {fl.reason}; wall: {xs.reason}; fit: {r3.reason}", 0.0, False, r3.mask

    def summary(self) -> dict:
        return {"frames": self.frames, "invalid": self.invalid, "methods_chosen": dict(self.chosen),
                "dead_reckoned": self.dead_reckoned, "gyro_gaps": self.gyro_gaps,
                "wall_heading": {"frames_held": self.walls.corrected_frames, "landmarks": len(self.walls.landmarks)},
                "gyro_gate": {"refused": self.flow.gate_refused, "recovered": self.flow.gate_recovered},
                "refused_cells": {"keyframes_skipping": self.flow.cells_skipped_keyframes},
                "keyframe_revisits": {"sought": self.flow.revisit_tries, "taken": self.flow.revisits},
                "self_calibration": self.flow.calib.summary() if self.flow.calib is not None else None}


__all__ = ["Odometer", "Estimate", "DistanceMeter"]
