"""The Simulator: a scenario walked by a user wearing the D455 (+ two webcams), frame by frame.

``Simulator(scenario, seed, duration_s, **params)``: ``params`` override the common sensor /
walker parameters (:class:`SimParams`) and the scenario's own parameters (``SCENARIOS[name].defaults``).

Per frame (30 Hz) a :class:`SimFrame` with colour, D455 depth (noise model applied), the IMU
samples since the previous frame (200 Hz, camera optical frame, with noise and bias), the side
webcam images when asked for, and the ground truth (``truth``, the fields of
``schemas.messages.SimTruth`` plus a few extra keys documented on :class:`SimFrame`).

Imperfections that are on by default (each a parameter, see :class:`SimParams`): frame timestamp
jitter, reported intrinsics off by ``calib_error_frac``, IMU misaligned from the camera by
``imu_misalignment_deg`` (reported as identity), IMU noise and bias, depth noise/holes.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Any, Iterator

import numpy as np

from wayguide.geometry import quat_from_R

from services.capture.sim.motion import GaitParams, ImuModel, Walker
from services.capture.sim.render import (D455_COLOR, DepthNoise, Intrinsics, Renderer, ScaledRenderer,
                                         webcam_intrinsics)
from services.capture.sim.scenarios import SCENARIOS, Scene
from services.capture.sim.world import HazardSpec
from wayguide.errors import ConfigError

log = logging.getLogger(__name__)

#: Epoch of simulated stamps (ns): a plausible wall-clock time so stamps look like real ones.
EPOCH_NS = 1_750_000_000 * 10**9
#: Pixels of a hazard's object that must be visible in the front image for ``in_view``.
IN_VIEW_MIN_PX = 30
#: Walking corridor width used for the ``ahead_m`` truth of hazards (a person + cane sweep).
CORRIDOR_WIDTH_M = 0.8


@dataclass
class SimParams:
    """Common parameters of every scenario (sensor, timing, walker)."""

    fps: float = 30.0
    imu_hz: float = 200.0
    #: Frame timestamp jitter (RMS) relative to the true capture instant.
    stamp_jitter_ms: float = 1.0
    #: Constant IMU-to-frame clock offset (IMU stamps = true + offset).
    imu_time_offset_ms: float = 0.0
    #: Probability that a frame is dropped (its seq is skipped, IMU goes to the next frame).
    frame_drop_prob: float = 0.0
    #: Reported intrinsics differ from the true ones by up to this fraction (fx, fy, cx, cy).
    calib_error_frac: float = 0.007
    imu_misalignment_deg: float = 0.5
    imu_noise_scale: float = 1.0
    depth_noise_scale: float = 1.0
    depth_holes: bool = True
    depth_max_m: float = 10.0
    color_noise: bool = True
    #: Motion blur of colour from the camera's angular rate over ``exposure_ms``.
    motion_blur: bool = True
    exposure_ms: float = 8.0
    #: Side webcams: yaw away from the front (deg), lateral offset from the D455 (m).
    side_yaw_deg: float = 80.0
    side_offset_m: float = 0.08
    #: Side webcams' resolution and horizontal field of view (default: the paper's 640x480 ~60 deg
    #: webcam, :data:`render.WEBCAM`); e.g. 1920x1080 at 30 deg for a tele side lens.
    side_width: int = 640
    side_height: int = 480
    side_hfov_deg: float = 60.0
    #: Ray-cast the side cameras at this fraction of their resolution, resized to full size
    #: (render.ScaledRenderer: ~scale^2 of the cost, less image detail; boxes stay exact). For
    #: recordings whose side images no detector reads (``crossroad --detector sim``); 1 = full.
    side_render_scale: float = 1.0
    # Walker (GaitParams).
    user_height_m: float = 1.75
    speed_mps: float = 1.1
    step_hz: float = 1.9
    bob_pp_m: float = 0.04
    sway_m: float = 0.02
    pitch_deg: float = -12.0
    pitch_var_deg: float = 4.0
    head_yaw_deg: float = 6.0
    roll_deg: float = 1.5
    turn_radius_m: float = 0.8
    start_delay_s: float | None = None


@dataclass
class SimFrame:
    """One simulated frame.

    ``truth`` keys: the SimTruth fields (``scenario``, ``position_m``, ``orientation_xyzw``
    camera-to-world quaternion of the camera optical frame, ``distance_walked_m``, ``hazards``,
    ``vehicles``, ``events``) plus ``true_stamp_ns`` (the real capture instant; ``stamp_ns`` has
    jitter), ``heading_deg`` (walking direction, degrees counter-clockwise from east),
    ``speed_mps``, ``pitch_deg``/``roll_deg`` of the camera w.r.t. gravity (+ = up / right side down),
    ``camera_height_m`` above the local ground.
    """

    seq: int
    stamp_ns: int
    color_bgr: np.ndarray
    depth_mm: np.ndarray
    imu: list[tuple[int, tuple[float, float, float], tuple[float, float, float]]]
    side: dict[str, np.ndarray]
    truth: dict[str, Any]
    labels: np.ndarray | None = None
    depth_true_m: np.ndarray | None = None


def quat_xyzw(R: np.ndarray) -> list[float]:
    """Rotation matrix -> unit quaternion (x, y, z, w), w >= 0."""
    return quat_from_R(R)


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _clip_polygon(poly: list[tuple[float, float]], a: float, b: float, c: float) -> list[tuple[float, float]]:
    """Keep the part of ``poly`` with a*x + b*y + c >= 0 (Sutherland-Hodgman, one half-plane)."""
    out = []
    n = len(poly)
    for i in range(n):
        p, q = poly[i], poly[(i + 1) % n]
        fp, fq = a * p[0] + b * p[1] + c, a * q[0] + b * q[1] + c
        if fp >= 0:
            out.append(p)
        if (fp >= 0) != (fq >= 0):
            s = fp / (fp - fq)
            out.append((p[0] + s * (q[0] - p[0]), p[1] + s * (q[1] - p[1])))
    return out


def hazard_truth(h: HazardSpec, cam_xy: tuple[float, float], heading_rad: float, in_view: bool,
                 corridor_width_m: float = CORRIDOR_WIDTH_M) -> dict[str, Any]:
    """Ground-truth map of one hazard relative to the camera and the walking direction.

    ``distance_m``: forward distance (along the walking direction, horizontal) from the camera to
    the nearest point of the hazard (0 when beside or behind); ``range_m``: horizontal Euclidean
    distance to it; ``bearing_deg``: direction of that point (+ right of the walking direction,
    +-180 behind);
    ``ahead_m``: forward distance to the hazard inside the walking corridor (+-``corridor_width_m``/2
    around the walking line, forward >= 0), None when the corridor ahead misses it.
    """
    cx, cy = cam_xy
    fx, fy = math.cos(heading_rad), math.sin(heading_rad)
    nx, ny = h.nearest_point(cx, cy)
    dx, dy = nx - cx, ny - cy
    fwd = dx * fx + dy * fy
    right = dx * fy - dy * fx
    if h.circle_m is not None:
        x0, y0, r = h.circle_m
        poly = [(x0 + r * math.cos(a), y0 + r * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 16, endpoint=False)]
    else:
        poly = list(h.footprint_m)
    # Corridor ahead in local coordinates (forward, right).
    loc = [((x - cx) * fx + (y - cy) * fy, (x - cx) * fy - (y - cy) * fx) for x, y in poly]
    half = corridor_width_m / 2
    for a, b, c in ((1.0, 0.0, 0.0), (0.0, 1.0, half), (0.0, -1.0, half)):
        if not loc:
            break
        loc = _clip_polygon(loc, a, b, c)
    ahead = min(p[0] for p in loc) if loc else None
    return {
        "id": h.id,
        "kind": h.kind,
        "subtype": h.subtype,
        "distance_m": round(float(max(fwd, 0.0)), 4),
        "range_m": round(float(math.hypot(dx, dy)), 4),
        "bearing_deg": round(float(math.degrees(math.atan2(right, fwd))) if math.hypot(dx, dy) > 1e-9 else 0.0, 3),
        "height_m": round(float(h.height_m), 4),
        "ahead_m": None if ahead is None else round(float(ahead), 4),
        "in_view": bool(in_view),
    }


def _pitch_roll_deg(R_wc: np.ndarray) -> tuple[float, float]:
    """Pitch (+ up) and roll (+ right side down) of the camera w.r.t. gravity: the Z-Y-X Euler
    angles of the head frame (x forward, y left, z up), i.e. what an IMU's gravity vector gives."""
    R_h = R_wc @ np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])  # optical -> FLU axes
    pitch = math.degrees(math.asin(float(np.clip(R_h[2, 0], -1, 1))))
    roll = math.degrees(math.atan2(float(R_h[2, 1]), float(R_h[2, 2])))
    return pitch, roll


