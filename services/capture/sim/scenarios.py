"""Named, parameterised, seeded scenarios.

Each scenario is a builder ``build(seed, params) -> Scene`` plus its default parameters. The
seed randomises the layout (corridor width, textures, obstacle positions, people, traffic), so
nobody tunes on one layout. Parameters of a scenario override its defaults
(``Simulator("street", seed=3, n_poles=6)``); unknown names are an error.

Scenarios: ``corridor``, ``street``, ``crowd``, ``turns``, ``stops``, ``crossing``, ``hazards``
(see each builder's docstring).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from services.capture.sim.motion import Leg
from wayguide.errors import ConfigError
from services.capture.sim.world import (Box, Cylinder, HazardSpec, Lighting, Plane, Quad, World, add_corridor,
                                        rect_footprint)

PERSON_MATERIALS = ("person_a", "person_b", "person_c")


# ---------------------------------------------------------------------------------------------
# Dynamic agents
# ---------------------------------------------------------------------------------------------


@dataclass
class Person:
    """A pedestrian: body and head cylinders moving along a polyline at constant speed,
    optionally waiting ``wait_s`` at the start and looping back and forth."""

    id: str
    waypoints: list[tuple[float, float]]
    speed_mps: float
    height_m: float = 1.72
    radius_m: float = 0.22
    wait_s: float = 0.0
    loop: bool = True
    material: str = "person_a"
    prims: list = field(default_factory=list)

    def build(self, world: World) -> None:
        body = Cylinder(center_m=self.waypoints[0], radius_m=self.radius_m, z0_m=0.0, z1_m=self.height_m - 0.25,
                        material=self.material, obj=self.id, tag="person")
        head = Cylinder(center_m=self.waypoints[0], radius_m=0.1, z0_m=self.height_m - 0.25, z1_m=self.height_m,
                        material="skin", obj=self.id, tag="person")
        world.add(body, head)
        self.prims = [body, head]
        pts = np.asarray(self.waypoints, float)
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        self._pts, self._cum = pts, np.concatenate([[0.0], np.cumsum(seg)])

    def position(self, t_s: float) -> tuple[float, float]:
        total = self._cum[-1]
        d = max(0.0, t_s - self.wait_s) * self.speed_mps
        if total <= 0:
            return tuple(self._pts[0])
        if self.loop:
            d = d % (2 * total)
            if d > total:
                d = 2 * total - d
        else:
            d = min(d, total)
        x = np.interp(d, self._cum, self._pts[:, 0])
        y = np.interp(d, self._cum, self._pts[:, 1])
        return float(x), float(y)

    def update(self, t_s: float) -> None:
        x, y = self.position(t_s)
        # Walking people bob too (~3 cm at ~2 Hz).
        phase0 = sum(ord(c) for c in self.id) % 7  # stable across processes (str hash is salted)
        bob = 0.015 * math.cos(2 * math.pi * 1.9 * t_s + phase0) if self.speed_mps > 0 else 0.0
        for p in self.prims:
            p.center_m = (x, y)
        self.prims[0].z1_m = self.height_m - 0.25 + bob
        self.prims[1].z0_m = self.height_m - 0.25 + bob
        self.prims[1].z1_m = self.height_m + bob

    def hazard(self) -> HazardSpec:
        x, y = self.prims[0].center_m
        return HazardSpec(self.id, "obstacle", "person", self.height_m, self.id, circle_m=(x, y, self.radius_m))


@dataclass
class Scene:
    """What a builder returns: the world, the walker's route and the moving things."""

    name: str
    world: World
    legs: list[Leg]
    start_xy: tuple[float, float] = (0.0, 0.0)
    start_heading_deg: float = 90.0
    start_delay_s: float = 1.0
    people: list[Person] = field(default_factory=list)
    traffic: Any = None  # traffic.Traffic or None
    ground_z_m: float = 0.0
    ground_steps: list[tuple[float, float, float]] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    def update(self, t_s: float) -> None:
        for p in self.people:
            p.update(t_s)
        if self.traffic is not None:
            self.traffic.update(t_s)


@dataclass
class ScenarioSpec:
    name: str
    doc: str
    defaults: dict[str, Any]
    build: Callable[[int, dict[str, Any]], Scene]


