"""How far the user walked since a moment: odometry's walked distance, else a safe upper bound.

A drop-off's edge leaves the depth camera's view 1.4-1.8 m before the user reaches it (the lowest
image row meets the ground there), so its distance from then on is the last measured distance
minus the distance walked since. Pure module (no I/O): the node feeds it ``odometry/pose``.

- Odometry fresh (a valid pose within :data:`POSE_STALE_S` of the frame, one at or before the
  sighting): the walked distance between the two moments, and the turn (heading change).
  Between the newest pose and the frame (the pose of this very frame may not be in yet), the
  user moves on at the speed odometry measured over the last :data:`SPEED_WINDOW_S`.
- Otherwise (odometry not running, the belt-pack link cut, odometry restarted): the time since
  the sighting at :data:`ASSUMED_WALKING_SPEED_MPS`, a brisk pace faster than most blind
  pedestrians walk, so the edge is always said to be nearer than it is, never farther.
"""

from __future__ import annotations

from bisect import bisect_right
from collections import deque
from dataclasses import dataclass

#: A pose this much older than the frame (capture stamps, one clock) is stale: odometry publishes
#: every frame (30 Hz; 10 Hz in the replay walk), so 0.5 s is several poses lost.
POSE_STALE_S = 0.5
#: The sighting may predate the oldest pose kept by this much (one pose period and jitter).
POSE_SLACK_S = 0.15
#: Walking speed assumed without odometry: 1.4 m/s is a brisk sighted pace (blind pedestrians
#: walk ~0.9-1.2 m/s): an upper bound on the distance walked, so a held edge is said nearer.
ASSUMED_WALKING_SPEED_MPS = 1.4
#: Poses kept: 40 s at 30 Hz, longer than any hold.
POSES_KEPT = 1200
#: odometry's walked distance may step back a little (it grows in chords of 0.25 m and reports
#: the part of the current chord: services/odometry/fusion.py); a drop larger than this is a
#: restarted odometry (its distance began again at 0).
RESTART_DROP_M = 1.0
#: The user's current speed: walked distance over this much of the newest poses.
SPEED_WINDOW_S = 0.5


@dataclass(frozen=True)
class Moved:
    walked_m: float
    turned_deg: float | None  # None without odometry
    source: str  # "odometry" | "assumed"


class Travel:
    """Walked distance and heading over time, from odometry/pose (camera-clock stamps)."""

    def __init__(self, assumed_speed_mps: float = ASSUMED_WALKING_SPEED_MPS) -> None:
        self.assumed_speed_mps = assumed_speed_mps
        self._t: deque[int] = deque(maxlen=POSES_KEPT)
        self._d: deque[float] = deque(maxlen=POSES_KEPT)
        self._h: deque[float] = deque(maxlen=POSES_KEPT)

    def on_pose(self, stamp_ns: int, distance_m: float, heading_deg: float, valid: bool) -> None:
        if not valid:
            return
        if self._t and stamp_ns <= self._t[-1]:
            return  # late or duplicate
        if self._d and distance_m < self._d[-1] - RESTART_DROP_M:
            # Odometry restarted (its walked distance began again at 0): the old samples can not
            # be compared with the new ones.
            self._t.clear()
            self._d.clear()
            self._h.clear()
        self._t.append(int(stamp_ns))
        self._d.append(max(float(distance_m), self._d[-1]) if self._d else float(distance_m))  # never back
        self._h.append(float(heading_deg))

    def _at(self, stamp_ns: int) -> tuple[float, float]:
        """Walked distance and heading at a stamp inside the kept span (linear in between)."""
        t = self._t
        i = bisect_right(t, stamp_ns)
        if i == 0:
            return self._d[0], self._h[0]
        if i == len(t):
            return self._d[-1], self._h[-1]
        t0, t1 = t[i - 1], t[i]
        a = (stamp_ns - t0) / (t1 - t0)
        dh = (self._h[i] - self._h[i - 1] + 180.0) % 360.0 - 180.0
        return self._d[i - 1] + a * (self._d[i] - self._d[i - 1]), self._h[i - 1] + a * dh

    def since(self, since_ns: int, now_ns: int) -> Moved:
        t = self._t
        fresh = bool(t) and (now_ns - t[-1]) * 1e-9 <= POSE_STALE_S and (t[0] - since_ns) * 1e-9 <= POSE_SLACK_S
        if not fresh:
            return Moved(self.assumed_speed_mps * max(0.0, (now_ns - since_ns) * 1e-9), None, "assumed")
        d0, h0 = self._at(since_ns)
        d1, h1 = self._at(now_ns)
        # Between the newest pose and now the user went on at the speed odometry measured last.
        ahead_s = max(0.0, (now_ns - t[-1]) * 1e-9)
        turned = (h1 - h0 + 180.0) % 360.0 - 180.0
        return Moved(max(0.0, d1 - d0) + self.speed_mps() * ahead_s, turned, "odometry")

    def speed_mps(self) -> float:
        """Walking speed over the newest :data:`SPEED_WINDOW_S` of poses (0 with fewer than two)."""
        t = self._t
        if len(t) < 2:
            return 0.0
        t_from = t[-1] - int(SPEED_WINDOW_S * 1e9)
        i = max(0, min(bisect_right(t, t_from), len(t) - 2))
        return (self._d[-1] - self._d[i]) / max((t[-1] - t[i]) * 1e-9, 1e-3)
