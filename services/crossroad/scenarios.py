"""Randomised crossing scenarios for the crossroad evaluation (pure kinematics + projection).

``services/capture/sim/traffic.py`` (the simulator's traffic) did not exist when this was
written, so the kinematics and box projection the evaluation needs live here; they are plain
cuboids at constant speed, projected with a pinhole camera, and the true boxes go through the
*measured* detector model (``detector_model.DetectorModel``), never straight to the tracker.

World frame of a scenario: x along the road (+ = the user's right), y across it (+ = away from
the user, who stands at the origin on the kerb), z up. Lanes lie between y = kerb_offset and
y = kerb_offset + width. A vehicle's ``x_front`` is its leading end; it moves at ``speed_mps``
(+ = from the left, moving right). The user's danger zone is |x| <= margin.

Variants (all randomised per seed): 1-4 lanes, 20-70 km/h limits, one-way (either direction) or
two-way, gaps 2-30 s, several vehicles per lane, trucks and buses hiding cars, stopped traffic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.crossroad.detector_model import TrueBox
from services.crossroad.ranging import Intrinsics

KMH = 1 / 3.6
LANE_WIDTH_M = 3.5
#: class -> (length, width, height) in metres, and the share of traffic.
VEHICLE_SIZES: dict[str, tuple[float, float, float]] = {
    "car": (4.5, 1.8, 1.5), "truck": (9.0, 2.5, 3.4), "bus": (12.0, 2.55, 3.1),
    "motorcycle": (2.1, 0.8, 1.45), "bicycle": (1.8, 0.6, 1.7),
}
CLASS_MIX = (("car", 0.68), ("truck", 0.12), ("bus", 0.05), ("motorcycle", 0.09), ("bicycle", 0.06))
#: Bicycles ride at about 15-25 km/h whatever the limit.
BICYCLE_SPEED_KMH = (15.0, 25.0)
CAMERA_HEIGHT_M = 1.6


@dataclass
class Vehicle:
    vid: int
    class_name: str
    lane: int
    y_m: float           # lane centre
    x0_m: float          # x_front at t = 0
    speed_mps: float     # signed, + = moving right (from the left)
    length_m: float
    width_m: float
    height_m: float

    def x_front(self, t_s: float) -> float:
        return self.x0_m + self.speed_mps * t_s

    def extent_x(self, t_s: float) -> tuple[float, float]:
        xf = self.x_front(t_s)
        return (xf - self.length_m, xf) if self.speed_mps >= 0 else (xf, xf + self.length_m)

    def time_to_zone(self, t_s: float, margin_m: float) -> float:
        """Seconds until the vehicle enters |x| <= margin (0 if inside, inf if passed or stopped)."""
        lo, hi = self.extent_x(t_s)
        if hi >= -margin_m and lo <= margin_m:
            return 0.0
        v = self.speed_mps
        if v > 0 and hi < -margin_m:
            return (-margin_m - hi) / v
        if v < 0 and lo > margin_m:
            return (lo - margin_m) / -v
        return math.inf


@dataclass
class Camera:
    name: str
    intr: Intrinsics
    yaw_deg: float  # 0 = looking across the road (+y); +90 = looking to the right (+x)
    tiled: bool = False

    def R_world_to_cam(self) -> np.ndarray:
        R = self.__dict__.get("_R")
        if R is None:
            R = self.__dict__["_R"] = self._rotation()
        return R

    def _rotation(self) -> np.ndarray:
        a = math.radians(self.yaw_deg)
        fwd = np.array([math.sin(a), math.cos(a), 0.0])
        right = np.array([math.cos(a), -math.sin(a), 0.0])
        down = np.array([0.0, 0.0, -1.0])
        return np.stack([right, down, fwd])


def vehicle_box(v: Vehicle, t_s: float, cam: Camera, min_z_m: float = 0.5):
    """Pixel box (xyxy) and distance along the optical axis of the vehicle's nearest point."""
    lo, hi = v.extent_x(t_s)
    R = cam.R_world_to_cam()
    # Quick reject: the whole vehicle behind the camera or far outside a 120 deg cone.
    mid = np.array([(lo + hi) / 2, v.y_m, v.height_m / 2 - CAMERA_HEIGHT_M])
    cz, cx = float(R[2] @ mid), float(R[0] @ mid)
    reach = v.length_m / 2 + v.width_m
    if cz < -reach or abs(cx) > 2.0 * (cz + reach) + reach:
        return None
    xs, ys, zs = (lo, hi), (v.y_m - v.width_m / 2, v.y_m + v.width_m / 2), (0.0, v.height_m)
    pts = np.array([[x, y, z - CAMERA_HEIGHT_M] for x in xs for y in ys for z in zs])
    pc = pts @ R.T
    front = pc[:, 2] > min_z_m
    if front.sum() < 4:
        return None
    pc = pc[front]
    u = cam.intr.cx_px + cam.intr.fx_px * pc[:, 0] / pc[:, 2]
    w = cam.intr.cy_px + cam.intr.fy_px * pc[:, 1] / pc[:, 2]
    box = (float(u.min()), float(w.min()), float(u.max()), float(w.max()))
    if box[2] < 0 or box[0] > cam.intr.width or box[3] < 0 or box[1] > cam.intr.height:
        return None
    return box, float(pc[:, 2].min())


