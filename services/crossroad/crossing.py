"""Following the user across the road (paper IX, last step; pure).

Started when the user walks off after CROSS. Progress is the odometry displacement projected on
the crossing direction (the direction of the first :attr:`CrossingConfig.direction_after_m`
metres walked; the horizontal plane of the odometry world frame is x-z, y down). It warns when
the heading drifts from the start heading or the user drifts sideways off the crossing line,
says "hurry" (past half way) or "go back" (not yet) when a vehicle would reach the margin
before the user is across, and reports the far side when the obstacles service sees the kerb up
ahead late in the crossing, or when the whole road width is covered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class CrossingConfig:
    direction_after_m: float = 0.8
    veer_heading_deg: float = 15.0
    veer_lateral_m: float = 0.75
    veer_persist_s: float = 0.8
    #: Kerb up: a low obstacle right ahead.
    kerb_min_height_m: float = 0.05
    kerb_max_height_m: float = 0.3
    kerb_max_distance_m: float = 1.5
    #: The kerb counts only after this share of the road is covered (a pothole rim is not a kerb).
    kerb_min_progress: float = 0.6
    #: No movement for this long after CROSSING started: the user did not go, back to deciding.
    start_timeout_s: float = 6.0
    #: How much earlier than the user's remaining time a vehicle must be to raise the alarm.
    alarm_margin_s: float = 1.0


@dataclass
class CrossingStatus:
    phase: str  # "waiting_start" | "crossing" | "arrived" | "abandoned"
    progress_m: float
    heading_error_deg: float | None
    lateral_m: float
    veer: str | None          # "left" | "right" | None
    alarm: str | None         # "hurry" | "go back" | None
    alarm_track_id: int | None
    time_left_s: float
    reason: str


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


class CrossingMonitor:
    def __init__(self, road_width_m: float, walking_speed_mps: float, cfg: CrossingConfig | None = None) -> None:
        self.cfg = cfg or CrossingConfig()
        self.road_width_m = road_width_m
        self.walking_speed_mps = walking_speed_mps
        self.start_t_s: float | None = None
        self.start_xz: tuple[float, float] | None = None
        self.start_heading_deg: float | None = None
        self.direction: tuple[float, float] | None = None
        self.progress_m = 0.0
        self.lateral_m = 0.0
        self.heading_error_deg: float | None = None
        self._veer_since: float | None = None
        self.phase = "waiting_start"
        self.kerb_seen = False

    def start(self, t_s: float, position_m, heading_deg: float | None) -> None:
        self.start_t_s = t_s
        self.start_xz = (float(position_m[0]), float(position_m[2]))
        self.start_heading_deg = heading_deg
        self.phase = "waiting_start"

    def update_pose(self, t_s: float, position_m, heading_deg: float | None) -> None:
        if self.start_xz is None:
            self.start(t_s, position_m, heading_deg)
            return
        dx = float(position_m[0]) - self.start_xz[0]
        dz = float(position_m[2]) - self.start_xz[1]
        dist = math.hypot(dx, dz)
        if self.direction is None:
            if dist >= self.cfg.direction_after_m:
                self.direction = (dx / dist, dz / dist)
                self.phase = "crossing"
            else:
                self.progress_m = dist
                return
        fx, fz = self.direction
        self.progress_m = dx * fx + dz * fz
        self.lateral_m = dx * fz - dz * fx  # + = to the right of the crossing line
        if heading_deg is not None and self.start_heading_deg is not None:
            self.heading_error_deg = _wrap_deg(heading_deg - self.start_heading_deg)
        off = abs(self.lateral_m) > self.cfg.veer_lateral_m or (
            self.heading_error_deg is not None and abs(self.heading_error_deg) > self.cfg.veer_heading_deg)
        if off:
            if self._veer_since is None:
                self._veer_since = t_s
        else:
            self._veer_since = None

    def update_obstacles(self, hazards) -> None:
        """``hazards``: objects with sector, kind, distance_m, height_m (obstacles service)."""
        if self.progress_m < self.cfg.kerb_min_progress * self.road_width_m:
            return
        for h in hazards:
            if (h.sector == "ahead" and h.kind == "obstacle" and h.distance_m <= self.cfg.kerb_max_distance_m
                    and self.cfg.kerb_min_height_m <= h.height_m <= self.cfg.kerb_max_height_m):
                self.kerb_seen = True

    def status(self, t_s: float, vehicle_times: list[tuple[int, float]]) -> CrossingStatus:
        """``vehicle_times``: (track id, lower bound of time to the margin) of approaching vehicles."""
        remaining_m = max(0.0, self.road_width_m - self.progress_m)
        time_left = remaining_m / self.walking_speed_mps
        if self.phase != "arrived" and (self.kerb_seen or self.progress_m >= self.road_width_m):
            self.phase = "arrived"
        if self.phase == "waiting_start" and self.start_t_s is not None and \
                t_s - self.start_t_s > self.cfg.start_timeout_s:
            self.phase = "abandoned"
        veer = None
        if self._veer_since is not None and t_s - self._veer_since >= self.cfg.veer_persist_s:
            if abs(self.lateral_m) > 0.2:
                veer = "right" if self.lateral_m > 0 else "left"
            elif self.heading_error_deg is not None:
                veer = "right" if self.heading_error_deg > 0 else "left"
        alarm, alarm_id = None, None
        if self.phase in ("crossing", "waiting_start"):
            for tid, t_low in vehicle_times:
                if t_low < time_left + self.cfg.alarm_margin_s:
                    # The shorter way out of the road: back to the kerb or on to the far side.
                    back_time = max(0.0, self.progress_m) / self.walking_speed_mps
                    alarm = "go back" if back_time < time_left else "hurry"
                    alarm_id = tid
                    break
        if self.phase == "arrived":
            reason = "far side reached (kerb up)" if self.kerb_seen else "far side reached (road width covered)"
        elif alarm:
            reason = f"vehicle {alarm_id} closes the gap: {alarm}"
        else:
            reason = f"crossing: {self.progress_m:.1f} of {self.road_width_m:.1f} m"
        return CrossingStatus(self.phase, self.progress_m, self.heading_error_deg, self.lateral_m, veer,
                              alarm, alarm_id, time_left, reason)