def _rng(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng([int(seed), sum(ord(c) * (i + 1) for i, c in enumerate(name))])


def _add_people_in_corridor(world: World, rng, n: int, x_c: float, width: float, y0: float, y1: float,
                            people: list[Person], towards: bool = True) -> None:
    for k in range(n):
        # Keep clear of the walker's line: body radius + the walker's shoulder (~0.25 m each).
        side = 1.0 if k % 2 == 0 else -1.0
        x = x_c + side * float(rng.uniform(0.55, max(0.56, width / 2 - 0.25)))
        ya = rng.uniform(y0 + 8, y1)
        yb = y0 + rng.uniform(0, 4)
        pts = [(x, ya), (x, yb)] if towards else [(x, yb), (x, ya)]
        person = Person(f"person{len(people)}", pts, rng.uniform(0.9, 1.4), rng.uniform(1.55, 1.9),
                        rng.uniform(0.18, 0.25), wait_s=rng.uniform(0, 10),
                        material=PERSON_MATERIALS[int(rng.integers(len(PERSON_MATERIALS)))])
        person.build(world)
        people.append(person)


# ---------------------------------------------------------------------------------------------
# corridor
# ---------------------------------------------------------------------------------------------


def build_corridor(seed: int, p: dict[str, Any]) -> Scene:
    """A long straight indoor corridor (textured walls, some blank segments, light pools),
    walked end to end at constant speed, optionally with people coming the other way."""
    rng = _rng(seed, "corridor")
    world = World(seed, lighting=Lighting(pools_period_m=float(rng.uniform(2.5, 4.0)), pools_depth=0.3,
                                          gain=p["light_gain"]))
    length = float(p["length_m"])
    width = float(p["width_m"]) if p["width_m"] else float(rng.uniform(1.6, 2.6))
    height = float(rng.uniform(2.5, 3.2))
    seg = 4.0
    floor = str(rng.choice(["floor_tiles", "floor_noise", "carpet"]))
    # Wall segments: bricks, textured, blank (texture-poor) with probability blank_frac.
    add_corridor(world, length + 6.0, width, height, floor_material=floor, segment_m=seg, y0_m=-3.0,
                 wall_material=["wall_noise", "wall_bricks"], rng=rng, blank_frac=float(p["blank_frac"]))
    # Posters / doors: thin boxes on the walls (features, and depth relief for the wall method).
    for k in range(int(length / 5)):
        side = rng.choice([-1, 1])
        yc = rng.uniform(0, length)
        x = side * (width / 2 - 0.005)
        w_ = rng.uniform(0.4, 1.0)
        world.add(Quad(center_m=(x, yc, rng.uniform(1.0, 1.7)), size_m=(0.0, w_, rng.uniform(0.4, 0.9)),
                       normal=(-float(side), 0.0, 0.0), material=str(rng.choice(["board", "box_cardboard", "wall_bricks"])),
                       obj=f"poster{k}", tag="wall"))
    world.add_hazard(HazardSpec("wall_end", "wall", "wall", height, "wallEnd",
                                footprint_m=rect_footprint(-width / 2, width / 2, length + 3.0, length + 3.2)))
    world.add_hazard(HazardSpec("wall_left", "wall", "wall", height, "wallL",
                                footprint_m=rect_footprint(-width / 2 - 0.2, -width / 2, -3.0, length + 3.0)))
    world.add_hazard(HazardSpec("wall_right", "wall", "wall", height, "wallR",
                                footprint_m=rect_footprint(width / 2, width / 2 + 0.2, -3.0, length + 3.0)))
    people: list[Person] = []
    _add_people_in_corridor(world, rng, int(p["n_people"]), 0.0, width, 0.0, length, people)
    walk = max(1.0, length - 2.0)
    legs = [Leg("walk", walk), Leg("event", name="end")]
    return Scene("corridor", world, legs, (0.0, 0.0), 90.0, 1.0, people, info={"width_m": width})


# ---------------------------------------------------------------------------------------------
# Route helper: lays out legs and tracks where the walker's body will be
# ---------------------------------------------------------------------------------------------


class Course:
    """Build a route while knowing the nominal body position/heading after each leg (so hazards
    can be placed on the walking line ahead and the walker can stop in front of them)."""

    def __init__(self, x: float = 0.0, y: float = 0.0, heading_deg: float = 90.0, turn_radius_m: float = 0.8):
        self.x, self.y, self.psi = x, y, math.radians(heading_deg)
        self.r = turn_radius_m
        self.legs: list[Leg] = []
        self.s = 0.0

    @property
    def fwd(self):
        return math.cos(self.psi), math.sin(self.psi)

    def at(self, ahead_m: float, right_m: float = 0.0) -> tuple[float, float]:
        fx, fy = self.fwd
        return self.x + ahead_m * fx + right_m * fy, self.y + ahead_m * fy - right_m * fx

    def walk(self, d: float, speed_mps: float | None = None) -> "Course":
        if d <= 0:
            return self
        self.legs.append(Leg("walk", d, speed_mps=speed_mps))
        fx, fy = self.fwd
        self.x += d * fx
        self.y += d * fy
        self.s += d
        return self

    def turn(self, deg: float) -> "Course":
        """Turn while walking (raised-cosine heading change over r*|angle| of path, as Walker does)."""
        th = math.radians(deg)
        lt = self.r * abs(th)
        ss = np.linspace(0, 1, 401)
        psi = self.psi + th * (0.5 - 0.5 * np.cos(np.pi * ss))
        self.x += float(np.trapezoid(np.cos(psi), ss * lt))
        self.y += float(np.trapezoid(np.sin(psi), ss * lt))
        self.psi += th
        self.s += lt
        self.legs.append(Leg("turn", angle_deg=deg))
        return self

    def pivot(self, deg: float, duration_s: float = 2.0) -> "Course":
        self.legs.append(Leg("pivot", angle_deg=deg, duration_s=duration_s))
        self.psi += math.radians(deg)
        return self

    def stop(self, duration_s: float) -> "Course":
        self.legs.append(Leg("stop", duration_s=duration_s))
        return self

    def event(self, name: str) -> "Course":
        self.legs.append(Leg("event", name=name))
        return self

    def sidestep(self, right_m: float, length_m: float, angle_deg: float = 60.0) -> "Course":
        """Swerve sideways by ``right_m`` (+ right), walk ``length_m`` parallel, come back."""
        th = math.radians(angle_deg)
        lat_turns = 2 * self.r * (1 - math.cos(th))  # two raised-cosine turns ~ two arcs
        d = max(0.0, (abs(right_m) - lat_turns) / math.sin(th))
        sgn = -1.0 if right_m > 0 else 1.0  # right = negative (clockwise) turn
        self.turn(sgn * angle_deg).walk(d).turn(-sgn * angle_deg).walk(length_m)
        self.turn(-sgn * angle_deg).walk(d).turn(sgn * angle_deg)
        return self


def _floor_with_pits(world: World, x0: float, x1: float, y0: float, y1: float,
                     pits: list[tuple[float, float, float, float]], material: str, depth_m: float = 1.5) -> None:
    """Floor slabs (top z = 0) covering [x0,x1]x[y0,y1] except the pit rectangles (px0,px1,py0,py1)."""
    ys = sorted({y0, y1, *[v for p in pits for v in (p[2], p[3])]})
    k = 0
    for ya, yb in zip(ys[:-1], ys[1:]):
        if yb - ya < 1e-6:
            continue
        inside = [p for p in pits if p[2] <= ya + 1e-9 and p[3] >= yb - 1e-9]
        xs = [x0]
        for p in sorted(inside):
            xs += [p[0], p[1]]
        xs.append(x1)
        for xa, xb in zip(xs[0::2], xs[1::2]):
            if xb - xa > 1e-6:
                world.add(Box.from_bounds(xa, xb, ya, yb, -depth_m, 0.0, material=material, obj=f"floor{k}", tag="floor"))
                k += 1


def _building_wall(world: World, rng, x: float, y0: float, y1: float, height: float, facing: int, obj: str,
                   bend_deg: float = 0.0) -> None:
    """A facade along y at x (facing +1 = its face looks east) with windows and doors.

    ``bend_deg`` > 0: the facade is a row of buildings 6-15 m long, each turned about its own
    centre on the line by up to that angle (a street whose buildings are not all parallel, the
    case a heading-from-walls method must survive); 0: one straight facade (the default, and
    the same random draws as before)."""
    thick = 0.3
    mat = str(rng.choice(["wall_bricks", "wall_noise", "wall_bricks"]))
    if bend_deg <= 0.0:
        segments = [(y0, y1, 0.0)]
    else:
        seg_rng = np.random.default_rng([int(rng.integers(1 << 31)), 7])  # own draws: the rest of the scene stays
        segments, y = [], y0
        while y < y1:
            length = float(seg_rng.uniform(6.0, 15.0))
            segments.append((y, min(y1, y + length), float(seg_rng.uniform(-bend_deg, bend_deg))))
            y += length
    for s0, s1, yaw in segments:
        a = math.radians(yaw)
        along = np.array([-math.sin(a), math.cos(a)])  # the segment's +y, turned by yaw
        out = np.array([math.cos(a), math.sin(a)])  # the segment's +x
        mid = np.array([x, (s0 + s1) / 2])

        def at(s_m: float, off_m: float) -> tuple[float, float]:
            p = mid + along * (s_m - (s0 + s1) / 2) + out * off_m
            return float(p[0]), float(p[1])

        cx, cy = at((s0 + s1) / 2, -facing * thick / 2)
        world.add(Box(center_m=(cx, cy, height / 2), size_m=(thick, s1 - s0, height), material=mat, obj=obj,
                      tag="wall", yaw_deg=yaw))
        y = s0 + rng.uniform(0.5, 2.0)
        while y < s1 - 1.5:
            w_ = rng.uniform(0.8, 1.6)
            wx, wy = at(y + w_ / 2, facing * 0.005)
            if rng.random() < 0.3:  # door: dark recess from the ground
                world.add(Box(center_m=(wx, wy, 1.05), size_m=(0.02, w_, 2.1), material="box_dark", obj=obj,
                              tag="wall", yaw_deg=yaw))
            else:
                world.add(Box(center_m=(wx, wy, 1.7), size_m=(0.02, w_, 1.2), material="glass", obj=obj, tag="wall",
                              yaw_deg=yaw))
            y += w_ + rng.uniform(1.0, 3.0)


# ---------------------------------------------------------------------------------------------
# turns: a ring corridor walked around (closed loop)
# ---------------------------------------------------------------------------------------------


def build_turns(seed: int, p: dict[str, Any]) -> Scene:
    """A square ring corridor around a central block: the walker goes round it (90-degree corners,
    left or right by seed), laps until the duration ends; the start point is revisited (loop closure)."""
    rng = _rng(seed, "turns")
    world = World(seed, lighting=Lighting(pools_period_m=float(rng.uniform(2.5, 4.0)), gain=p["light_gain"]))
    side = float(p["side_m"]) if p["side_m"] else float(rng.uniform(8.0, 14.0))
    width = float(rng.uniform(1.8, 2.6))
    height = float(rng.uniform(2.5, 3.0))
    left = bool(rng.random() < 0.5) if p["direction"] == "random" else p["direction"] == "left"
    floor = str(rng.choice(["floor_tiles", "floor_noise", "carpet"]))
    world.add(Plane(z_m=0.0, material=floor, obj="floor", tag="floor"))
    half_in = side / 2 - width / 2  # inner block half size
    half_out = side / 2 + width / 2
    mats = ["wall_noise", "wall_bricks"]
    # Inner block split into its 4 faces, outer walls 4 boxes; each with a random material.
    for k, (cx, cy, sx, sy) in enumerate([(0, 0, 2 * half_in, 2 * half_in)]):
        world.add(Box(center_m=(cx, cy, height / 2), size_m=(sx, sy, height),
                      material=str(rng.choice(mats)), obj="inner", tag="wall"))
    t = 0.2
    for k, (cx, cy, sx, sy) in enumerate([(0, half_out + t / 2, 2 * half_out + 2 * t, t),
                                          (0, -half_out - t / 2, 2 * half_out + 2 * t, t),
                                          (half_out + t / 2, 0, t, 2 * half_out),
                                          (-half_out - t / 2, 0, t, 2 * half_out)]):
        m = "wall_blank" if rng.random() < p["blank_frac"] else str(rng.choice(mats))
        world.add(Box(center_m=(cx, cy, height / 2), size_m=(sx, sy, height), material=m, obj=f"outer{k}", tag="wall"))
    world.add(Box(center_m=(0, 0, height + 0.05), size_m=(2 * half_out + 0.4, 2 * half_out + 0.4, 0.1),
                  material="ceiling", obj="ceiling", tag="ceiling"))
    for k in range(int(p["n_pillars"])):
        # Posters on the inner block faces.
        face = int(rng.integers(4))
        off = float(rng.uniform(-half_in + 0.6, half_in - 0.6))
        pos = [(off, half_in + 0.01), (off, -half_in - 0.01), (half_in + 0.01, off), (-half_in - 0.01, off)][face]
        size = (rng.uniform(0.4, 1.0), 0.02, rng.uniform(0.4, 0.8)) if face < 2 else (0.02, rng.uniform(0.4, 1.0), rng.uniform(0.4, 0.8))
        world.add(Box(center_m=(pos[0], pos[1], rng.uniform(1.0, 1.8)), size_m=size, material="board", obj=f"poster{k}",
                      tag="wall"))
    # Start on the south side, heading east (left turns: counter-clockwise) or west (right turns).
    mid = side / 2
    r = 0.8
    course = Course(0.0, -mid, 0.0 if left else 180.0, r)
    straight = side - 2 * r * 0.94  # leg between corner turns (turn covers ~r in both axes)
    course.walk(mid - r * 0.94)
    laps = 0
    while laps < int(p["laps"]):
        for _ in range(4):
            course.turn(90.0 if left else -90.0).walk(straight)
        laps += 1
    legs = course.legs
    people: list[Person] = []
    return Scene("turns", world, legs, (0.0, -mid), 0.0 if left else 180.0, 1.0, people,
                 info={"side_m": side, "width_m": width, "left": left})


# ---------------------------------------------------------------------------------------------
# stops: standing still for long periods while people move around
# ---------------------------------------------------------------------------------------------


def build_stops(seed: int, p: dict[str, Any]) -> Scene:
    """A wide hall: the walker alternates standing still (8-15 s) and short walks, while people
    cross in front of the camera and walk towards/away (odometry must report no motion)."""
    rng = _rng(seed, "stops")
    world = World(seed, lighting=Lighting(pools_period_m=3.0, gain=p["light_gain"]))
    width = float(rng.uniform(5.0, 8.0))
    length = float(p["length_m"])
    add_corridor(world, length, width, 3.2, floor_material=str(rng.choice(["floor_tiles", "floor_noise"])),
                 segment_m=6.0, y0_m=-3.0, wall_material=["wall_noise", "wall_bricks"], rng=rng, blank_frac=0.1)
    course = Course(0.0, 0.0, 90.0)
    while course.y < length - 12:
        dur = float(rng.uniform(8.0, 15.0))
        course.stop(dur)
        course.walk(float(rng.uniform(2.0, 4.0)))
    # Where and when the walker stands (to send people across in front of it, never through it).
    from services.capture.sim.motion import Walker

    probe = Walker(course.legs, float(p.get("_duration_s", 120.0)), seed=seed, start_delay_s=2.0)
    windows = []
    starts = [t for t, n in probe.events if n == "stop_start"]
    ends = [t for t, n in probe.events if n == "stop_end"]
    for t0, t1 in zip(starts, ends):
        windows.append((t0, t1, probe.sample("s", t0)))
    people: list[Person] = []
    for k in range(int(p["n_people"])):
        if windows and rng.random() < 0.65:  # crossing the view left <-> right during a stop
            t0, t1, y_stop = windows[int(rng.integers(len(windows)))]
            y = y_stop + float(rng.uniform(1.8, 6.0))
            v = float(rng.uniform(0.8, 1.4))
            span = width - 0.8
            wait = float(rng.uniform(t0, max(t0, t1 - span / v)))
            dirn = 1 if rng.random() < 0.5 else -1
            pts = [(-dirn * span / 2, y), (dirn * span / 2, y)]
            loop = False
        else:  # coming towards / going away, off the walker's line
            x = float(rng.choice([-1, 1]) * rng.uniform(0.8, width / 2 - 0.4))
            y = float(rng.uniform(2.0, 12.0))
            pts = [(x, y + 10), (x, 1.0)]
            v, wait, loop = float(rng.uniform(0.8, 1.4)), float(rng.uniform(0, 6)), True
        person = Person(f"person{k}", pts, v, float(rng.uniform(1.55, 1.9)), wait_s=wait, loop=loop,
                        material=PERSON_MATERIALS[k % 3])
        person.build(world)
        people.append(person)
    return Scene("stops", world, course.legs, (0.0, 0.0), 90.0, 2.0, people, info={"width_m": width})


# ---------------------------------------------------------------------------------------------
# crowd: pedestrian zone with many people towards and across
# ---------------------------------------------------------------------------------------------


def build_crowd(seed: int, p: dict[str, Any]) -> Scene:
    """A pedestrian street (building facades both sides, sky): people walk towards the user (off
    its line) and across in front of it; the walker goes straight ahead."""
    rng = _rng(seed, "crowd")
    world = World(seed, lighting=Lighting(direction=(0.4, -0.3, 0.85), ambient=0.5, diffuse=0.6, sky=True,
                                          gain=p["light_gain"]))
    width = float(rng.uniform(5.0, 9.0))
    length = float(p["length_m"])
    world.add(Plane(z_m=0.0, material="pavement", obj="floor", tag="floor"))
    bend = float(p["facade_bend_deg"])
    _building_wall(world, rng, -width / 2, -5.0, length + 10, float(rng.uniform(6, 12)), 1, "wallL", bend)
    _building_wall(world, rng, width / 2, -5.0, length + 10, float(rng.uniform(6, 12)), -1, "wallR", bend)
    speed = 1.1
    people: list[Person] = []
    for k in range(int(p["n_people"])):
        h = float(rng.uniform(1.5, 1.95))
        if rng.random() < 0.5:
            x = float(rng.choice([-1, 1]) * rng.uniform(0.7, width / 2 - 0.4))
            y_start = float(rng.uniform(6, length + 5))
            pts = [(x, y_start), (x, -3.0)]
            person = Person(f"person{k}", pts, float(rng.uniform(0.9, 1.5)), h, wait_s=float(rng.uniform(0, 20)),
                            loop=True, material=PERSON_MATERIALS[k % 3])
        else:
            y = float(rng.uniform(4, length))
            t_walker = 1.0 + y / speed  # when the walker passes y
            v = float(rng.uniform(0.9, 1.4))
            dirn = 1 if rng.random() < 0.5 else -1
            # Time of crossing the walker's line at least 2 s away from the walker's passage.
            t_cross = t_walker + float(rng.choice([-1, 1]) * rng.uniform(2.5, 8.0))
            wait = max(0.0, t_cross - (width / 2 - 0.4) / v)
            pts = [(-dirn * (width / 2 - 0.4), y), (dirn * (width / 2 - 0.4), y)]
            person = Person(f"person{k}", pts, v, h, wait_s=wait, loop=False, material=PERSON_MATERIALS[k % 3])
        person.build(world)
        people.append(person)
    course = Course(0.0, 0.0, 90.0).walk(length - 1.0).event("end")
    return Scene("crowd", world, course.legs, (0.0, 0.0), 90.0, 1.0, people, info={"width_m": width})


# ---------------------------------------------------------------------------------------------
# hazards: a course of obstacles, an overhang, stairs down and a curb
# ---------------------------------------------------------------------------------------------


def build_hazards(seed: int, p: dict[str, Any]) -> Scene:
    """A straight course with hazards on the walking line in seeded order and sizes: boxes, a pole,
    a standing person, a head-level overhang (free space under it), stairs down; a kerb (drop-off)
    ends it. The walker approaches each one, stops at a seeded distance (0.7-1.6 m), then steps
    round it (or pivots past the stairwell); at the end it stands at the kerb."""
    rng = _rng(seed, "hazards")
    outdoor = bool(p["outdoor"])
    world = World(seed, lighting=Lighting(sky=outdoor, pools_period_m=0.0 if outdoor else 3.0, gain=p["light_gain"]))
    width = float(rng.uniform(6.0, 9.0))
    floor_mat = "pavement" if outdoor else str(rng.choice(["floor_tiles", "floor_noise"]))
    kinds = ["box", "pole", "person", "overhang", "box", "stairs"]
    order = [kinds[i] for i in rng.permutation(len(kinds))]
    course = Course(0.0, 0.0, 90.0)
    pits: list[tuple[float, float, float, float]] = []
    people: list[Person] = []
    course.walk(float(rng.uniform(1.5, 3.0)))
    for k, kind in enumerate(order):
        approach = float(rng.uniform(3.0, 5.0))
        # Distance from the body to the hazard when stopping; under an overhang or next to a
        # stairwell the swerve needs more room before the walker is clear of it.
        stop_at = float(rng.uniform(1.3, 1.8) if kind in ("overhang", "stairs") else rng.uniform(0.7, 1.6))
        y_h = course.y + approach + stop_at + 0.1  # nearest face of the hazard (camera ~0.1 ahead of the body)
        hid = f"{kind}{k}"
        if kind == "box":
            sx, sy, sz = rng.uniform(0.4, 1.0), rng.uniform(0.3, 0.8), rng.uniform(0.3, 1.1)
            world.add(Box.from_bounds(-sx / 2, sx / 2, y_h, y_h + sy, 0, sz, material=str(rng.choice(["box_cardboard", "box_dark"])),
                                      obj=hid, tag="obstacle"))
            world.add_hazard(HazardSpec(hid, "obstacle", "box", float(sz), hid,
                                        footprint_m=rect_footprint(-sx / 2, sx / 2, y_h, y_h + sy)))
            depth_len = sy
        elif kind == "pole":
            r = float(rng.uniform(0.03, 0.12))
            world.add(Cylinder(center_m=(0.0, y_h + r), radius_m=r, z0_m=0, z1_m=float(rng.uniform(1.0, 3.0)),
                               material=str(rng.choice(["pole_metal", "pole_yellow"])), obj=hid, tag="obstacle"))
            world.add_hazard(HazardSpec(hid, "obstacle", "pole", world.prims[-1].z1_m, hid, circle_m=(0.0, y_h + r, r)))
            depth_len = 2 * r
        elif kind == "person":
            person = Person(hid, [(0.0, y_h + 0.22)], 0.0, float(rng.uniform(1.55, 1.9)), 0.22,
                            material=PERSON_MATERIALS[k % 3])
            person.build(world)
            people.append(person)
            depth_len = 0.44
        elif kind == "overhang":
            bottom = float(rng.uniform(1.2, 1.9))
            sx, sy = rng.uniform(1.0, 2.0), rng.uniform(0.3, 1.0)
            world.add(Box.from_bounds(-sx / 2, sx / 2, y_h, y_h + sy, bottom, bottom + 0.08, material="board",
                                      obj=hid, tag="overhang"))
            # Two thin supports at the sides, out of the walking line.
            for sgn in (-1, 1):
                world.add(Cylinder(center_m=(sgn * (sx / 2 + 0.05), y_h + sy / 2), radius_m=0.03, z0_m=0,
                                   z1_m=bottom + 0.08, material="pole_metal", obj=hid + "_post", tag="obstacle"))
            world.add_hazard(HazardSpec(hid, "overhang", "overhang", bottom, hid,
                                        footprint_m=rect_footprint(-sx / 2, sx / 2, y_h, y_h + sy)))
            depth_len = sy
        else:  # stairs down in a pit
            n = int(rng.integers(3, 7))
            tread, riser = 0.3, float(rng.uniform(0.15, 0.19))
            sw = float(rng.uniform(1.2, 2.0))
            plen = n * tread + 1.5
            pits.append((-sw / 2, sw / 2, y_h, y_h + plen))
            for j in range(n):
                top = -(j + 1) * riser
                world.add(Box.from_bounds(-sw / 2, sw / 2, y_h + j * tread, y_h + (j + 1) * tread, top - 0.3, top,
                                          material="stairs", obj=hid, tag="stairs"))
            world.add(Box.from_bounds(-sw / 2, sw / 2, y_h + n * tread, y_h + plen, -n * riser - 0.3, -n * riser,
                                      material="stairs", obj=hid, tag="stairs"))
            world.add_hazard(HazardSpec(hid, "drop_off", "stairs", n * riser, hid,
                                        footprint_m=rect_footprint(-sw / 2, sw / 2, y_h, y_h + plen)))
            depth_len = plen
        course.walk(approach).stop(float(rng.uniform(1.0, 2.5))).event(f"stopped_at_{hid}")
        # Go round: lateral clearance from the hazard's half width + 0.6 m.
        half_w = {"box": 0.5, "pole": 0.15, "person": 0.25, "overhang": 1.0, "stairs": 1.0}[kind]
        side = 1.0 if rng.random() < 0.5 else -1.0
        course.sidestep(side * (half_w + 0.7), depth_len + 0.6 + stop_at)
    # Final kerb: the floor ends, a street 0.15 m lower beyond.
    y_kerb = course.y + float(rng.uniform(3.0, 5.0)) + 0.1
    curb = float(rng.uniform(0.1, 0.2))
    _floor_with_pits(world, -width / 2, width / 2, -3.0, y_kerb, pits, floor_mat)
    world.add(Plane(z_m=-curb, material="asphalt" if outdoor else "floor_noise", obj="street", tag="floor"))
    world.add_hazard(HazardSpec("kerb", "drop_off", "curb", curb, "street",
                                footprint_m=rect_footprint(-width / 2, width / 2, y_kerb, y_kerb + 6.0)))
    stop_at = float(rng.uniform(0.5, 1.0))
    course.walk(max(0.5, y_kerb - course.y - stop_at - 0.1)).event("at_kerb").stop(1e4)
    if not outdoor:
        world.add(Box.from_bounds(-width / 2 - 0.2, width / 2 + 0.2, -3.0, y_kerb + 6.0, 3.0, 3.1, material="ceiling",
                                  obj="ceiling", tag="ceiling"))
        for x in (-width / 2 - 0.1, width / 2 + 0.1):
            world.add(Box(center_m=(x, (y_kerb - 3.0) / 2, 1.5), size_m=(0.2, y_kerb + 3.0, 3.0),
                          material=str(rng.choice(["wall_noise", "wall_bricks"])), obj="wall_side", tag="wall"))
    return Scene("hazards", world, course.legs, (0.0, 0.0), 90.0, 1.0, people, info={"order": order, "y_kerb_m": y_kerb})


# ---------------------------------------------------------------------------------------------
# street: sidewalk with poles, bins, overhangs, facades, a kerb at the end of the block
# ---------------------------------------------------------------------------------------------


def build_street(seed: int, p: dict[str, Any]) -> Scene:
    """A sidewalk along a street: building facade on the left (windows, doors), kerb on the right
    dropping to the road (parked cars), lamp posts and sign poles near the kerb, bins and boxes,
    awnings/signs at head height (the walker steps round those on its line), pedestrians; the block
    ends with a kerb down to a side street, where the walker stops."""
    rng = _rng(seed, "street")
    world = World(seed, lighting=Lighting(direction=(0.5, -0.2, 0.8), ambient=0.5, diffuse=0.6, sky=True,
                                          gain=p["light_gain"]))
    walk_w = float(rng.uniform(2.5, 4.0))
    block = float(p["length_m"])
    curb = float(rng.uniform(0.1, 0.18))
    x_wall = -walk_w * 0.45
    x_kerb = walk_w * 0.55
    _building_wall(world, rng, x_wall, -5.0, block + 15.0, float(rng.uniform(6, 15)), 1, "facade",
                   float(p["facade_bend_deg"]))
    # Sidewalk slab ending at the cross street, street below.
    world.add(Box.from_bounds(x_wall - 0.5, x_kerb, -5.0, block, -0.5, 0.0, material="pavement", obj="sidewalk", tag="floor"))
    world.add(Box.from_bounds(x_wall - 0.5, x_kerb, block + 8.0, block + 30.0, -0.5, 0.0, material="pavement",
                              obj="sidewalk2", tag="floor"))
    world.add(Plane(z_m=-curb, material="asphalt", obj="street", tag="floor"))
    world.add_hazard(HazardSpec("kerb_side", "drop_off", "curb", curb, "street",
                                footprint_m=rect_footprint(x_kerb, x_kerb + 8.0, -5.0, block + 30.0)))
    world.add_hazard(HazardSpec("kerb_end", "drop_off", "curb", curb, "street",
                                footprint_m=rect_footprint(x_wall, x_kerb, block, block + 8.0)))
    world.add_hazard(HazardSpec("facade", "wall", "wall", 6.0, "facade",
                                footprint_m=rect_footprint(x_wall - 0.3, x_wall, -5.0, block + 15.0)))
    # Parked cars along the kerb.
    y = float(rng.uniform(0, 6))
    k = 0
    while y < block - 3:
        if rng.random() < 0.6:
            L = float(rng.uniform(4.0, 4.8))
            from services.capture.sim.traffic import Vehicle

            v = Vehicle(f"parked{k}", "car", 0, 1, 0.0, 0.0, x_kerb + 1.3, -curb, L, 1.8, 1.5,
                        str(rng.choice(["car_red", "car_blue", "car_white", "car_black", "car_silver"])))
            v.build(world)
            # Parked along y: rotate parts by laying them out along +y.
            for prim in v.prims:
                cx, cy, cz = prim.center_m
                prim.center_m = (x_kerb + 1.3 + cy, y + L / 2 + cx, cz)
                sx, sy, sz = prim.size_m
                prim.size_m = (sy, sx, sz)
                prim.tag = "vehicle"
            y += L + float(rng.uniform(0.8, 3.0))
            k += 1
        else:
            y += float(rng.uniform(3, 8))
    course = Course(0.0, 0.0, 90.0)
    people: list[Person] = []
    n_items = int(p["n_items"])
    y_next = float(rng.uniform(4, 7))
    k = 0
    while y_next < block - 6 and k < n_items:
        kind = str(rng.choice(["pole_kerb", "pole_line", "bin_wall", "box_line", "overhang", "sign_kerb"]))
        hid = f"{kind}{k}"
        if kind in ("pole_kerb", "sign_kerb"):
            r = 0.1 if kind == "pole_kerb" else 0.035
            x = x_kerb - 0.35
            world.add(Cylinder(center_m=(x, y_next), radius_m=r, z0_m=0, z1_m=4.0 if kind == "pole_kerb" else 2.6,
                               material=str(rng.choice(["pole_metal", "pole_yellow"])), obj=hid, tag="obstacle"))
            if kind == "sign_kerb":
                world.add(Box(center_m=(x, y_next, 2.3), size_m=(0.6, 0.03, 0.6), material="board", obj=hid, tag="obstacle"))
            world.add_hazard(HazardSpec(hid, "obstacle", "pole", 2.6, hid, circle_m=(x, y_next, r)))
            y_next += float(rng.uniform(3, 7))
        elif kind == "bin_wall":
            sx, sy, sz = rng.uniform(0.4, 0.7), rng.uniform(0.4, 0.7), rng.uniform(0.6, 1.1)
            world.add(Box.from_bounds(x_wall, x_wall + sx, y_next, y_next + sy, 0, sz, material="box_dark", obj=hid))
            world.add_hazard(HazardSpec(hid, "obstacle", "box", float(sz), hid,
                                        footprint_m=rect_footprint(x_wall, x_wall + sx, y_next, y_next + sy)))
            y_next += float(rng.uniform(3, 7))
        else:
            # On the walking line: walk up to it, stop, step round.
            approach_to = y_next - course.y
            stop_at = float(rng.uniform(1.3, 1.8) if kind == "overhang" else rng.uniform(0.8, 1.6))
            if approach_to - stop_at < 1.0:
                y_next += 2.0
                continue
            course.walk(approach_to - stop_at - 0.1).stop(float(rng.uniform(0.5, 1.5)))
            if kind == "pole_line":
                r = float(rng.uniform(0.04, 0.1))
                world.add(Cylinder(center_m=(0.0, y_next + r), radius_m=r, z0_m=0, z1_m=float(rng.uniform(1.0, 2.5)),
                                   material="pole_yellow", obj=hid))
                world.add_hazard(HazardSpec(hid, "obstacle", "pole", world.prims[-1].z1_m, hid, circle_m=(0.0, y_next + r, r)))
                size_y, half_w = 2 * r, 0.15
            elif kind == "box_line":
                sx, sy, sz = rng.uniform(0.4, 0.9), rng.uniform(0.3, 0.7), rng.uniform(0.3, 1.0)
                world.add(Box.from_bounds(-sx / 2, sx / 2, y_next, y_next + sy, 0, sz, material="box_cardboard", obj=hid))
                world.add_hazard(HazardSpec(hid, "obstacle", "box", float(sz), hid,
                                            footprint_m=rect_footprint(-sx / 2, sx / 2, y_next, y_next + sy)))
                size_y, half_w = sy, sx / 2
            else:  # awning / sign board from the facade at head height
                bottom = float(rng.uniform(1.2, 1.9))
                sx, sy = 0.45 * walk_w + 0.6, float(rng.uniform(0.4, 1.2))
                world.add(Box.from_bounds(x_wall, x_wall + sx, y_next, y_next + sy, bottom, bottom + 0.1, material="board",
                                          obj=hid, tag="overhang"))
                world.add_hazard(HazardSpec(hid, "overhang", "overhang", bottom, hid,
                                            footprint_m=rect_footprint(x_wall, x_wall + sx, y_next, y_next + sy)))
                size_y, half_w = sy, (x_wall + sx) + 0.1
            side = 1.0 if kind == "overhang" else (1.0 if rng.random() < 0.5 else -1.0)
            lateral = (half_w + 0.6) if kind != "overhang" else (x_wall + sx + 0.45)
            lateral = min(lateral, x_kerb - 0.5) if side > 0 else lateral
            course.sidestep(side * lateral, size_y + stop_at + 0.4)
            y_next = course.y + float(rng.uniform(4, 8))
        k += 1
    course.walk(max(0.5, block - course.y - 0.8)).event("at_kerb").stop(1e4)
    # Pedestrians coming the other way; they do not avoid the walker, so each one's start time is
    # drawn until it never comes within 0.7 m of the walker's path (or the person is left out).
    from services.capture.sim.motion import Walker

    duration = float(p.get("_duration_s", 120.0))
    probe = Walker(course.legs, duration, seed=seed, start_delay_s=1.0)
    step = max(1, int(0.1 * 1000))
    wx, wy, wt = probe.p_wc[::step, 0], probe.p_wc[::step, 1], probe.t[::step]
    for j in range(int(p["n_people"])):
        x = float(rng.uniform(0.5, x_kerb - 0.6))
        v = float(rng.uniform(0.9, 1.4))
        for _try in range(20):
            wait = float(rng.uniform(0, max(1.0, duration - 10)))
            py = block - np.clip((wt - wait) * v, 0, block + 3.0)
            if np.min(np.hypot(wx - x, wy - py)) > 0.7:
                person = Person(f"person{j}", [(x, block), (x, -3.0)], v, float(rng.uniform(1.55, 1.9)), wait_s=wait,
                                loop=False, material=PERSON_MATERIALS[j % 3])
                person.build(world)
                people.append(person)
                break
    return Scene("street", world, course.legs, (0.0, 0.0), 90.0, 1.0, people,
                 info={"sidewalk_width_m": walk_w, "x_kerb_m": x_kerb, "curb_m": curb})


# ---------------------------------------------------------------------------------------------
# crossing: walk to a kerb, wait for a gap, cross the road
# ---------------------------------------------------------------------------------------------


#: ``direction`` of a one-way road's traffic, as the user facing the road sees it (0: seeded).
#: Traffic from the right drives west (-x), from the left east (+x).
DIRECTIONS = {"random": 0, "from_left": 1, "from_right": -1}


def build_crossing(seed: int, p: dict[str, Any]) -> Scene:
    """The user walks north to a kerb (``at_kerb``) and stands facing a road running east-west with
    1-4 lanes of traffic (cars, trucks, buses, motorcycles, bicycles at seeded speeds and gaps).
    After a planned safe gap opens (no vehicle within 2 m of the crossing line for the crossing
    time + ``gap_margin_s``), the walker steps down and crosses at ``cross_speed_mps``
    (``crossing_start``), optionally veering off the line, and reaches the far kerb (``far_kerb``).
    Vehicle truth: boxes in the front and both side cameras, time to reach the user's line.

    Set-up parameters (0 / "random" / None: seeded): ``kerb_distance_m`` (walk to the kerb),
    ``lane_width_m``, ``one_way`` (every lane one direction) with ``direction`` ("from_left" /
    "from_right" as the user facing the road sees it), ``vehicles`` (a script replacing the random
    stream, see ``traffic.scripted_vehicles``). The walker steps off at ``wait_s`` after reaching
    the kerb whatever the traffic (a recording can not react), so scripts set the gap around it."""
    from services.capture.sim.traffic import Road, Traffic, generate_stream, scripted_vehicles

    rng = _rng(seed, "crossing")
    world = World(seed, lighting=Lighting(direction=(0.4, -0.3, 0.85), ambient=0.5, diffuse=0.6, sky=True,
                                          gain=p["light_gain"]))
    lanes = int(p["lanes"]) if p["lanes"] else int(rng.integers(1, 5))
    road = Road(y_near_m=float(rng.uniform(6.0, 10.0)), lanes=lanes, lane_width_m=float(rng.uniform(2.9, 3.5)),
                curb_height_m=float(rng.uniform(0.1, 0.17)), one_way_direction=1 if rng.random() < 0.5 else -1)
    # Explicit choices replace the seeded ones (drawn anyway, so other draws stay as they were).
    if p["kerb_distance_m"]:
        road.y_near_m = float(p["kerb_distance_m"])
    if p["lane_width_m"]:
        road.lane_width_m = float(p["lane_width_m"])
    road.one_way = bool(p["one_way"])
    if p["direction"] not in DIRECTIONS:
        raise ConfigError(f"sim crossing direction: expected one of {sorted(DIRECTIONS)}, got {p['direction']!r}")
    if DIRECTIONS[p["direction"]]:
        road.one_way_direction = DIRECTIONS[p["direction"]]
    curb = road.curb_height_m
    x_span = 200.0
    world.add(Box.from_bounds(-x_span, x_span, -10.0, road.y_near_m, -0.5, 0.0, material="pavement", obj="sidewalk", tag="floor"))
    world.add(Box.from_bounds(-x_span, x_span, road.y_far_m, road.y_far_m + 6.0, -0.5, 0.0, material="pavement",
                              obj="sidewalk_far", tag="floor"))
    world.add(Plane(z_m=-curb, material="asphalt", obj="road", tag="floor"))
    # Zebra stripes across the road at the crossing (x in [-1.5, 1.5]).
    if p["zebra"]:
        y = road.y_near_m + 0.3
        k = 0
        while y < road.y_far_m - 0.5:
            world.add(Box.from_bounds(-1.5, 1.5, y, y + 0.5, -curb, -curb + 0.004, material="zebra", obj="zebra", tag="floor"))
            y += 1.0
            k += 1
    # Buildings behind both sidewalks, a few lamp posts.
    _building_wall_x(world, rng, road.y_far_m + 6.0, -x_span, x_span, float(rng.uniform(6, 14)), "facade_far")
    _building_wall_x(world, rng, -10.0, -x_span, x_span, float(rng.uniform(6, 14)), "facade_near", facing=1)
    for k in range(8):
        x = float(rng.uniform(-40, 40))
        if abs(x) < 2.5:
            continue
        world.add(Cylinder(center_m=(x, road.y_near_m - 0.5), radius_m=0.1, z0_m=0.0, z1_m=5.0, material="pole_metal",
                           obj=f"lamp{k}", tag="obstacle"))
    world.add_hazard(HazardSpec("kerb", "drop_off", "curb", curb, "road",
                                footprint_m=rect_footprint(-x_span, x_span, road.y_near_m, road.y_far_m)))
    # Walker timeline.
    stop_before = float(rng.uniform(0.35, 0.6))
    approach = road.y_near_m - stop_before - 0.1
    speed = 1.1
    t_kerb = 1.0 + approach / speed + 1.2  # arrival (ramps included, roughly)
    wait = float(p["wait_s"]) if p["wait_s"] else float(rng.uniform(6.0, 14.0))
    cross_speed = float(p["cross_speed_mps"])
    cross_len = road.width_m + stop_before + 0.6
    t_cross_time = cross_len / cross_speed + 1.2
    t_start = t_kerb + wait
    gap = (t_start - 1.5, t_start + t_cross_time + float(p["gap_margin_s"]))
    until = float(p["traffic_until_s"]) if p["traffic_until_s"] else float(p.get("_duration_s", 120.0)) + 20.0
    vehicles = generate_stream(rng, road, 0.0, -20.0, until, gap, float(p["speed_kmh"]) / 3.6,
                               float(p["rate_per_lane_hz"]))
    if p["vehicles"] is not None:
        if not isinstance(p["vehicles"], list):
            raise ConfigError(f"sim crossing vehicles: expected a list of vehicle maps, got {p['vehicles']!r}")
        try:
            vehicles = scripted_vehicles(road, p["vehicles"])
        except (ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f"sim crossing vehicles: {exc}") from None
    for v in vehicles:
        v.build(world)
    traffic = Traffic(road, vehicles)
    course = Course(0.0, 0.0, 90.0)
    course.walk(approach, speed).event("at_kerb").stop(wait).event("crossing_start")
    veer = float(p["veer_deg"]) if p["veer_deg"] is not None else float(rng.uniform(-8.0, 8.0))
    s_kerb = approach
    if abs(veer) > 0.1:
        course.walk(stop_before + 1.0, cross_speed).turn(veer)
        course.walk(max(0.5, cross_len - stop_before - 1.0 - 0.8 * math.radians(abs(veer))), cross_speed)
    else:
        course.walk(cross_len, cross_speed)
    course.event("far_kerb").stop(1e4)
    steps = [(s_kerb + stop_before + 0.05, -curb, 0.35), (s_kerb + stop_before + road.width_m + 0.1, curb, 0.35)]
    return Scene("crossing", world, course.legs, (0.0, 0.0), 90.0, 1.0, [], traffic=traffic, ground_steps=steps,
                 info={"lanes": lanes, "road_width_m": road.width_m, "y_kerb_m": road.y_near_m,
                       # the planned gap of the random stream (scripted vehicles make their own)
                       "gap_s": list(gap) if p["vehicles"] is None else None,
                       "veer_deg": veer, "t_kerb_s": t_kerb, "t_crossing_start_s": t_start,
                       "one_way": road.one_way or lanes == 1,
                       "traffic_from": "left" if road.one_way_direction > 0 else "right"})


def _building_wall_x(world: World, rng, y: float, x0: float, x1: float, height: float, obj: str, facing: int = -1) -> None:
    thick = 0.3
    world.add(Box.from_bounds(x0, x1, y - (thick if facing > 0 else 0), y + (thick if facing < 0 else 0), 0, height,
                              material=str(rng.choice(["wall_bricks", "wall_noise"])), obj=obj, tag="wall"))
    x = x0 + 2
    while x < x1 - 2:
        if abs(x) < 60:
            w_ = float(rng.uniform(1.0, 2.0))
            world.add(Box.from_bounds(x, x + w_, y - 0.01 * facing - 0.01, y - 0.01 * facing + 0.01, 1.2, 2.4,
                                      material="glass", obj=obj, tag="wall"))
            x += w_ + float(rng.uniform(1.5, 4.0))
        else:
            x += 20


SCENARIOS: dict[str, ScenarioSpec] = {
    "corridor": ScenarioSpec("corridor", build_corridor.__doc__ or "", {
        "length_m": 60.0, "width_m": 0.0, "blank_frac": 0.15, "n_people": 1, "light_gain": 1.0,
    }, build_corridor),
    "turns": ScenarioSpec("turns", build_turns.__doc__ or "", {
        "side_m": 0.0, "direction": "random", "laps": 3, "blank_frac": 0.15, "n_pillars": 12, "light_gain": 1.0,
    }, build_turns),
    "stops": ScenarioSpec("stops", build_stops.__doc__ or "", {"length_m": 40.0, "n_people": 5, "light_gain": 1.0},
                          build_stops),
    "crowd": ScenarioSpec("crowd", build_crowd.__doc__ or "", {
        "length_m": 60.0, "n_people": 14, "light_gain": 1.0, "facade_bend_deg": 0.0}, build_crowd),
    "hazards": ScenarioSpec("hazards", build_hazards.__doc__ or "", {"outdoor": False, "light_gain": 1.0}, build_hazards),
    "street": ScenarioSpec("street", build_street.__doc__ or "", {
        "length_m": 60.0, "n_items": 10, "n_people": 3, "light_gain": 1.0, "facade_bend_deg": 0.0}, build_street),
    "crossing": ScenarioSpec("crossing", build_crossing.__doc__ or "", {
        "lanes": 0, "speed_kmh": 40.0, "rate_per_lane_hz": 0.25, "gap_margin_s": 3.0, "cross_speed_mps": 0.9,
        "veer_deg": None, "wait_s": 0.0, "zebra": True, "traffic_until_s": 0.0, "light_gain": 1.0,
        # 0 / "random" / None: seeded. one_way: every lane drives one direction (from ``direction``);
        # vehicles: a script replacing the random stream (traffic.scripted_vehicles).
        "kerb_distance_m": 0.0, "lane_width_m": 0.0, "one_way": False, "direction": "random", "vehicles": None,
    }, build_crossing),
}
