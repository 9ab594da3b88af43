"""Roads, vehicles and the projection of their true boxes into the cameras.

A :class:`Road` runs along the world x axis (east-west), from kerb ``y_near_m`` (the user's side,
south) to ``y_near_m + width``; its surface is ``curb_height_m`` below the sidewalks. Lanes are
numbered from the user's side (0 = nearest). Right-hand traffic: lanes on the near half drive east
(``left_to_right`` for a user facing north, i.e. facing the road), the far half drive west
(``right_to_left``); a one-lane road is one-way in a seeded direction.

Vehicles are boxes (body + cabin / cargo, dark tyre band), moving at constant speed along their
lane. ``vehicle_box_px`` projects the 8 corners of a vehicle's bounding box into a camera
(clipped at the near plane and to the image): the amodal true box. :meth:`Traffic.truth` adds the
occlusion-aware part from the label image (visible pixels vs. the vehicle's own silhouette).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.capture.sim.render import Intrinsics, _clip_rect
from services.capture.sim.world import Box, Cylinder, World

#: Class -> nominal dimensions (m) and typical speed factor (relative to the lane speed).
VEHICLE_CLASSES: dict[str, dict[str, Any]] = {
    "car": {"length_m": 4.5, "width_m": 1.8, "height_m": 1.5, "speed_factor": 1.0, "p": 0.6},
    "truck": {"length_m": 9.0, "width_m": 2.5, "height_m": 3.4, "speed_factor": 0.85, "p": 0.1},
    "bus": {"length_m": 12.0, "width_m": 2.55, "height_m": 3.1, "speed_factor": 0.8, "p": 0.08},
    "motorcycle": {"length_m": 2.1, "width_m": 0.8, "height_m": 1.45, "speed_factor": 1.05, "p": 0.12},
    "bicycle": {"length_m": 1.8, "width_m": 0.6, "height_m": 1.75, "speed_factor": 0.35, "p": 0.1},
}
CAR_MATERIALS = ("car_red", "car_blue", "car_white", "car_black", "car_silver")
#: Vehicles farther than this along the road from x = 0 are hidden and left out of the truth
#: (a car 200 m away is < 5 px tall in every camera).
ACTIVE_RANGE_M = 200.0
#: Visible pixels needed before a vehicle counts as seen in a camera.
MIN_VISIBLE_PX = 20


@dataclass
class Road:
    y_near_m: float = 10.0
    lanes: int = 2
    lane_width_m: float = 3.2
    curb_height_m: float = 0.15
    one_way_direction: int = 1  # for 1-lane (or one_way) roads: +1 east, -1 west
    #: Every lane drives ``one_way_direction`` (a one-way street of several lanes).
    one_way: bool = False

    @property
    def width_m(self) -> float:
        return self.lanes * self.lane_width_m

    @property
    def y_far_m(self) -> float:
        return self.y_near_m + self.width_m

    def lane_center_y(self, lane: int) -> float:
        return self.y_near_m + (lane + 0.5) * self.lane_width_m

    def lane_direction(self, lane: int) -> int:
        """+1: drives east (left_to_right for a user facing north), -1: west."""
        if self.lanes == 1 or self.one_way:
            return self.one_way_direction
        return 1 if lane < self.lanes / 2 else -1


@dataclass(eq=False)
class Vehicle:
    id: str
    cls: str
    lane: int
    direction: int  # +1 east, -1 west
    speed_mps: float
    x0_m: float  # centre x at t = 0
    y_m: float
    z_m: float  # road surface height
    length_m: float
    width_m: float
    height_m: float
    material: str = "car_red"
    prims: list = field(default_factory=list)

    def x_at(self, t_s: float) -> float:
        return self.x0_m + self.direction * self.speed_mps * t_s

    def build(self, world: World) -> None:
        L, W, H, z = self.length_m, self.width_m, self.height_m, self.z_m
        obj = self.id
        parts: list = []
        if self.cls in ("car",):
            parts.append(Box(center_m=(0, 0, z + 0.2), size_m=(L * 0.92, W * 0.9, 0.4), material="tyre"))
            parts.append(Box(center_m=(0, 0, z + 0.3 + 0.3), size_m=(L, W, 0.6), material=self.material))
            parts.append(Box(center_m=(-0.05 * L, 0, z + 0.9 + (H - 0.9) / 2), size_m=(L * 0.55, W * 0.92, H - 0.9),
                             material="glass"))
        elif self.cls in ("truck",):
            cab = 2.2
            parts.append(Box(center_m=(0, 0, z + 0.3), size_m=(L * 0.95, W * 0.9, 0.6), material="tyre"))
            parts.append(Box(center_m=(L / 2 - cab / 2, 0, z + 0.6 + (H * 0.8 - 0.6) / 2), size_m=(cab, W, H * 0.8 - 0.6),
                             material=self.material))
            parts.append(Box(center_m=(-cab / 2, 0, z + 0.6 + (H - 0.6) / 2), size_m=(L - cab - 0.2, W, H - 0.6),
                             material="car_white"))
        elif self.cls == "bus":
            parts.append(Box(center_m=(0, 0, z + 0.25), size_m=(L * 0.95, W * 0.9, 0.5), material="tyre"))
            parts.append(Box(center_m=(0, 0, z + 0.4 + (H - 0.4) / 2), size_m=(L, W, H - 0.4), material=self.material))
        else:  # motorcycle / bicycle: frame + rider
            parts.append(Box(center_m=(0, 0, z + 0.45), size_m=(L, W * 0.4, 0.6 if self.cls == "motorcycle" else 0.5),
                             material="tyre" if self.cls == "bicycle" else self.material))
            parts.append(Cylinder(center_m=(0, 0), radius_m=0.2, z0_m=z + 0.7, z1_m=z + H, material="person_a"))
        for p in parts:
            p.obj = obj
            p.tag = "vehicle"
            world.add(p)
        self.prims = parts
        self._offsets = [(p.center_m[0], p.center_m[1]) for p in parts]

    t_now: float = 0.0

    def update(self, t_s: float) -> None:
        self.t_now = t_s
        x = self.x_at(t_s)
        active = abs(x) < ACTIVE_RANGE_M
        for p in self.prims:
            p.visible = active
        if not active:
            return
        for p, (ox, oy) in zip(self.prims, self._offsets):
            # Parts are laid out for an east-facing vehicle; mirror for west-bound ones.
            px = x + self.direction * ox
            if isinstance(p, Cylinder):
                p.center_m = (px, self.y_m + oy)
            else:
                p.center_m = (px, self.y_m + oy, p.center_m[2])

    def corners(self, t_s: float) -> np.ndarray:
        x = self.x_at(t_s)
        xs = (x - self.length_m / 2, x + self.length_m / 2)
        ys = (self.y_m - self.width_m / 2, self.y_m + self.width_m / 2)
        zs = (self.z_m, self.z_m + self.height_m)
        return np.array([[a, b, c] for a in xs for b in ys for c in zs])


def vehicle_box_px(vehicle: Vehicle, T_world_camera: np.ndarray, intrinsics: Intrinsics,
                   t_s: float | None = None) -> list[float] | None:
    """[x1, y1, x2, y2] pixel box of the vehicle's bounding box in a camera, clipped to the image;
    None when behind the camera or outside the image. ``t_s``: time (default: current placement)."""
    corners = vehicle.corners(vehicle.t_now if t_s is None else t_s)
    T = np.asarray(T_world_camera, float)
    pc = (corners - T[:3, 3]) @ T[:3, :3]
    rect = _clip_rect(pc, intrinsics)
    if rect is None:
        return None
    v0, v1, u0, u1 = rect
    # _clip_rect returns pixel index bounds (exclusive end); boxes are continuous coordinates.
    return [float(u0), float(v0), float(min(u1 - 1, intrinsics.width)), float(min(v1 - 1, intrinsics.height))]


class Traffic:
    """A road and its vehicles; moves them and reports their truth per frame."""

    def __init__(self, road: Road, vehicles: list[Vehicle]):
        self.road = road
        self.vehicles = vehicles
        self.renderers: dict[str, Any] = {}

    def update(self, t_s: float) -> None:
        for v in self.vehicles:
            v.update(t_s)

    def truth(self, t_s: float, T_front: np.ndarray, side_T: dict[str, np.ndarray],
              intrinsics: dict[str, Intrinsics], labels: dict[str, np.ndarray], world: World,
              cam_xyz: np.ndarray, heading_rad: float, all_side_T: dict[str, np.ndarray]) -> list[dict[str, Any]]:
        out = []
        obj_index: dict[str, list[int]] = {}
        for i, p in enumerate(world.prims):
            if p.tag == "vehicle":
                obj_index.setdefault(p.obj, []).append(i + 1)
        poses = {"front": T_front, **all_side_T}
        counts = {cam: np.bincount(lab.ravel().astype(np.intp), minlength=len(world.prims) + 1)
                  for cam, lab in labels.items()}
        for v in self.vehicles:
            x = v.x_at(t_s)
            if abs(x) >= ACTIVE_RANGE_M:
                continue
            boxes: dict[str, Any] = {}
            occluded: dict[str, Any] = {}
            visible_px: dict[str, Any] = {}
            visible_boxes: dict[str, Any] = {}
            for cam, T in poses.items():
                visible_boxes[cam] = None
                box = vehicle_box_px(v, T, intrinsics[cam], t_s)
                boxes[cam] = box
                occluded[cam] = None
                visible_px[cam] = None
                if box is not None and cam in counts:
                    ids = obj_index.get(v.id, [])
                    vis = int(sum(counts[cam][k] for k in ids))
                    visible_px[cam] = vis
                    if vis >= MIN_VISIBLE_PX:
                        # Box of the pixels actually seen (what a detector can find), within the amodal box.
                        x0, y0 = int(box[0]), int(box[1])
                        sub = labels[cam][y0:int(box[3]) + 1, x0:int(box[2]) + 1]
                        ys, xs = np.nonzero(np.isin(sub, ids))
                        if len(xs):
                            visible_boxes[cam] = [float(x0 + xs.min()), float(y0 + ys.min()),
                                                  float(x0 + xs.max()), float(y0 + ys.max())]
                    r = self.renderers.get(cam)
                    if r is not None:
                        sil = r.silhouette_px(T, v.prims, box)
                        occluded[cam] = round(float(1.0 - min(1.0, vis / sil)), 4) if sil > 0 else None
            front_x = x + v.direction * v.length_m / 2
            ahead = (cam_xyz[0] - front_x) * v.direction
            out.append({
                "id": v.id,
                "class": v.cls,
                "position_m": [round(float(x), 4), round(float(v.y_m), 4), round(float(v.z_m), 4)],
                "velocity_mps": [float(v.direction * v.speed_mps), 0.0, 0.0],
                "speed_mps": float(v.speed_mps),
                "lane": int(v.lane),
                "direction": "left_to_right" if v.direction > 0 else "right_to_left",
                "length_m": float(v.length_m),
                "width_m": float(v.width_m),
                "height_m": float(v.height_m),
                "boxes_px": boxes,
                "occluded": occluded,
                "visible_px": visible_px,
                "visible_boxes_px": visible_boxes,
                "distance_along_road_m": round(float(ahead), 4),
                "lateral_distance_m": round(float(v.y_m - cam_xyz[1]), 4),
                "time_to_user_s": round(float(ahead / v.speed_mps), 4) if ahead > 0 and v.speed_mps > 0 else None,
            })
        return out


def scripted_vehicles(road: Road, specs: list[dict[str, Any]], x_user_m: float = 0.0) -> list[Vehicle]:
    """Vehicles from a script: each spec ``{"class": "car", "lane": 0, "arrive_s": 12.0,
    "speed_kmh": 20.0}`` (optional ``material``) drives its lane's direction at constant speed and
    its front bumper reaches the user's crossing line (x = ``x_user_m``) at ``arrive_s``. Nominal
    class dimensions; deterministic, for replay tests and demos that need known timing."""
    out: list[Vehicle] = []
    for i, sp in enumerate(specs):
        cls = str(sp.get("class", "car"))
        if cls not in VEHICLE_CLASSES:
            raise ValueError(f"vehicle {i}: expected a class in {sorted(VEHICLE_CLASSES)}, got {cls!r}")
        lane = int(sp.get("lane", 0))
        if not 0 <= lane < road.lanes:
            raise ValueError(f"vehicle {i}: expected lane 0..{road.lanes - 1}, got {lane}")
        speed = float(sp.get("speed_kmh", 30.0)) / 3.6
        if speed <= 0:
            raise ValueError(f"vehicle {i}: expected speed_kmh > 0, got {sp.get('speed_kmh')}")
        spec = VEHICLE_CLASSES[cls]
        direction = road.lane_direction(lane)
        L = float(spec["length_m"])
        # Centre x at t = 0 such that the front bumper (centre + direction * L/2) is at the line at arrive_s.
        x0 = x_user_m - direction * (speed * float(sp["arrive_s"]) + L / 2)
        out.append(Vehicle(f"veh{lane}_{i}", cls, lane, direction, speed, float(x0), road.lane_center_y(lane),
                           -road.curb_height_m, L, float(spec["width_m"]), float(spec["height_m"]),
                           str(sp.get("material", CAR_MATERIALS[i % len(CAR_MATERIALS)]))))
    return out


def generate_stream(rng: np.random.Generator, road: Road, x_user_m: float, t0_s: float, t1_s: float,
                    gap_window_s: tuple[float, float] | None, mean_speed_mps: float, rate_per_lane_hz: float,
                    min_headway_s: float = 1.5, classes: dict[str, float] | None = None) -> list[Vehicle]:
    """Vehicles per lane passing ``x_user_m`` at exponential headways between t0 and t1, none
    overlapping the crossing line during ``gap_window_s`` (the planned safe gap)."""
    probs = classes or {k: v["p"] for k, v in VEHICLE_CLASSES.items()}
    names = list(probs)
    p = np.asarray([probs[n] for n in names], float)
    p /= p.sum()
    vehicles: list[Vehicle] = []
    for lane in range(road.lanes):
        direction = road.lane_direction(lane)
        lane_speed = max(3.0, rng.normal(mean_speed_mps, 0.12 * mean_speed_mps))
        t = t0_s + rng.exponential(1.0 / rate_per_lane_hz)
        while t < t1_s:
            cls = names[int(rng.choice(len(names), p=p))]
            spec = VEHICLE_CLASSES[cls]
            speed = max(2.0, lane_speed * spec["speed_factor"] * rng.uniform(0.92, 1.08))
            L = spec["length_m"] * rng.uniform(0.92, 1.08)
            # Time the vehicle's body occupies the crossing line (+-2 m safety margin).
            occ0 = t - (L / 2 + 2.0) / speed
            occ1 = t + (L / 2 + 2.0) / speed
            if gap_window_s is not None and occ1 > gap_window_s[0] and occ0 < gap_window_s[1]:
                t = gap_window_s[1] + (L / 2 + 2.0) / speed + rng.exponential(1.0 / rate_per_lane_hz)
                continue
            x0 = x_user_m - direction * speed * t
            mat = str(rng.choice(CAR_MATERIALS)) if cls in ("car", "truck", "motorcycle") else (
                "car_white" if cls == "bus" else "car_black")
            if cls == "bus":
                mat = str(rng.choice(["car_red", "car_blue", "car_white"]))
            vehicles.append(Vehicle(f"veh{lane}_{len(vehicles)}", cls, lane, direction, float(speed), float(x0),
                                    road.lane_center_y(lane) + float(rng.uniform(-0.3, 0.3)), -road.curb_height_m,
                                    float(L), spec["width_m"] * float(rng.uniform(0.95, 1.05)),
                                    spec["height_m"] * float(rng.uniform(0.95, 1.05)), mat))
            t += max(min_headway_s, rng.exponential(1.0 / rate_per_lane_hz)) + L / speed
    return vehicles
