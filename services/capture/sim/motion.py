"""Walker motion: a route of legs -> a smooth camera trajectory with gait, and the IMU it implies.

Everything is computed once on a dense time grid (``GRID_HZ``) in double precision:

- speed profile: raised-cosine accelerations into and out of every stop (continuous
  acceleration, so the accelerometer sees no steps);
- heading: turns while walking (raised cosine over ``radius * angle`` of path) and pivots in place;
- position: heading and speed integrated on the grid (smooth to O(h^2));
- gait: step phase advanced at a step frequency that grows with speed; vertical bob (one cycle
  per step), lateral sway (one cycle per stride = two steps), surge, nodding and rolling with
  the steps, all scaled by how fast the walker goes (nothing while standing);
- head: slow random yaw / pitch / roll (sums of sinusoids with random phases, seeded) on top of a
  mean downward pitch, rotating about a neck pivot behind and below the camera (so looking down
  also moves the camera forward and down, as on a real head).

IMU samples (200 Hz) are exact derivatives of that trajectory (central differences on the 1 kHz
grid): specific force ``R^T (a - g)`` and body rate, in the camera optical frame, then noise,
bias and bias random walk (BMI055-like) are added by :class:`ImuModel`.

Frames: body FLU (x forward, y left, z up) yawed by the heading; camera optical frame
(x right, y down, z forward) = FLU rotated by ``R_FLU_OPT``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: Dense grid rate of the trajectory (IMU samples are every 5th point at 200 Hz).
GRID_HZ = 1000
#: Standard gravity.
GRAVITY_MPS2 = 9.80665
#: Columns: optical x, y, z expressed in FLU. Optical x = right = -y_flu, y = down = -z_flu, z = x_flu.
R_FLU_OPT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass
class GaitParams:
    """How the user walks and holds the head (defaults: an adult walking with a cane)."""

    user_height_m: float = 1.75
    #: Camera below the top of the head (forehead / glasses mount).
    camera_below_top_m: float = 0.12
    speed_mps: float = 1.1
    #: Step frequency at ``speed_mps``; scales with sqrt(speed / speed_mps) (cadence-speed relation).
    step_hz: float = 1.9
    #: Vertical head excursion peak to peak per step (measured 3-5 cm for normal walking).
    bob_pp_m: float = 0.04
    #: Lateral sway amplitude, one cycle per stride.
    sway_m: float = 0.02
    #: Forward surge amplitude within a step.
    surge_m: float = 0.01
    #: Mean head pitch (negative = looking down) and slow random variations (RMS).
    pitch_deg: float = -12.0
    pitch_var_deg: float = 4.0
    head_yaw_deg: float = 6.0
    roll_deg: float = 1.5
    #: Gait-coupled head rotations (amplitudes).
    gait_pitch_deg: float = 1.0
    gait_roll_deg: float = 1.5
    gait_yaw_deg: float = 1.0
    #: Speed ramps into and out of stops.
    ramp_s: float = 1.2
    #: Radius of turns taken while walking.
    turn_radius_m: float = 0.8
    #: Neck pivot to camera in FLU of the head (camera ahead of and above the pivot).
    neck_to_camera_m: tuple[float, float, float] = (0.10, 0.0, 0.12)

    @property
    def camera_height_m(self) -> float:
        return self.user_height_m - self.camera_below_top_m


@dataclass
class Leg:
    """One route element: ``walk`` (length_m), ``turn`` while walking (angle_deg, + = left),
    ``pivot`` in place (angle_deg over duration_s), ``stop`` (duration_s), ``event`` (a name
    emitted when the walker reaches this point of the route)."""

    kind: str
    length_m: float = 0.0
    angle_deg: float = 0.0
    duration_s: float = 0.0
    speed_mps: float | None = None
    name: str = ""


def _raised(x: np.ndarray) -> np.ndarray:
    """0 -> 1 raised cosine on [0, 1], clamped outside (C1 with zero slope at both ends)."""
    x = np.clip(x, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * x)


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _slow_noise(rng: np.random.Generator, t: np.ndarray, rms: float, f_lo: float, f_hi: float, n: int = 5) -> np.ndarray:
    """Smooth random signal: sum of ``n`` sinusoids with random frequencies and phases, given RMS."""
    if rms == 0:
        return np.zeros_like(t)
    freqs = rng.uniform(f_lo, f_hi, n)
    phases = rng.uniform(0, 2 * np.pi, n)
    amps = rng.uniform(0.5, 1.0, n)
    amps *= rms * math.sqrt(2.0) / math.sqrt(np.sum(amps**2))
    out = np.zeros_like(t)
    for a, f, p in zip(amps, freqs, phases):
        out += a * np.sin(2 * np.pi * f * t + p)
    return out


class Walker:
    """Camera trajectory of a walker following ``legs`` from ``start_xy`` heading ``start_heading_deg``
    (degrees counter-clockwise from east: 90 = north), after standing ``start_delay_s``."""

    def __init__(self, legs: list[Leg], duration_s: float, gait: GaitParams | None = None, seed: int = 0,
                 start_xy: tuple[float, float] = (0.0, 0.0), start_heading_deg: float = 90.0,
                 start_delay_s: float = 1.0, ground_z_m: float = 0.0,
                 ground_steps: list[tuple[float, float, float]] | None = None):
        self.gait = g = gait or GaitParams()
        self.legs = list(legs)
        self.duration_s = float(duration_s)
        rng = np.random.default_rng([int(seed), 4242])
        h = 1.0 / GRID_HZ
        n = int(math.ceil((self.duration_s + 1.0) * GRID_HZ)) + 3
        t = np.arange(n) * h - h  # one sample before 0 for central differences
        self.t = t
        v = np.zeros(n)
        pivot_rate = np.zeros(n)  # heading rate from pivots (rad/s)
        walk_turns: list[tuple[float, float, float]] = []  # (s_start, s_len, dpsi)
        #: (time_s, name) of route events, filled as legs are laid out.
        self.events: list[tuple[float, str]] = []
        self.stops: list[tuple[float, float]] = []

        # Lay out the legs in time.
        cursor_t = float(start_delay_s)
        s_cursor = 0.0
        run: list[Leg] = []

        def flush_run():
            nonlocal cursor_t, s_cursor, run
            if not run:
                return
            length = sum(l.length_m if l.kind == "walk" else g.turn_radius_m * math.radians(abs(l.angle_deg))
                         for l in run if l.kind in ("walk", "turn"))
            speed = next((l.speed_mps for l in run if l.speed_mps), None) or g.speed_mps
            if length <= 0:
                run = []
                return
            ramp = g.ramp_s
            if length < speed * ramp:  # too short to reach cruise speed
                speed = length / ramp
            cruise = (length - speed * ramp) / speed
            total = 2 * ramp + cruise if cruise > 0 else 2 * ramp
            # s(tau) for this run (for placing events / turns in time).
            tau0 = cursor_t
            sel = (t >= tau0) & (t < tau0 + total)
            tau = t[sel] - tau0
            vv = np.where(tau < ramp, speed * _raised(tau / ramp),
                          np.where(tau > ramp + max(cruise, 0), speed * (1 - _raised((tau - ramp - max(cruise, 0)) / ramp)), speed))
            v[sel] = vv

            def time_at(s_rel: float) -> float:
                # Invert s(tau) analytically piecewise.
                d_ramp = speed * ramp / 2
                if s_rel <= d_ramp:
                    # s = speed/2 (tau - ramp/pi sin(pi tau/ramp)): solve by bisection.
                    lo, hi = 0.0, ramp
                    for _ in range(40):
                        mid = (lo + hi) / 2
                        if speed / 2 * (mid - ramp / math.pi * math.sin(math.pi * mid / ramp)) < s_rel:
                            lo = mid
                        else:
                            hi = mid
                    return tau0 + lo
                if s_rel <= length - d_ramp:
                    return tau0 + ramp + (s_rel - d_ramp) / speed
                return tau0 + total - (time_at_rev(length - s_rel) - tau0)

            def time_at_rev(s_back: float) -> float:
                lo, hi = 0.0, ramp
                for _ in range(40):
                    mid = (lo + hi) / 2
                    if speed / 2 * (mid - ramp / math.pi * math.sin(math.pi * mid / ramp)) < s_back:
                        lo = mid
                    else:
                        hi = mid
                return tau0 + lo

            s_local = 0.0
            for leg in run:
                if leg.kind == "walk":
                    s_local += leg.length_m
                elif leg.kind == "turn":
                    lt = g.turn_radius_m * math.radians(abs(leg.angle_deg))
                    walk_turns.append((s_cursor + s_local, lt, math.radians(leg.angle_deg)))
                    self.events.append((time_at(s_local + lt / 2), "turn"))
                    s_local += lt
                elif leg.kind == "event":
                    self.events.append((time_at(min(s_local, length)), leg.name))
            s_cursor += length
            cursor_t = tau0 + total
            run = []

        for leg in self.legs:
            if leg.kind in ("walk", "turn"):
                run.append(leg)
            elif leg.kind == "event":
                if run:
                    run.append(leg)
                else:
                    self.events.append((cursor_t, leg.name))
            elif leg.kind == "stop":
                flush_run()
                self.events.append((cursor_t, "stop_start"))
                self.stops.append((cursor_t, leg.duration_s))
                cursor_t += leg.duration_s
                self.events.append((cursor_t, "stop_end"))
            elif leg.kind == "pivot":
                flush_run()
                sel = (t >= cursor_t) & (t < cursor_t + leg.duration_s)
                tau = (t[sel] - cursor_t) / leg.duration_s
                pivot_rate[sel] = math.radians(leg.angle_deg) / leg.duration_s * (np.pi / 2) * np.sin(np.pi * tau)
                self.events.append((cursor_t + leg.duration_s / 2, "turn"))
                cursor_t += leg.duration_s
            else:
                raise ValueError(f"route leg: expected walk/turn/pivot/stop/event, got {leg.kind!r}")
        flush_run()
        self.route_end_s = cursor_t
        self.route_length_m = s_cursor

        # Integrate distance, heading, position (trapezoid on the grid).
        s = np.concatenate([[0.0], np.cumsum((v[1:] + v[:-1]) * h / 2)])
        psi = np.full(n, math.radians(start_heading_deg))
        psi += np.concatenate([[0.0], np.cumsum((pivot_rate[1:] + pivot_rate[:-1]) * h / 2)])
        for s0, sl, dpsi in walk_turns:
            psi += dpsi * _raised((s - s0) / sl)
        cx = np.cos(psi) * v
        cy = np.sin(psi) * v
        x = start_xy[0] + np.concatenate([[0.0], np.cumsum((cx[1:] + cx[:-1]) * h / 2)])
        y = start_xy[1] + np.concatenate([[0.0], np.cumsum((cy[1:] + cy[:-1]) * h / 2)])
        self.speed = v
        self.s = s
        self.heading = psi

        # Gait.
        vn = np.clip(v / g.speed_mps, 0.0, 1.5)
        amp = _raised(np.clip(v / (0.6 * g.speed_mps), 0.0, 1.0))  # gait fades in with speed
        f_step = g.step_hz * np.sqrt(vn)
        phase = 2 * np.pi * np.concatenate([[0.0], np.cumsum((f_step[1:] + f_step[:-1]) * h / 2)])
        phase += rng.uniform(0, 2 * np.pi)
        self.step_phase = phase
        bob = g.bob_pp_m / 2 * amp * np.cos(phase)
        sway = g.sway_m * amp * np.sin(phase / 2)
        surge = g.surge_m * amp * np.sin(phase)

        # Head angles.
        yaw_h = np.radians(_slow_noise(rng, t, g.head_yaw_deg, 0.05, 0.35)
                           + g.gait_yaw_deg * amp * np.sin(phase / 2 + 0.3))
        pitch = np.radians(g.pitch_deg + _slow_noise(rng, t, g.pitch_var_deg, 0.03, 0.25)
                           + g.gait_pitch_deg * amp * np.cos(phase + 0.5))
        roll = np.radians(_slow_noise(rng, t, g.roll_deg, 0.05, 0.3)
                          + g.gait_roll_deg * amp * np.sin(phase / 2 - 0.4))
        # Standing people still shift weight: a little sway when stopped.
        idle = 1.0 - amp
        sway = sway + idle * _slow_noise(rng, t, 0.006, 0.1, 0.4)

        # Body (neck pivot) position: along the path + gait offsets in the body frame.
        fwd = np.stack([np.cos(psi), np.sin(psi), np.zeros(n)], 1)
        left = np.stack([-np.sin(psi), np.cos(psi), np.zeros(n)], 1)
        neck_h = g.camera_height_m - g.neck_to_camera_m[2]
        # Ground under the walker: steps down/up a kerb as (s_at_m, dz_m, over_m) along the route.
        ground = np.full(n, float(ground_z_m))
        for s_at, dz, over in ground_steps or []:
            ground += dz * _raised((s - s_at) / max(over, 1e-3))
        self.ground = ground
        pivot = np.stack([x, y, ground + neck_h], 1) + fwd * surge[:, None] + left * sway[:, None]
        pivot[:, 2] += bob
        R_head = _rot_z(psi + yaw_h) @ _rot_y(-pitch) @ _rot_x(roll)  # FLU head -> world
        cam = pivot + R_head @ np.asarray(g.neck_to_camera_m)
        self.R_wc = R_head @ R_FLU_OPT
        self.p_wc = cam
        self.h = h
        self.ground_z_m = ground_z_m

    # -- queries ------------------------------------------------------------------------------

    def _index(self, t_s: float) -> tuple[int, float]:
        f = (t_s - self.t[0]) * GRID_HZ
        i = int(np.clip(math.floor(f), 0, len(self.t) - 2))
        return i, float(np.clip(f - i, 0.0, 1.0))

    def pose(self, t_s: float) -> np.ndarray:
        """4x4 camera-to-world at time ``t_s`` (interpolated between grid points)."""
        i, a = self._index(t_s)
        p = self.p_wc[i] * (1 - a) + self.p_wc[i + 1] * a
        R = self.R_wc[i] if a < 0.5 else self.R_wc[i + 1]
        if 0 < a < 1:
            # Nearest-grid rotation differs by < 1 ms of rotation; blend and re-orthonormalise.
            Rb = self.R_wc[i] * (1 - a) + self.R_wc[i + 1] * a
            u, _, vt = np.linalg.svd(Rb)
            R = u @ vt
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = p
        return T

    def sample(self, name: str, t_s: float) -> float:
        """Linear interpolation of a per-grid array attribute (speed, s, heading)."""
        i, a = self._index(t_s)
        arr = getattr(self, name)
        return float(arr[i] * (1 - a) + arr[i + 1] * a)

    def imu_true(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact specific force (m/s^2) and body rate (rad/s), camera optical frame, at grid times."""
        idx = np.clip(np.rint((np.asarray(t_s) - self.t[0]) * GRID_HZ).astype(int), 1, len(self.t) - 2)
        h = self.h
        p = self.p_wc
        acc_w = (p[idx + 1] - 2 * p[idx] + p[idx - 1]) / (h * h)
        acc_w[:, 2] += GRAVITY_MPS2
        R = self.R_wc[idx]
        f = np.einsum("nji,nj->ni", R, acc_w)  # R^T a
        dR = np.einsum("nji,njk->nik", self.R_wc[idx - 1], self.R_wc[idx + 1])  # R(t-h)^T R(t+h)
        w = np.stack([dR[:, 2, 1] - dR[:, 1, 2], dR[:, 0, 2] - dR[:, 2, 0], dR[:, 1, 0] - dR[:, 0, 1]], 1) / 2
        # asin of the axis-angle magnitude for exactness (angles are tiny over 2 ms).
        norm = np.linalg.norm(w, axis=1, keepdims=True)
        scale = np.where(norm > 1e-12, np.arcsin(np.clip(norm, 0, 1)) / np.maximum(norm, 1e-12), 1.0)
        gyro = w * scale / (2 * h)
        return f, gyro


