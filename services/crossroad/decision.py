"""The fail-safe cross / wait decision (pure).

``decide(inputs)`` gives one of NO_ROAD, UNKNOWN, WAIT, CROSS with its reason, in this order of
checks (the first that applies wins):

1. the detector is down or the front camera's data are stale -> UNKNOWN;
2. no road in view -> NO_ROAD;
3. a needed side camera is down or its data are stale, the side camera is not
   the one traffic comes from, traffic comes both ways (one side camera can not watch both),
   or tracks are unstable -> UNKNOWN ("I cannot judge");
4. a traffic light read with confidence as red -> WAIT (the light has priority);
5. any approaching vehicle whose time to the safety margin, lower bound, is not later than
   crossing time + reaction margin; a vehicle whose speed is not measured yet; a vehicle just
   lost from view close by (until all of its longest plausible length has passed); a vehicle
   the front camera sees on the crossing itself -> WAIT, naming it (a WAIT is also right when
   we could not judge the rest of the road);
   then, the road is not known to be one-way (``road_one_way``: traffic could come unwatched
   from the other side) -> UNKNOWN; the camera can not see far enough -> UNKNOWN: the sight needed is ``speed_limit *
   speeding_factor * (crossing time + reaction margin) + safety margin``; the sight available
   is the detector's reliable range for a car (measured size profile and the camera's pixel
   size), cut short by a nearer vehicle that hides other lanes behind it;
6. the side camera has watched for less than ``min_watch_s`` or the road has been clear for less
   than ``min_clear_s`` -> WAIT ("watching the road");
7. otherwise CROSS, with how long the road is clear for.

A green light never overrides a vehicle; with ``trust_green_light`` it can stand in for the
sight distance (signalised crossing) when no vehicle approaches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from services.crossroad.lights import LightReading
from services.crossroad.ranging import RangeEstimate
from services.crossroad.road import RoadState

KMH = 1 / 3.6
#: A lost vehicle counts as maybe passing unseen unless even its distance minus this many sigma
#: was beyond the sight needed.
LOST_FAR_K_SIGMA = 2.0
#: Longest plausible length per class (m): a lost vehicle is "passing" until all of it is past.
VEHICLE_LENGTH_M = {"car": 5.5, "truck": 18.0, "bus": 15.0, "motorcycle": 2.5, "bicycle": 2.0}


@dataclass
class DecisionConfig:
    road_width_m: float = 7.0
    lanes: int = 2
    #: Lateral distance from the side camera to the near edge of the road (kerb).
    kerb_offset_m: float = 0.5
    walking_speed_mps: float = 0.9
    #: Time to start walking after "cross now", plus a margin for a slower step.
    reaction_margin_s: float = 2.0
    safety_margin_m: float = 2.0
    speed_limit_kmh: float = 50.0
    #: Vehicles go faster than the limit; the sight needed covers this factor.
    speeding_factor: float = 1.2
    stale_s: float = 0.3
    min_watch_s: float = 2.0
    min_clear_s: float = 1.0
    #: More new tracks than this per second on the side camera = unstable tracking.
    max_births_per_s: float = 3.0
    trust_green_light: bool = False
    #: The road is known to be one-way (the user or a map says so). One side camera watches one
    #: direction and the front camera sees only the crossing itself, so vehicles seen going one
    #: way do not make a road one-way: without this, CROSS is never given (UNKNOWN instead).
    road_one_way: bool = False
    #: A lost approaching vehicle is assumed to be passing in front until this long after loss
    #: plus the time its length needs (it may be hidden or out of the side camera's view).
    lost_hold_s: float = 2.0

    def crossing_time_s(self) -> float:
        return self.road_width_m / self.walking_speed_mps

    def sight_needed_m(self) -> float:
        v = self.speed_limit_kmh * KMH * self.speeding_factor
        return v * (self.crossing_time_s() + self.reaction_margin_s) + self.safety_margin_m


@dataclass
class TrackView:
    """What the decision needs of one side-camera track."""

    track_id: int
    class_name: str
    confirmed: bool
    estimate: RangeEstimate
    box: tuple[float, float, float, float] = (0, 0, 0, 0)


@dataclass
class LostView:
    track_id: int
    class_name: str
    lost_at_s: float
    estimate: RangeEstimate


@dataclass
class DecisionInputs:
    now_s: float
    road: RoadState
    side_camera_enabled: str  # "left" | "right" | "none"
    side_last_frame_s: float | None
    side_watch_since_s: float | None
    front_last_frame_s: float | None
    detector_ok: bool
    detector_error: str = ""
    tracks: list[TrackView] = field(default_factory=list)
    lost: list[LostView] = field(default_factory=list)
    births_last_s: float = 0.0
    light: LightReading | None = None
    reliable_range_m: float = 0.0
    occluded_from_m: float | None = None
    occluder_id: int | None = None
    clear_since_s: float | None = None
    #: Vehicles the front camera sees on the crossing itself: (track id, class, distance or None).
    front_near: list[tuple[int, str, float | None]] = field(default_factory=list)
    #: The last decision given was CROSS. A CROSS the user may be acting on is revoked only by a
    #: confirmed track (CONFIRM_HITS frames, 0.1-0.3 s): a one-frame false detection must not turn
    #: "cross now" into "wait" under the user's feet. Before CROSS, tentative tracks do hold it back.
    cross_given: bool = False


@dataclass
class Decision:
    decision: str
    reason: str
    crossing_time_s: float
    sight_needed_m: float
    sight_available_m: float | None
    clear_for_s: float | None = None
    blocking_track_id: int | None = None
    side: str = "none"  # the side traffic comes from


def _side_word(camera: str) -> str:
    return {"left": "left", "right": "right"}.get(camera, "side")



def lost_passing(lv: LostView, now_s: float, need_m: float, cfg: DecisionConfig) -> bool:
    """Whether an approaching vehicle lost from view may be passing the crossing unseen now: lost
    within the sight needed, until all of its longest plausible length has gone by."""
    e = lv.estimate
    if not e.approaching or e.distance_m is None:
        return False
    if e.distance_m - LOST_FAR_K_SIGMA * (e.distance_sigma_m or 0.0) > need_m:
        # Lost beyond the sight needed (a far, flickering detection): were it real and still
        # coming, it is seen again inside the reliable range (>= need, else UNKNOWN) before it
        # could reach the crossing within the crossing time; hiding is the occlusion check's.
        return False
    v = max(e.speed_mps or 0.0, 1.0)
    length = VEHICLE_LENGTH_M.get(lv.class_name, max(VEHICLE_LENGTH_M.values()))
    hold = cfg.lost_hold_s + (length + 2 * cfg.safety_margin_m) / v
    return now_s - lv.lost_at_s < hold

def decide(inp: DecisionInputs, cfg: DecisionConfig) -> Decision:
    ct = cfg.crossing_time_s()
    need = cfg.sight_needed_m()
    sight = inp.reliable_range_m
    if inp.occluded_from_m is not None:
        sight = min(sight, inp.occluded_from_m)

    def out(decision, reason, **kw) -> Decision:
        return Decision(decision, reason, ct, need, sight, side=inp.road.wanted_camera, **kw)

    now = inp.now_s
    # -- can we judge at all? (a dead front camera can not say "no road" either) ------------------
    if not inp.detector_ok:
        return out("UNKNOWN", f"the vehicle detector is down ({inp.detector_error or 'no output'})")
    if inp.front_last_frame_s is None or now - inp.front_last_frame_s > cfg.stale_s:
        age = "no frame" if inp.front_last_frame_s is None else f"{now - inp.front_last_frame_s:.1f} s old"
        return out("UNKNOWN", f"front camera data stale ({age})")
    if not inp.road.road_in_view:
        return out("NO_ROAD", "no road in view")
    wanted = inp.road.wanted_camera
    if inp.side_camera_enabled != wanted:
        return out("UNKNOWN", f"the {wanted} camera is not running yet")
    if inp.side_last_frame_s is None or now - inp.side_last_frame_s > cfg.stale_s:
        age = "no frame" if inp.side_last_frame_s is None else f"{now - inp.side_last_frame_s:.1f} s old"
        return out("UNKNOWN", f"{wanted} camera data stale ({age})")
    if inp.road.two_way:
        return out("UNKNOWN", "traffic both ways; one side camera can not watch both directions")
    if inp.births_last_s > cfg.max_births_per_s:
        return out("UNKNOWN", f"tracking unstable ({inp.births_last_s:.1f} new tracks per second)")
    light_green = inp.light is not None and inp.light.trusted and inp.light.state == "green"
    if inp.light is not None and inp.light.trusted and inp.light.state == "red":
        return out("WAIT", "traffic light is red")
    # -- vehicles -----------------------------------------------------------------------------
    needed_s = ct + cfg.reaction_margin_s
    side = _side_word(wanted)
    worst: tuple[float, TrackView] | None = None
    for tv in inp.tracks:
        e = tv.estimate
        if not e.approaching:
            continue
        if inp.cross_given and not tv.confirmed:
            continue
        if e.time_to_margin_low_s is None:
            return out("WAIT", f"{tv.class_name} from the {side}, measuring its speed",
                       blocking_track_id=tv.track_id)
        if worst is None or e.time_to_margin_low_s < worst[0]:
            worst = (e.time_to_margin_low_s, tv)
    for lv in inp.lost:
        e = lv.estimate
        if lost_passing(lv, now, need, cfg) and (e.time_to_margin_low_s is None or e.time_to_margin_low_s < needed_s):
            return out("WAIT", f"{lv.class_name} from the {side} passing, out of view",
                       blocking_track_id=lv.track_id)
    for tid, cls, dist in inp.front_near:
        where = f" {dist:.0f} m" if dist is not None else ""
        return out("WAIT", f"{cls} on the crossing{where} in front of you", blocking_track_id=tid)
    if worst is not None and worst[0] <= needed_s:
        t, tv = worst
        return out("WAIT", f"{tv.class_name} from the {side}, reaches the crossing in {t:.0f} s",
                   blocking_track_id=tv.track_id, clear_for_s=t)
    if not cfg.road_one_way:
        return out("UNKNOWN", "the road is not known to be one-way; one side camera can not watch both directions")
    if sight < need and not (cfg.trust_green_light and light_green):
        if inp.occluded_from_m is not None and inp.occluded_from_m < inp.reliable_range_m:
            return out("UNKNOWN", f"view blocked by a vehicle at {inp.occluded_from_m:.0f} m; "
                                  f"need {need:.0f} m of clear view", blocking_track_id=inp.occluder_id)
        return out("UNKNOWN", f"can not see far enough: need {need:.0f} m, "
                              f"vehicles are detected reliably only to {sight:.0f} m")
    if inp.side_watch_since_s is None or now - inp.side_watch_since_s < cfg.min_watch_s:
        return out("WAIT", f"watching the road to the {side}")
    if inp.clear_since_s is None or now - inp.clear_since_s < cfg.min_clear_s:
        return out("WAIT", f"checking the road to the {side} is clear")
    # Clear for: the nearest approaching vehicle's lower bound, else what the sight distance covers.
    v_max = cfg.speed_limit_kmh * KMH * cfg.speeding_factor
    clear_for = (sight - cfg.safety_margin_m) / v_max if math.isfinite(sight) else None
    if worst is not None and math.isfinite(worst[0]):
        clear_for = worst[0] if clear_for is None else min(clear_for, worst[0])
    reason = f"no vehicle reaches the crossing within {needed_s:.0f} s"
    if light_green:
        reason += "; traffic light green"
    return out("CROSS", reason, clear_for_s=clear_for)


def occlusion_start_m(tracks: list[TrackView], camera: str, intr, cfg: DecisionConfig,
                      need_m: float) -> tuple[float | None, int | None]:
    """Nearest distance beyond which a vehicle's box hides part of some lane within ``need_m``.

    The side camera looks along the road; a lane at lateral offset y appears at image column
    u = cx + s * fx * y / z (s = +1 for the left camera looking against traffic from the left:
    the road is to its right; -1 for the right camera). A point of the lane at distance z behind
    a vehicle whose box spans that column is hidden.
    """
    sign = 1.0 if camera == "left" else -1.0
    lanes = [cfg.kerb_offset_m + (i + 0.5) * cfg.road_width_m / max(1, cfg.lanes) for i in range(max(1, cfg.lanes))]
    best: tuple[float, int] | None = None
    for tv in tracks:
        d = tv.estimate.distance_m
        if d is None or not tv.confirmed:
            continue
        x1, _, x2, _ = tv.box
        for y in lanes:
            u_own = intr.cx_px + sign * intr.fx_px * y / max(d, 0.5)
            if x1 <= u_own <= x2:
                continue  # its own lane: vehicles behind it can not arrive before it
            # columns of this lane from distance d (nearest) to need_m (farthest)
            u_near = intr.cx_px + sign * intr.fx_px * y / max(d, 0.5)
            u_far = intr.cx_px + sign * intr.fx_px * y / max(need_m, d + 0.5)
            lo, hi = min(u_near, u_far), max(u_near, u_far)
            if hi > x1 and lo < x2:  # some part of this lane between d and need is behind the box
                if best is None or d < best[0]:
                    best = (d, tv.track_id)
    return (best[0], best[1]) if best else (None, None)
