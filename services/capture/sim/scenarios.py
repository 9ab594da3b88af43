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
from services.capture.sim.world import (Box, Cylinder, HazardSpec, Lighting, Plane, World, add_corridor,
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
        bob = 0.015 * math.cos(2 * math.pi * 1.9 * t_s + hash(self.id) % 7) if self.speed_mps > 0 else 0.0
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
        lane = rng.uniform(-0.3, 0.3) * width + (0.35 if k % 2 == 0 else -0.35)
        x = x_c + np.clip(lane, -width / 2 + 0.3, width / 2 - 0.3)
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
        x = side * (width / 2 - 0.01)
        w_ = rng.uniform(0.4, 1.0)
        world.add(Box(center_m=(x, yc, rng.uniform(1.0, 1.7)), size_m=(0.03, w_, rng.uniform(0.4, 0.9)),
                      material=str(rng.choice(["board", "box_cardboard", "wall_bricks"])), obj=f"poster{k}",
                      tag="wall"))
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


SCENARIOS: dict[str, ScenarioSpec] = {
    "corridor": ScenarioSpec("corridor", build_corridor.__doc__ or "", {
        "length_m": 60.0, "width_m": 0.0, "blank_frac": 0.15, "n_people": 1, "light_gain": 1.0,
    }, build_corridor),
}
