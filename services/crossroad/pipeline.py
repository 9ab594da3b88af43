"""The crossroad logic end to end, without I/O: detections in, decisions and speech out.

The node (Zenoh) and the offline evaluation drive this same object, so the evaluation measures
the code that runs on the device. Times are seconds on one clock (the frames' capture clock).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field

from schemas.messages import SpeechRequest
from services.crossroad.config import CrossroadConfig
from services.crossroad.crossing import CrossingMonitor, CrossingStatus
from services.crossroad.decision import (Decision, DecisionInputs, LostView, TrackView, decide, lost_passing,
                                         occlusion_start_m)
from services.crossroad.detector_model import reliable_range_all_m
from services.crossroad.lights import LightReading
from services.crossroad.ranging import Intrinsics, RangeEstimate, distance_from_box, estimate
from services.crossroad.road import RoadRecognizer, RoadState
from services.crossroad.speech import Speaker
from services.crossroad.tracker import Tracker, TrackState

log = logging.getLogger(__name__)

#: A side camera counts as running while its frames are this fresh (s); a gap longer than
#: WATCH_RESET_S restarts its watch time.
SIDE_RUNNING_S = 1.0
WATCH_RESET_S = 1.0
#: Lost tracks kept for the decision (s).
LOST_KEEP_S = 8.0
#: A front-camera vehicle this far beyond the far kerb still counts as on the crossing (m).
FRONT_NEAR_EXTRA_M = 1.0
#: A box within this of the top/bottom image edge is cut; cut and this wide (share of the image)
#: it is taken as near whatever its pinhole distance says.
EDGE_PX = 2.0
TRUNCATED_NEAR_WIDTH = 0.3


def _speed_rel_sigma(e: RangeEstimate) -> float:
    """Relative uncertainty of an estimate's approach speed (inf when it has none)."""
    if e.speed_mps is None or e.speed_mps <= 0:
        return math.inf
    return (e.speed_sigma_mps or 0.0) / e.speed_mps


@dataclass
class StepOutput:
    decision: str
    reason: str
    road: RoadState
    wanted_camera: str
    crossing_time_s: float
    road_width_m: float
    sight_needed_m: float
    sight_available_m: float | None
    clear_for_s: float | None = None
    progress_m: float | None = None
    heading_error_deg: float | None = None
    blocking_track_id: int | None = None
    speech: list[SpeechRequest] = field(default_factory=list)
    crossing: CrossingStatus | None = None
    #: What the crossroad cannot see or know right now although it keeps going (heartbeat detail).
    degraded: str = ""


