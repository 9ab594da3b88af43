"""Road recognition on the front camera and the choice of side camera (paper IX, pure).

A vehicle seen side-on (box wider than tall) moving across the front image means the user
faces a road. Cars moving right come from the user's left, so the LEFT webcam is enabled (and
vice versa); only one side camera runs at a time. With no such vehicle for
:attr:`RoadConfig.memory_s`, or when the user walked or turned away (odometry), the road is no
longer in view and the side camera is disabled.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Literal

SideCamera = Literal["left", "right", "none"]


@dataclass
class RoadConfig:
    #: Side-on vehicle: width / height at least this (a car side-on is ~2.5-3, head-on ~1.2).
    side_on_aspect: float = 1.4
    #: Moving across: centre speed at least this share of the box width per second.
    across_rel_per_s: float = 0.3
    #: Track age (frames) before its direction is trusted.
    min_track_frames: int = 3
    #: The road stays "in view" this long after the last crossing vehicle.
    memory_s: float = 30.0
    #: ... unless the user walked this far or turned this much since (odometry).
    #: (walking up to the kerb after seeing the road must not forget it: 15 m, not 3)
    forget_walk_m: float = 15.0
    forget_turn_deg: float = 45.0


@dataclass
class Sighting:
    t_s: float
    direction: str  # left_to_right | right_to_left
    track_id: int


@dataclass
class RoadState:
    road_in_view: bool
    wanted_camera: SideCamera
    two_way: bool
    left_to_right: int
    right_to_left: int
    reason: str


class RoadRecognizer:
    def __init__(self, cfg: RoadConfig | None = None) -> None:
        self.cfg = cfg or RoadConfig()
        self.sightings: deque[Sighting] = deque(maxlen=200)
        self._seen_ids: dict[int, str] = {}
        self.camera: SideCamera = "none"
        self._anchor: tuple[float, float, float] | None = None  # x, y, heading at last sighting

    def observe_front(self, t_s: float, tracks) -> None:
        """``tracks``: iterable of objects with track_id, box, velocity_px_s, age_frames, confirmed."""
        for tr in tracks:
            if not getattr(tr, "confirmed", True) or tr.age_frames < self.cfg.min_track_frames:
                continue
            x1, y1, x2, y2 = tr.box
            w, h = x2 - x1, max(1.0, y2 - y1)
            if w / h < self.cfg.side_on_aspect:
                continue
            vx = tr.velocity_px_s[0]
            if abs(vx) < self.cfg.across_rel_per_s * w:
                continue
            direction = "left_to_right" if vx > 0 else "right_to_left"
            self.sightings.append(Sighting(t_s, direction, tr.track_id))
            self._seen_ids[tr.track_id] = direction

    def observe_pose(self, x_m: float, y_m: float, heading_deg: float) -> None:
        """Forget the road when the user walked or turned away from where it was seen."""
        if self._anchor is None:
            return
        ax, ay, ah = self._anchor
        turn = abs((heading_deg - ah + 180) % 360 - 180)
        if math.hypot(x_m - ax, y_m - ay) > self.cfg.forget_walk_m or turn > self.cfg.forget_turn_deg:
            self.sightings.clear()
            self._anchor = None

    def anchor_pose(self, x_m: float, y_m: float, heading_deg: float) -> None:
        if self.sightings and self._anchor is None:
            self._anchor = (x_m, y_m, heading_deg)

    def state(self, t_s: float, hold: bool = False) -> RoadState:
        """The road state; ``hold`` keeps the current camera (during a crossing)."""
        recent = [s for s in self.sightings if t_s - s.t_s <= self.cfg.memory_s]
        ids_lr = {s.track_id for s in recent if s.direction == "left_to_right"}
        ids_rl = {s.track_id for s in recent if s.direction == "right_to_left"}
        n_lr, n_rl = len(ids_lr), len(ids_rl)
        if hold and self.camera != "none":
            return RoadState(True, self.camera, n_lr > 0 and n_rl > 0, n_lr, n_rl, "crossing: camera held")
        if not recent:
            self.camera = "none"
            return RoadState(False, "none", False, 0, 0, "no vehicle crossing the front view")
        if n_lr > n_rl or (n_lr == n_rl and self.camera == "left"):
            wanted: SideCamera = "left"
        else:
            wanted = "right"
        if self.camera != "none" and wanted != self.camera:
            # Hysteresis: switch only when the other direction clearly dominates.
            mine, other = (n_lr, n_rl) if self.camera == "left" else (n_rl, n_lr)
            if other < 2 * mine:
                wanted = self.camera
        self.camera = wanted
        src = "left" if wanted == "left" else "right"
        return RoadState(True, wanted, n_lr > 0 and n_rl > 0, n_lr, n_rl,
                         f"road: {n_lr} vehicles moving right, {n_rl} moving left; traffic from the {src}")