def true_boxes(vehicles: list[Vehicle], t_s: float, cam: Camera) -> list[TrueBox]:
    """Boxes of the vehicles in view with the share of each box not hidden by nearer ones."""
    seen = []
    for v in vehicles:
        r = vehicle_box(v, t_s, cam)
        if r is not None:
            seen.append((r[1], v, r[0]))
    seen.sort(key=lambda s: s[0])
    out = []
    W, H = cam.intr.width, cam.intr.height
    for i, (z, v, b) in enumerate(seen):
        cb = (max(0.0, b[0]), max(0.0, b[1]), min(float(W), b[2]), min(float(H), b[3]))
        area = max(1e-6, (cb[2] - cb[0]) * (cb[3] - cb[1]))
        mask_cover = 0.0
        # Coverage by nearer boxes (union approximated on a coarse grid of the box).
        gx = np.linspace(cb[0], cb[2], 12)
        gy = np.linspace(cb[1], cb[3], 8)
        X, Y = np.meshgrid(gx, gy)
        hidden = np.zeros_like(X, bool)
        for z2, _, b2 in seen[:i]:
            hidden |= (X >= b2[0]) & (X <= b2[2]) & (Y >= b2[1]) & (Y <= b2[3])
        mask_cover = hidden.mean()
        full = max(1e-6, (b[2] - b[0]) * (b[3] - b[1]))
        out.append(TrueBox(v.vid, v.class_name, b, float(1 - mask_cover), float(area / full)))
    return out


@dataclass
class Scenario:
    seed: int
    lanes: int
    speed_limit_kmh: float
    two_way: bool
    from_left: bool         # one-way: traffic from the left (moving right)
    stopped: bool
    vehicles: list[Vehicle]
    duration_s: float
    kerb_offset_m: float = 0.5

    @property
    def road_width_m(self) -> float:
        return self.lanes * LANE_WIDTH_M

    @property
    def road_type(self) -> str:
        kind = "two-way" if self.two_way else "one-way"
        band = "20-30" if self.speed_limit_kmh <= 30 else "40-50" if self.speed_limit_kmh <= 50 else "60-70"
        extra = "+stopped" if self.stopped else ""
        return f"{self.lanes}-lane {kind} {band} km/h{extra}"

    def min_time_to_zone(self, t_s: float, margin_m: float) -> tuple[float, int | None]:
        best, vid = math.inf, None
        for v in self.vehicles:
            tz = v.time_to_zone(t_s, margin_m)
            if tz < best:
                best, vid = tz, v.vid
        return best, vid


def _pick_class(rng: np.random.Generator) -> str:
    names, p = zip(*CLASS_MIX)
    return str(rng.choice(names, p=np.array(p) / sum(p)))


def make_scenario(seed: int, duration_s: float = 30.0) -> Scenario:
    """One random scenario; every random choice comes from ``seed``."""
    rng = np.random.default_rng([seed, 7])
    lanes = int(rng.integers(1, 5))
    limit = float(rng.choice([20, 30, 40, 50, 60, 70]))
    two_way = bool(lanes >= 2 and rng.random() < 0.35)
    from_left = bool(rng.random() < 0.5)
    stopped = bool(rng.random() < 0.15)
    kerb = 0.5
    vehicles: list[Vehicle] = []
    vid = 0
    for lane in range(lanes):
        y = kerb + (lane + 0.5) * LANE_WIDTH_M
        if two_way:
            # Right-hand traffic: the near half of the lanes carries traffic from the left.
            lane_from_left = lane < (lanes + 1) // 2
        else:
            lane_from_left = from_left
        sign = 1.0 if lane_from_left else -1.0
        # Arrival times at the crossing line: gaps of 2-30 s (log-uniform, so short gaps are common).
        t = float(rng.uniform(-8.0, 4.0))
        if lane == 0:
            t = float(rng.uniform(0.5, 5.0))  # something crosses the front view early: a road is seen
        while t < duration_s + 20.0:
            cls = _pick_class(rng)
            L, W, H = VEHICLE_SIZES[cls]
            if cls == "bicycle":
                speed = float(rng.uniform(*BICYCLE_SPEED_KMH)) * KMH
            else:
                speed = limit * KMH * float(rng.uniform(0.8, 1.15))
            # x_front at t=0 such that the front reaches x = 0 at time t.
            x0 = -sign * speed * t
            vehicles.append(Vehicle(vid, cls, lane, y, x0, sign * speed, L, W * float(rng.uniform(0.95, 1.05)),
                                    H * float(rng.uniform(0.9, 1.1))))
            vid += 1
            gap = float(math.exp(rng.uniform(math.log(2.0), math.log(30.0))))
            t += gap + L / speed
    if stopped:
        # Stopped traffic: a queue in the near lane, upstream of the crossing, not moving.
        lane = 0
        y = kerb + 0.5 * LANE_WIDTH_M
        sign = 1.0 if (two_way or from_left) else -1.0
        x = -sign * float(rng.uniform(4.0, 12.0))
        for _ in range(int(rng.integers(1, 4))):
            cls = "truck" if rng.random() < 0.4 else "car"
            L, W, H = VEHICLE_SIZES[cls]
            vehicles.append(Vehicle(vid, cls, lane, y, x, 0.0 * sign, L, W, H))
            vid += 1
            x -= sign * (L + float(rng.uniform(1.5, 3.0)))
        # The moving vehicles of that lane are removed (they are queued behind).
        vehicles = [v for v in vehicles if not (v.lane == 0 and v.speed_mps != 0.0)]
    return Scenario(seed, lanes, limit, two_way, from_left, stopped, vehicles, duration_s, kerb)


def cameras(front: Intrinsics, side: Intrinsics, side_yaw_deg: float = 80.0, side_tiled: bool = False,
            front_tiled: bool = False) -> dict[str, Camera]:
    return {
        "front": Camera("front", front, 0.0, front_tiled),
        "left": Camera("left", side, -side_yaw_deg, side_tiled),
        "right": Camera("right", side, side_yaw_deg, side_tiled),
    }