@dataclass
class ImuModel:
    """BMI055-like IMU noise (the D455's IMU).

    Datasheet: accel noise density 150 ug/sqrt(Hz), gyro 0.014 deg/s/sqrt(Hz); at 200 Hz with
    ~100 Hz bandwidth that is ~0.015 m/s^2 and ~0.0025 rad/s per sample (we use 0.02 / 0.003).
    Bias: a turn-on gyro bias of ~0.005 rad/s per axis (after factory calibration) with a random
    walk, accel bias ~0.03 m/s^2. The IMU axes are misaligned from the camera by a small random
    rotation (``misalignment_deg``) that the reported extrinsics do not know about.
    """

    accel_noise_mps2: float = 0.02
    gyro_noise_radps: float = 0.003
    gyro_bias_radps: float = 0.005
    gyro_bias_walk_radps_sqrt_s: float = 0.0002
    accel_bias_mps2: float = 0.03
    accel_bias_walk_mps2_sqrt_s: float = 0.001
    misalignment_deg: float = 0.5
    rate_hz: float = 200.0
    seed: int = 0
    _state: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        rng = np.random.default_rng([int(self.seed), 777])
        self._rng = rng
        self.gyro_bias = rng.normal(0, self.gyro_bias_radps, 3)
        self.accel_bias = rng.normal(0, self.accel_bias_mps2, 3)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        ang = math.radians(self.misalignment_deg)
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        #: Rotation camera -> IMU axes (true, unreported).
        self.R_imu_cam = np.eye(3) + math.sin(ang) * K + (1 - math.cos(ang)) * K @ K

    def corrupt(self, accel: np.ndarray, gyro: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = len(accel)
        dt = 1.0 / self.rate_hz
        rng = self._rng
        gb = self.gyro_bias + np.cumsum(rng.normal(0, self.gyro_bias_walk_radps_sqrt_s * math.sqrt(dt), (n, 3)), 0)
        ab = self.accel_bias + np.cumsum(rng.normal(0, self.accel_bias_walk_mps2_sqrt_s * math.sqrt(dt), (n, 3)), 0)
        if n:
            self.gyro_bias = gb[-1]
            self.accel_bias = ab[-1]
        a = accel @ self.R_imu_cam.T + ab + rng.normal(0, self.accel_noise_mps2, (n, 3))
        g = gyro @ self.R_imu_cam.T + gb + rng.normal(0, self.gyro_noise_radps, (n, 3))
        return a, g