class Simulator:
    """Iterate frames of a scenario walk (deterministic for a given scenario, seed and params)."""

    def __init__(self, scenario: str = "corridor", seed: int = 0, duration_s: float = 60.0, **params: Any):
        if scenario not in SCENARIOS:
            raise ConfigError(f"sim scenario: expected one of {sorted(SCENARIOS)}, got {scenario!r}")
        spec = SCENARIOS[scenario]
        common_names = {f.name for f in dataclasses.fields(SimParams)}
        unknown = set(params) - common_names - set(spec.defaults)
        if unknown:
            raise ConfigError(f"sim {scenario}: unknown parameter(s) {sorted(unknown)}; expected some of "
                              f"{sorted(common_names | set(spec.defaults))}")
        if duration_s <= 0:
            raise ConfigError(f"sim duration_s: expected > 0, got {duration_s}")
        self.scenario = scenario
        self.seed = int(seed)
        self.duration_s = float(duration_s)
        self.params = SimParams(**{k: v for k, v in params.items() if k in common_names})
        self.scenario_params = {**spec.defaults, **{k: v for k, v in params.items() if k in spec.defaults}}
        P = self.params
        self.scene: Scene = spec.build(self.seed, {**self.scenario_params, "_duration_s": self.duration_s})
        self.world = self.scene.world
        gait = GaitParams(user_height_m=P.user_height_m, speed_mps=P.speed_mps, step_hz=P.step_hz,
                          bob_pp_m=P.bob_pp_m, sway_m=P.sway_m, pitch_deg=P.pitch_deg,
                          pitch_var_deg=P.pitch_var_deg, head_yaw_deg=P.head_yaw_deg, roll_deg=P.roll_deg,
                          turn_radius_m=P.turn_radius_m)
        delay = self.scene.start_delay_s if P.start_delay_s is None else P.start_delay_s
        self.walker = Walker(self.scene.legs, self.duration_s, gait, self.seed, self.scene.start_xy,
                             self.scene.start_heading_deg, delay, self.scene.ground_z_m, self.scene.ground_steps)
        rng = np.random.default_rng([self.seed, 99991])
        self._rng = rng
        # Cameras: true intrinsics and what is reported (imperfect calibration).
        try:
            side_k = webcam_intrinsics(int(P.side_width), int(P.side_height), float(P.side_hfov_deg))
        except ValueError as exc:
            raise ConfigError(f"sim side camera: {exc}") from None
        if not 0.0 < float(P.side_render_scale) <= 1.0:
            raise ConfigError(f"sim side_render_scale: expected 0 < scale <= 1, got {P.side_render_scale}")
        self.true_intrinsics = {"front": D455_COLOR, "left": side_k, "right": side_k}
        e = P.calib_error_frac

        def misstate(k: Intrinsics) -> Intrinsics:
            if e <= 0:
                return k
            return k.perturbed(1 + rng.uniform(-e, e), 1 + rng.uniform(-e, e),
                               rng.uniform(-e, e) * k.width / 2, rng.uniform(-e, e) * k.height / 2)

        self.intrinsics = {name: misstate(k) for name, k in self.true_intrinsics.items()}
        self.depth_units_m = 0.001
        # Side camera extrinsics (camera-to-front-camera): yaw about the optical -y (up) axis.
        a = math.radians(P.side_yaw_deg)
        self.T_front_side = {}
        for name, sgn in (("left", -1.0), ("right", 1.0)):
            T = np.eye(4)
            T[:3, :3] = _rot_y(sgn * a)
            T[:3, 3] = (sgn * P.side_offset_m, 0.0, -0.02)
            self.T_front_side[name] = T
        self._reset_noise()
        self._events = sorted(self.walker.events)
        # Frame timing, fixed up front (so trajectory_tum needs no rendering).
        times = self.frame_times()
        trng = np.random.default_rng([self.seed, 5151])
        jit = trng.normal(0.0, P.stamp_jitter_ms * 1e-3, len(times)) if P.stamp_jitter_ms > 0 else np.zeros(len(times))
        drop = trng.random(len(times)) < P.frame_drop_prob
        drop[:1] = False
        #: (seq, true time s, reported stamp ns) of the frames delivered.
        self.schedule = [(k, t, int(EPOCH_NS + round((t + jit[k]) * 1e9))) for k, t in enumerate(times) if not drop[k]]

    def _reset_noise(self) -> None:
        """(Re)create every noise source from the seed, so each ``frames()`` run is identical."""
        P = self.params
        self.renderer = Renderer(self.world, self.true_intrinsics["front"], seed=self.seed, color_noise=P.color_noise)
        self._side_renderers: dict[str, Renderer] = {}
        self.depth_noise = DepthNoise(self.seed, self.true_intrinsics["front"], max_m=P.depth_max_m,
                                      noise_scale=P.depth_noise_scale,
                                      speckle_frac=0.004 if P.depth_holes else 0.0,
                                      blob_frac=0.01 if P.depth_holes else 0.0,
                                      flying_frac=0.3 if P.depth_holes else 0.0)
        self.imu_model = ImuModel(accel_noise_mps2=0.02 * P.imu_noise_scale, gyro_noise_radps=0.003 * P.imu_noise_scale,
                                  gyro_bias_radps=0.005 * P.imu_noise_scale, accel_bias_mps2=0.03 * P.imu_noise_scale,
                                  misalignment_deg=P.imu_misalignment_deg, rate_hz=P.imu_hz, seed=self.seed)

    # -- helpers ------------------------------------------------------------------------------

    def side_renderer(self, name: str) -> Renderer:
        r = self._side_renderers.get(name)
        if r is None:
            seed = self.seed + (1 if name == "left" else 2)
            scale = float(self.params.side_render_scale)
            if scale < 1.0:
                r = ScaledRenderer(self.world, self.true_intrinsics[name], scale, seed=seed,
                                   color_noise=self.params.color_noise)
            else:
                r = Renderer(self.world, self.true_intrinsics[name], seed=seed, color_noise=self.params.color_noise)
            self._side_renderers[name] = r
        return r

    def pose(self, t_s: float) -> np.ndarray:
        """True camera-to-world (front camera, optical frame) at time t_s since the start."""
        return self.walker.pose(t_s)

    def frame_times(self) -> list[float]:
        n = int(math.floor(self.duration_s * self.params.fps + 1e-9))
        return [k / self.params.fps for k in range(n)]

    def _imu_between(self, t_prev: float, t_now: float) -> list:
        """IMU samples with true time in (t_prev, t_now] on the 200 Hz grid, noisy."""
        P = self.params
        period = 1.0 / P.imu_hz
        k0 = math.floor(t_prev / period + 1e-9) + 1
        k1 = math.floor(t_now / period + 1e-9)
        if k1 < k0:
            return []
        ts = np.arange(k0, k1 + 1) * period
        ts = ts[(ts >= 0) & (ts <= self.duration_s + 0.5)]
        if len(ts) == 0:
            return []
        acc, gyr = self.walker.imu_true(ts)
        acc, gyr = self.imu_model.corrupt(acc, gyr)
        off = P.imu_time_offset_ms * 1e6
        out = []
        for t, a, g in zip(ts, acc, gyr):
            out.append((int(EPOCH_NS + round(t * 1e9 + off)), (float(a[0]), float(a[1]), float(a[2])),
                        (float(g[0]), float(g[1]), float(g[2]))))
        return out

    def _motion_blur(self, img: np.ndarray, t_s: float) -> np.ndarray:
        import cv2

        P = self.params
        _, gyr = self.walker.imu_true(np.array([max(t_s, 0.0)]))
        f = self.true_intrinsics["front"].fx_px
        # Image motion at the centre from rotation: du ~ f*wy, dv ~ -f*wx (optical frame).
        du = f * gyr[0, 1] * P.exposure_ms / 1000.0
        dv = -f * gyr[0, 0] * P.exposure_ms / 1000.0
        length = math.hypot(du, dv)
        if length < 1.0:
            return img
        n = int(min(15, math.ceil(length))) | 1
        k = np.zeros((n, n), np.float32)
        c = n // 2
        for s in np.linspace(-0.5, 0.5, 2 * n):
            x = int(round(c + s * du * (n - 1) / max(length, 1e-9)))
            y = int(round(c + s * dv * (n - 1) / max(length, 1e-9)))
            k[min(max(y, 0), n - 1), min(max(x, 0), n - 1)] += 1
        k /= k.sum()
        return cv2.filter2D(img, -1, k)

    # -- main loop ----------------------------------------------------------------------------

    def frames(self, side_cameras: tuple[str, ...] | list[str] = (), keep_labels: bool = False) -> Iterator[SimFrame]:
        for name in side_cameras:
            if name not in ("left", "right"):
                raise ConfigError(f"sim side_cameras: expected 'left'/'right', got {name!r}")
        P = self.params
        self._reset_noise()
        t_prev = -1.0 / P.fps
        event_i = 0
        walker = self.walker
        for seq, t, stamp_ns in self.schedule:
            true_ns = int(EPOCH_NS + round(t * 1e9))
            imu = self._imu_between(t_prev, t)
            t_prev = t
            self.scene.update(t)
            T = walker.pose(t)
            color, depth, labels = self.renderer.render(T)
            if P.motion_blur:
                color = self._motion_blur(color, t)
            fill = self.renderer.fill_map(labels) if P.depth_holes else None
            depth_mm = self.depth_noise.apply(depth, fill, self.renderer.last_cos)
            side = {}
            side_T = {name: T @ self.T_front_side[name] for name in ("left", "right")}
            labels_by_cam = {"front": labels}
            for name in side_cameras:
                img, _, lab_s = self.side_renderer(name).render(side_T[name])
                side[name] = img
                labels_by_cam[name] = lab_s
            events = []
            while event_i < len(self._events) and self._events[event_i][0] <= t:
                events.append(self._events[event_i][1])
                event_i += 1
            truth = self._truth(t, T, labels_by_cam, events, side_T)
            truth["true_stamp_ns"] = true_ns
            yield SimFrame(seq, stamp_ns, color, depth_mm, imu, side, truth,
                           labels if keep_labels else None, depth if keep_labels else None)

    def _truth(self, t: float, T: np.ndarray, labels_by_cam: dict[str, np.ndarray], events: list[str],
               side_T: dict[str, np.ndarray]) -> dict[str, Any]:
        w = self.walker
        labels = labels_by_cam["front"]
        heading = w.sample("heading", t)
        cam = T[:3, 3]
        counts = np.bincount(labels.ravel(), minlength=len(self.world.prims) + 1)
        obj_px: dict[str, int] = {}
        for i, p in enumerate(self.world.prims):
            if counts[i + 1]:
                obj_px[p.obj] = obj_px.get(p.obj, 0) + int(counts[i + 1])
        hazards = []
        specs = list(self.world.hazards) + [pp.hazard() for pp in self.scene.people]
        for h in specs:
            hazards.append(hazard_truth(h, (cam[0], cam[1]), heading, obj_px.get(h.obj, 0) >= IN_VIEW_MIN_PX))
        vehicles = []
        if self.scene.traffic is not None:
            tr = self.scene.traffic
            tr.renderers = {"front": self.renderer, **self._side_renderers}
            vehicles = tr.truth(t, T, side_T, self.true_intrinsics, labels_by_cam, self.world, cam, heading, side_T)
        pitch, roll = _pitch_roll_deg(T[:3, :3])
        return {
            "scenario": self.scenario,
            "position_m": [float(v) for v in cam],
            "orientation_xyzw": quat_xyzw(T[:3, :3]),
            "distance_walked_m": float(w.sample("s", t)),
            "hazards": hazards,
            "vehicles": vehicles,
            "events": events,
            "heading_deg": float(math.degrees(heading)),
            "speed_mps": float(w.sample("speed", t)),
            "pitch_deg": pitch,
            "roll_deg": roll,
            "camera_height_m": float(cam[2] - w.sample("ground", t)),
        }

    def trajectory_tum(self) -> list[str]:
        """TUM lines ``t tx ty tz qx qy qz qw``, one per delivered frame: t = the frame's reported
        stamp (s), pose = true camera-to-world (optical frame) at the true capture instant."""
        lines = []
        for _seq, t, stamp_ns in self.schedule:
            T = self.walker.pose(t)
            q = quat_xyzw(T[:3, :3])
            lines.append("%.9f %.6f %.6f %.6f %.9f %.9f %.9f %.9f" % (stamp_ns * 1e-9, *T[:3, 3], *q))
        return lines