class CrossroadPipeline:
    def __init__(self, cfg: CrossroadConfig, profile: dict, intrinsics: dict[str, Intrinsics] | None = None) -> None:
        self.cfg = cfg
        self.dcfg = cfg.decision()
        self.rcfg = cfg.ranging_config()
        self.profile_raw = profile
        self.intr = {c: cfg.default_intrinsics(c) for c in ("front", "left", "right")}
        self.intr.update(intrinsics or {})
        self.front_tracker = Tracker(cfg.tracker, cfg.track_max_age_s, id_start=1)
        self.side_trackers = {"left": Tracker(cfg.tracker, cfg.track_max_age_s, id_start=100001),
                              "right": Tracker(cfg.tracker, cfg.track_max_age_s, id_start=200001)}
        self.road = RoadRecognizer(cfg.road())
        self.speaker = Speaker()
        self.side_last: dict[str, float] = {}
        self.side_watch_since: dict[str, float] = {}
        self.side_estimates: dict[str, list[tuple[TrackState, RangeEstimate]]] = {"left": [], "right": []}
        self.lost: dict[str, list[LostView]] = {"left": [], "right": []}
        self.side_measured: dict[str, dict[int, RangeEstimate]] = {"left": {}, "right": {}}
        self.front_last: float | None = None
        self.front_near: list[tuple[int, str, float | None]] = []
        self.light: LightReading | None = None
        self.light_t: float | None = None
        self.detector_ok, self.detector_error = True, ""
        self.pose: tuple[float, list[float], float | None] | None = None
        self.monitor: CrossingMonitor | None = None
        self.mode = "deciding"
        self.arrived_at: float | None = None
        self.clear_since: float | None = None
        self.last_decision: str | None = None  # set by _out, for every decision published
        self.wanted_camera = "none"
        self._ranges: dict[str, float] = {}

    # -- inputs ---------------------------------------------------------------------------------
    def set_intrinsics(self, camera: str, intr: Intrinsics) -> None:
        if self.intr.get(camera) != intr:
            self.intr[camera] = intr
            self._ranges.pop(camera, None)

    def reliable_range(self, camera: str) -> float:
        r = self._ranges.get(camera)
        if r is None:
            intr = self.intr[camera]
            tiled = self.cfg.tiling if camera != "front" else self.cfg.front_tiling
            r, _ = reliable_range_all_m(self.profile_raw, intr.fy_px, intr.width, intr.height, tiled,
                                        self.cfg.reliable_car_height_m)
            self._ranges[camera] = r
        return r

    def set_detector(self, ok: bool, error: str = "") -> None:
        self.detector_ok, self.detector_error = ok, error

    def on_front(self, t_s: float, detections: list, light: LightReading | None = None) -> list[TrackState]:
        vehicles = [d for d in detections if d[0] != "traffic light"]
        tracks = self.front_tracker.update(t_s, vehicles)
        self.front_last = t_s
        self.front_near = self._front_near(tracks)
        if self.mode == "deciding":
            self.road.observe_front(t_s, tracks)
        if light is not None and light.state != "unknown":
            self.light, self.light_t = light, t_s
        elif self.light_t is not None and t_s - self.light_t > 1.0:
            self.light = None
        return tracks

    def _front_near(self, tracks: list[TrackState]) -> list[tuple[int, str, float | None]]:
        """Front-camera vehicles on the crossing: nearer than the far kerb, or cut by the image
        edge and big (a truncated box under-measures height, so its distance is not trusted)."""
        intr = self.intr["front"]
        limit = self.dcfg.kerb_offset_m + self.dcfg.road_width_m + FRONT_NEAR_EXTRA_M
        near = []
        for t in tracks:
            if not t.confirmed:
                continue
            x1, y1, x2, y2 = t.box
            d, _, _ = distance_from_box(t.box, t.class_name, intr, self.rcfg.mode)
            cut = y1 <= EDGE_PX or y2 >= intr.height - EDGE_PX
            if d <= limit:
                near.append((t.track_id, t.class_name, d))
            elif cut and (x2 - x1) >= TRUNCATED_NEAR_WIDTH * intr.width:
                near.append((t.track_id, t.class_name, None))
        return near

    def on_side(self, camera: str, t_s: float, detections: list, depth_at=None) -> list[tuple[TrackState, RangeEstimate]]:
        last = self.side_last.get(camera)
        if last is None or t_s - last > WATCH_RESET_S:
            self.side_watch_since[camera] = t_s
            self.side_trackers[camera] = Tracker(self.cfg.tracker, self.cfg.track_max_age_s,
                                                 id_start=100001 if camera == "left" else 200001)
            self.lost[camera] = []
            self.side_measured[camera] = {}
        self.side_last[camera] = t_s
        tr = self.side_trackers[camera]
        tracks = tr.update(t_s, [d for d in detections if d[0] != "traffic light"])
        intr = self.intr[camera]
        est = [(t, estimate(t, intr, self.rcfg, t_s, camera, depth_at)) for t in tracks]
        # The last estimate with a measured speed, per track: a vehicle close by fills (cuts) the
        # side view and loses its speed just before it leaves the view.
        measured = self.side_measured.setdefault(camera, {})
        for t, e in est:
            if e.speed_mps is not None and e.approaching and e.speed_mps > 0:
                best = measured.get(t.track_id)
                if best is None or _speed_rel_sigma(e) <= _speed_rel_sigma(best):
                    measured[t.track_id] = e
        # Remember what we knew of approaching vehicles that just left the view, from the time
        # they were last seen (not when the tracker gave up on them).
        prev = {t.track_id: e for t, e in self.side_estimates.get(camera, [])}
        for t in tr.lost_tracks:
            e = prev.get(t.track_id)
            if t.confirmed and e is not None and e.approaching:
                best = measured.get(t.track_id)
                if best is not None and (e.speed_mps is None or _speed_rel_sigma(best) < _speed_rel_sigma(e)):
                    # Its best measured speed (distance and times stay those of the last view).
                    e = dataclasses.replace(e, speed_mps=best.speed_mps, speed_sigma_mps=best.speed_sigma_mps)
                self.lost[camera].append(LostView(t.track_id, t.class_name, t.last_seen_t_s or t_s, e))
            measured.pop(t.track_id, None)
        self.lost[camera] = [lv for lv in self.lost[camera] if t_s - lv.lost_at_s < LOST_KEEP_S]
        self.side_estimates[camera] = est
        return est

    def on_pose(self, t_s: float, position_m, heading_deg: float | None) -> None:
        self.pose = (t_s, list(position_m), heading_deg)
        x, z = float(position_m[0]), float(position_m[2])
        if self.mode == "deciding":
            self.road.anchor_pose(x, z, heading_deg or 0.0)
            self.road.observe_pose(x, z, heading_deg or 0.0)
        if self.monitor is not None:
            self.monitor.update_pose(t_s, position_m, heading_deg)

    def on_obstacles(self, hazards) -> None:
        if self.monitor is not None:
            self.monitor.update_obstacles(hazards)

    # -- the decision -------------------------------------------------------------------------------
    def side_enabled(self, now_s: float) -> str:
        fresh = [c for c, t in self.side_last.items() if now_s - t <= SIDE_RUNNING_S]
        if len(fresh) == 1:
            return fresh[0]
        if len(fresh) > 1:
            return max(fresh, key=lambda c: self.side_last[c])
        return "none"

    def _inputs(self, now_s: float, road: RoadState, warm: bool) -> DecisionInputs:
        cam = road.wanted_camera
        est = self.side_estimates.get(cam, []) if cam in ("left", "right") else []
        views = [TrackView(t.track_id, t.class_name, t.confirmed, e, t.box) for t, e in est]
        tracker = self.side_trackers.get(cam)
        births = 0.0
        if tracker is not None:
            births = tracker.births_since(now_s - 2.0) / 2.0
        occ, occ_id = (None, None)
        rng = 0.0
        if cam in ("left", "right"):
            rng = self.reliable_range(cam)
            occ, occ_id = occlusion_start_m(views, cam, self.intr[cam], self.dcfg, self.dcfg.sight_needed_m())
        return DecisionInputs(
            now_s=now_s, road=road, side_camera_enabled=self.side_enabled(now_s),
            side_last_frame_s=self.side_last.get(cam), side_watch_since_s=(-math.inf if warm else self.side_watch_since.get(cam)),
            front_last_frame_s=self.front_last, detector_ok=self.detector_ok, detector_error=self.detector_error,
            tracks=[v for v in views if v.confirmed or v.estimate.approaching],
            lost=list(self.lost.get(cam, [])), births_last_s=births,
            light=self.light, reliable_range_m=rng, occluded_from_m=occ, occluder_id=occ_id,
            clear_since_s=(-math.inf if warm else self.clear_since), front_near=list(self.front_near),
            cross_given=self.last_decision == "CROSS")

    def _class_of(self, camera: str, track_id: int | None) -> str | None:
        if track_id is None:
            return None
        for t, _ in self.side_estimates.get(camera, []):
            if t.track_id == track_id:
                return t.class_name
        for lv in self.lost.get(camera, []):
            if lv.track_id == track_id:
                return lv.class_name
        return "car"

    def step(self, now_s: float) -> StepOutput:
        speech: list[SpeechRequest] = []
        if self.mode == "arrived":
            if now_s - (self.arrived_at or now_s) < self.cfg.arrived_hold_s:
                road = self.road.state(now_s, hold=True)
                return self._out("ARRIVED", "far side reached", road, now_s, speech)
            self.mode, self.monitor = "deciding", None
            self.road.sightings.clear()
        if self.mode == "crossing":
            return self._step_crossing(now_s, speech)
        road = self.road.state(now_s)
        if road.wanted_camera != self.wanted_camera:
            self.wanted_camera = road.wanted_camera
            if road.wanted_camera != "none" and self.cfg.speak:
                r = self.speaker.on_road(now_s, road.wanted_camera)
                if r:
                    speech.append(r)
        pre = decide(self._inputs(now_s, road, warm=True), self.dcfg)
        if pre.decision == "CROSS":
            if self.clear_since is None:
                self.clear_since = now_s
        else:
            self.clear_since = None
        d = decide(self._inputs(now_s, road, warm=False), self.dcfg)
        if d.decision == "CROSS":
            if self.monitor is None:
                self.monitor = CrossingMonitor(self.dcfg.road_width_m, self.dcfg.walking_speed_mps, self.cfg.crossing())
                if self.pose is not None:
                    self.monitor.start(now_s, self.pose[1], self.pose[2])
                else:
                    self.monitor.start_t_s = now_s
            elif self.monitor.phase == "crossing":
                self.mode = "crossing"
                return self._step_crossing(now_s, speech)
        else:
            self.monitor = None
        if self.cfg.speak:
            r = self.speaker.on_decision(now_s, d.decision, d.reason, road.wanted_camera, d.clear_for_s,
                                         self._class_of(road.wanted_camera, d.blocking_track_id))
            if r:
                speech.append(r)
        return self._out(d.decision, d.reason, road, now_s, speech, d)

    def _crossing_times(self, now_s: float, cam: str) -> list[tuple[int, float]]:
        """(track id, lower bound of the time to the margin, s) of the vehicles that may reach
        the user: the side camera's last view, aged by how old that view is (a frozen estimate
        would otherwise never come closer), and the approaching vehicles lost from view that may
        be passing now (decision.lost_passing), aged from when they were lost."""
        age_s = max(0.0, now_s - self.side_last.get(cam, now_s))
        times = []
        for t, e in self.side_estimates.get(cam, []):
            if e.approaching and (t.confirmed or e.time_to_margin_low_s is not None):
                t_low = e.time_to_margin_low_s if e.time_to_margin_low_s is not None else 0.0
                times.append((t.track_id, max(0.0, t_low - age_s)))
        need = self.dcfg.sight_needed_m()
        for lv in self.lost.get(cam, []):
            if lost_passing(lv, now_s, need, self.dcfg):
                t_low = lv.estimate.time_to_margin_low_s or 0.0
                times.append((lv.track_id, max(0.0, t_low - (now_s - lv.lost_at_s))))
        times.sort(key=lambda x: x[1])
        return times

    def _crossing_blind(self, now_s: float, cam: str) -> str:
        """What the crossroad cannot see while the user is on the road ('' when it sees)."""
        if cam not in ("left", "right"):
            return ""
        last = self.side_last.get(cam)
        if last is None or now_s - last > SIDE_RUNNING_S:
            return f"{cam} camera lost"
        if not self.detector_ok:
            return "vehicle detector failed"
        return ""

    def _step_crossing(self, now_s: float, speech: list) -> StepOutput:
        road = self.road.state(now_s, hold=True)
        cam = road.wanted_camera
        st = self.monitor.status(now_s, self._crossing_times(now_s, cam))
        blind = self._crossing_blind(now_s, cam)
        degraded = "; ".join(x for x in (blind, "position unknown" if st.position_lost else "") if x)
        if self.cfg.speak and st.phase == "crossing":
            # Said once per cause (the speaker repeats a warning at most every few seconds): the
            # user on the road must know what the device no longer watches, not hear silence
            if blind:
                r = self.speaker.on_warning(now_s, "blind", f"{blind.capitalize()}. Listen for traffic.")
                if r:
                    speech.append(r)
            if st.position_lost:
                r = self.speaker.on_warning(now_s, "position", "Position lost. Listen for traffic.")
                if r:
                    speech.append(r)
        if self.cfg.speak:
            if st.alarm:
                r = self.speaker.on_alarm(now_s, st.alarm, self._class_of(cam, st.alarm_track_id) or "car", cam)
                if r:
                    speech.append(r)
            if st.veer and st.phase == "crossing":
                r = self.speaker.on_veer(now_s, st.veer)
                if r:
                    speech.append(r)
        if st.phase == "arrived":
            self.mode, self.arrived_at = "arrived", now_s
            if self.cfg.speak:
                r = self.speaker.on_decision(now_s, "ARRIVED", st.reason, cam, None)
                if r:
                    speech.append(r)
            return self._out("ARRIVED", st.reason, road, now_s, speech, crossing=st)
        if st.phase == "abandoned":
            self.mode, self.monitor = "deciding", None  # the same kerb: what is known of the road stays
        reason = f"{st.reason}; {blind}" if blind else st.reason
        out = self._out("CROSSING", reason, road, now_s, speech, crossing=st, blocking=st.alarm_track_id)
        out.degraded = degraded
        return out

    def _out(self, decision: str, reason: str, road: RoadState, now_s: float, speech, d: Decision | None = None,
             crossing: CrossingStatus | None = None, blocking: int | None = None) -> StepOutput:
        cam = road.wanted_camera
        sight = self.reliable_range(cam) if cam in ("left", "right") else None
        if d is not None:
            sight = d.sight_available_m
        m = self.monitor
        self.last_decision = decision
        return StepOutput(
            decision=decision, reason=reason, road=road, wanted_camera=cam,
            crossing_time_s=self.dcfg.crossing_time_s(), road_width_m=self.dcfg.road_width_m,
            sight_needed_m=self.dcfg.sight_needed_m(), sight_available_m=sight,
            clear_for_s=d.clear_for_s if d is not None else None,
            progress_m=m.progress_m if m is not None and decision in ("CROSSING", "ARRIVED") else None,
            heading_error_deg=m.heading_error_deg if m is not None else None,
            blocking_track_id=d.blocking_track_id if d is not None else blocking,
            speech=speech, crossing=crossing)
