"""Following the user across the road (paper IX, last step; pure).

Started when the user walks off after CROSS. Progress is the odometry displacement projected on
the crossing direction (the direction of the first :attr:`CrossingConfig.direction_after_m`
metres walked; the horizontal plane of the odometry world frame is x-z, y down). It warns when
the heading drifts from the start heading or the user drifts sideways off the crossing line,
says "hurry" (past half way) or "go back" (not yet) when a vehicle would reach the margin
before the user is across, and reports the far side when the obstacles service sees the kerb up
ahead late in the crossing, or when the whole road width is covered.

What it does not trust blindly (each would leave the user without guidance in the road): an
odometry restart (the pose jumps to a new origin: the crossing's reference is carried into the
new frame, not read as metres walked), poses that stop coming (the status says the position is
unknown), a user who walked back to the kerb (the crossing is over: decide again), and a
crossing that takes far longer than it should (over: decide again).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: A pose step faster than this is no walk: the odometry started a new frame (it restarted, or
#: the camera came back); a running walker reaches ~2.5 m/s, odometry jitter is centimetres.
POSE_JUMP_SPEED_MPS = 3.0
#: ... and at least this far (a late pose after a short gap is not a restart).
POSE_JUMP_MIN_M = 0.5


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
    #: No pose for this long while crossing: the progress is unknown and the status says so
    #: (odometry publishes at the camera's rate; 2 s is many frames, not one late message).
    pose_stale_s: float = 2.0
    #: Back within this of the start after the crossing began: the user went back to the kerb.
    back_at_kerb_m: float = 0.3
    #: A crossing still going after this many times its expected duration (road width over
    #: walking speed, plus start_timeout_s) is over: the user is off the road by then.
    max_duration_factor: float = 3.0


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
    position_lost: bool = False  # no pose for pose_stale_s: progress_m is the last known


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
        self.end_reason = ""
        self.frame_resets = 0
        self.last_pose_t_s: float | None = None
        self._last_pose: tuple[float, float, float, float | None] | None = None  # t, x, z, heading

    def start(self, t_s: float, position_m, heading_deg: float | None) -> None:
        self.start_t_s = t_s
        self.start_xz = (float(position_m[0]), float(position_m[2]))
        self.start_heading_deg = heading_deg
        self.phase = "waiting_start"
        self.last_pose_t_s = t_s
        self._last_pose = (t_s, self.start_xz[0], self.start_xz[1], heading_deg)

    def max_duration_s(self) -> float:
        return self.cfg.max_duration_factor * (self.road_width_m / self.walking_speed_mps + self.cfg.start_timeout_s)

    def _carry_into_new_frame(self, old: tuple[float, float, float | None], new: tuple[float, float, float | None]) -> None:
        """The odometry restarted: the same place is ``old`` (x, z, heading) in the previous frame
        and ``new`` in this one. The start, the crossing direction and the start heading are
        carried over (turned by the heading change, moved so that old maps onto new)."""
        (xo, zo, ho), (xn, zn, hn) = old, new
        turn_deg = _wrap_deg(hn - ho) if hn is not None and ho is not None else 0.0
        c, s = math.cos(math.radians(turn_deg)), math.sin(math.radians(turn_deg))

        def turn(x: float, z: float) -> tuple[float, float]:  # adds turn_deg to the azimuth atan2(x, z)
            return x * c + z * s, z * c - x * s

        if self.start_xz is not None:
            rx, rz = turn(self.start_xz[0] - xo, self.start_xz[1] - zo)
            self.start_xz = (xn + rx, zn + rz)
        if self.direction is not None:
            self.direction = turn(*self.direction)
        if self.start_heading_deg is not None:
            self.start_heading_deg = _wrap_deg(self.start_heading_deg + turn_deg)
        self.frame_resets += 1

    def update_pose(self, t_s: float, position_m, heading_deg: float | None) -> None:
        if self.start_xz is None:
            self.start(t_s, position_m, heading_deg)
            return
        x, z = float(position_m[0]), float(position_m[2])
        if self._last_pose is not None:
            t0, x0, z0, h0 = self._last_pose
            jump_m = math.hypot(x - x0, z - z0)
            if jump_m > max(POSE_JUMP_MIN_M, POSE_JUMP_SPEED_MPS * max(t_s - t0, 0.0)):
                self._carry_into_new_frame((x0, z0, h0), (x, z, heading_deg))
        self._last_pose = (t_s, x, z, heading_deg)
        self.last_pose_t_s = t_s
        dx = x - self.start_xz[0]
        dz = z - self.start_xz[1]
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
            self.phase, self.end_reason = "abandoned", "the user did not set off"
        if self.phase == "crossing":
            if self.progress_m <= self.cfg.back_at_kerb_m:
                self.phase, self.end_reason = "abandoned", "back at the kerb"
            elif self.start_t_s is not None and t_s - self.start_t_s > self.max_duration_s():
                self.phase, self.end_reason = "abandoned", f"the crossing took over {self.max_duration_s():.0f} s"
        lost = self.phase == "crossing" and self.last_pose_t_s is not None and \
            t_s - self.last_pose_t_s > self.cfg.pose_stale_s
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
        elif self.phase == "abandoned":
            reason = f"crossing over: {self.end_reason}"
        elif alarm:
            reason = f"vehicle {alarm_id} closes the gap: {alarm}"
        else:
            reason = f"crossing: {self.progress_m:.1f} of {self.road_width_m:.1f} m"
        if lost:
            reason += f"; position unknown (no pose for {t_s - self.last_pose_t_s:.0f} s)"
        return CrossingStatus(self.phase, self.progress_m, self.heading_error_deg, self.lateral_m, veer,
                              alarm, alarm_id, time_left, reason, lost)
