"""Camera-height calibration (paper, VIII): the user looks down at the floor.

The paper averages the valid depth of a frame taken looking straight down, after rejecting
zero/near pixels and frames with too little valid area. Here the same, made robust: with the IMU
the height is the median of ``-(up . P)`` over the valid pixels (so a camera not exactly
perpendicular still gives the right height), and a robust plane fit refines it where it agrees.
Per-user results live in one JSON file per user (:class:`HeightStore`); while walking,
:func:`refresh` nudges the stored height towards floor fits that are clearly good.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from services.obstacles.floor import Intrinsics, irls_plane, ransac_floor
from wayguide.errors import InputError

log = logging.getLogger(__name__)

#: Depth closer than this is the D455's "too near" zone or a hand in front of the lens.
MIN_CALIB_DEPTH_M = 0.4
#: Farther than this is not floor under a standing user looking down.
MAX_CALIB_DEPTH_M = 3.0
#: The paper's check: the share of the frame with valid depth must exceed this.
MIN_VALID_SHARE = 0.5
#: Looking down means the optical axis within this angle of straight down (when the IMU says so).
MAX_TILT_FROM_DOWN_DEG = 35.0
#: A plausible head-worn camera height.
HEIGHT_RANGE_M = (0.8, 2.3)
#: Floor inliers needed for a plane-refined height (share of the valid pixels).
MIN_INLIER_SHARE = 0.6
#: Refresh: the stored height moves this fraction towards each accepted fit (slow, ~50 fits).
REFRESH_GAIN = 0.02
#: ... and only from fits within this of the stored value (a curb or a ramp is not the floor).
REFRESH_MAX_DIFF_M = 0.06
#: Sub-sampling of the frame for the calibration (pixels).
CALIB_STEP_PX = 4


@dataclass
class CalibrationResult:
    ok: bool
    camera_height_m: float | None
    valid_share: float
    inlier_share: float
    method: str
    reason: str = ""


def calibrate_looking_down(depth_m: np.ndarray, intr: Intrinsics, up: np.ndarray | None = None) -> CalibrationResult:
    """Camera height from one frame taken looking down at the floor."""
    total = depth_m.size
    good = (depth_m > MIN_CALIB_DEPTH_M) & (depth_m < MAX_CALIB_DEPTH_M)
    share = float(good.sum()) / total
    if share < MIN_VALID_SHARE:
        return CalibrationResult(False, None, share, 0.0, "none",
                                 f"only {share:.0%} of the frame has floor depth (need {MIN_VALID_SHARE:.0%}): "
                                 "look down at open floor")
    if up is not None:
        up = np.asarray(up, float) / np.linalg.norm(up)
        tilt = math.degrees(math.acos(float(np.clip(-up[2], -1, 1))))
        if tilt > MAX_TILT_FROM_DOWN_DEG:
            return CalibrationResult(False, None, share, 0.0, "none",
                                     f"camera is {tilt:.0f} deg from looking down (need < {MAX_TILT_FROM_DOWN_DEG:.0f})")
    s = CALIB_STEP_PX
    sub = depth_m[::s, ::s]
    ok = (sub > MIN_CALIB_DEPTH_M) & (sub < MAX_CALIB_DEPTH_M)
    vs, us = np.nonzero(ok)
    z = sub[ok].astype(np.float64)
    pts = np.stack([(us * s - intr.cx_px) / intr.fx_px * z, (vs * s - intr.cy_px) / intr.fy_px * z, z], axis=1)
    if up is None:
        # The paper's way: looking straight down, the depth is the height (mean of valid depth).
        h0 = float(np.median(z))
        plane = ransac_floor(pts, h0, lambda d: 0.03 + 0.01 * d,
                             pitch_range_deg=(90.0 - MAX_TILT_FROM_DOWN_DEG, 90.0))
        if plane is None:
            return CalibrationResult(False, None, share, 0.0, "none", "no floor plane in the depth")
        up_f, h, w = plane.up, plane.height_m, None
        method = "depth_plane"
    else:
        h0 = float(np.median(-(pts @ up)))
        up_f, h, w = irls_plane(pts, np.full(len(pts), 0.02), up, h0)
        angle = math.degrees(math.acos(float(np.clip(up_f @ up, -1, 1))))
        method = "imu+depth_plane" if angle < 5.0 else "imu_median"
        if angle >= 5.0:
            h = h0
    res = np.abs(h + pts @ up_f)
    inliers = float((res < 0.03).mean())
    if inliers < MIN_INLIER_SHARE:
        return CalibrationResult(False, None, share, inliers, method,
                                 f"only {inliers:.0%} of the depth lies on one floor plane (need {MIN_INLIER_SHARE:.0%}): "
                                 "something is in the way")
    if not HEIGHT_RANGE_M[0] <= h <= HEIGHT_RANGE_M[1]:
        return CalibrationResult(False, None, share, inliers, method,
                                 f"height {h:.2f} m outside the plausible {HEIGHT_RANGE_M[0]}-{HEIGHT_RANGE_M[1]} m")
    return CalibrationResult(True, round(float(h), 4), share, inliers, method)


def refresh(stored_m: float, fitted_m: float) -> float:
    """Move the stored height slightly towards a good floor fit (walking refresh)."""
    if abs(fitted_m - stored_m) > REFRESH_MAX_DIFF_M:
        return stored_m
    return stored_m + REFRESH_GAIN * (fitted_m - stored_m)


@dataclass
class UserCalibration:
    user: str
    camera_height_m: float
    method: str
    updated_unix_s: float
    samples: int = 1


def default_calibration_dir() -> Path:
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "wayguide" / "obstacles"


class HeightStore:
    """One JSON file per user: ``<dir>/<user>.json``."""

    def __init__(self, directory: str | os.PathLike | None = None) -> None:
        self.dir = Path(directory) if directory else default_calibration_dir()

    def path(self, user: str) -> Path:
        if not re.fullmatch(r"[A-Za-z0-9_.-]{1,64}", user) or user.startswith("."):
            raise InputError(f"calibration user: expected letters, digits, '_', '-', '.', got {user!r}")
        return self.dir / f"{user}.json"

    def load(self, user: str) -> UserCalibration | None:
        p = self.path(user)
        if not p.is_file():
            return None
        try:
            data = json.loads(p.read_text())
            cal = UserCalibration(**data)
        except (ValueError, TypeError) as exc:
            log.error("calibration %s is unreadable (%s): ignoring it, recalibrate", p, exc)
            return None
        if not HEIGHT_RANGE_M[0] <= cal.camera_height_m <= HEIGHT_RANGE_M[1]:
            log.error("calibration %s: height %.2f m is implausible: ignoring it", p, cal.camera_height_m)
            return None
        return cal

    def save(self, cal: UserCalibration) -> Path:
        p = self.path(cal.user)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(asdict(cal), indent=2) + "\n")
        tmp.replace(p)  # atomic: a crash never leaves half a file
        return p

    def store_result(self, user: str, result: CalibrationResult) -> UserCalibration:
        if not result.ok or result.camera_height_m is None:
            raise InputError(f"calibration for {user!r}: expected a successful result, got: {result.reason}")
        prev = self.load(user)
        cal = UserCalibration(user, result.camera_height_m, result.method, time.time(),
                              (prev.samples + 1) if prev else 1)
        self.save(cal)
        return cal


# ------------------------------------------------------------------------------------------
# Online: the height the detector uses, kept right from what the depth shows (node and eval)
# ------------------------------------------------------------------------------------------

#: A frame's floor counts as "clearly visible" for the calibration when the depth fit (with the
#: IMU, accepted or not) had at least this many inlier cells (of at most 2500 fitted) ...
CLEAR_VIEW_MIN_CELLS = 300
#: ... the nearest of them this close (the floor the user stands on, not a road beyond a kerb
#: seen from the kerb: looking 16 deg down the first floor in view is 1.4 m ahead) ...
CLEAR_VIEW_NEAR_M = 1.2
#: ... and no hazard reported ahead (a step in view makes the fit ambiguous).
#: Uncalibrated, any measured height is better than the assumed one: the first floor in view may
#: be this far (walking, the head looks 5-25 deg down: the floor starts 1.1-2.1 m ahead).
ADOPT_NEAR_M = 2.5
#: Uncalibrated: adopt the median of the clear-view heights of the last ADOPT_SPAN_S (several
#: strides: the head bob averages out) once there are at least MIN_FITS of them spanning most of
#: it (VIEW_SPAN_SHARE) and they agree within ADOPT_SPREAD_M (the user never did the looking-down
#: step). In seconds, not frames: the same at 30 fps (~90 fits) and at 10 fps (~30).
ADOPT_SPAN_S = 3.0
MIN_FITS = 20
VIEW_SPAN_SHARE = 0.9
ADOPT_SPREAD_M = 0.03
#: Calibrated: the measured floor disagrees with the stored height when the median of the
#: clear-view heights of the last ADOPT_SPAN_S is more than DISAGREE_M off (twice the head bob)
#: with a spread under ADOPT_SPREAD_M: said at once; after REPLACE_SPAN_S of such views (several
#: separate looks, not one long stare at a lower road) the stored height is replaced.
DISAGREE_M = 0.06
REPLACE_SPAN_S = 20.0
#: Uncalibrated, ADOPT_NEAR_M lets the first floor in view be 2.5 m ahead: walking up to a kerb,
#: its edge goes below the view (1.4-1.7 m ahead) and the road beyond it is then the only ground in
#: view, a continuous plane 10-15 cm lower than the floor under the feet (the crossing walk adopted
#: 1.73 m for a 1.60 m camera this way, and the road, once stepped onto, became a 13 cm
#: "obstacle" all around). The level the user stands on is known from views that saw it: the
#: floor right under the feet (CLEAR_VIEW_NEAR_M) or the floor before a drop-off seen ahead (a
#: drop-off is only reported with floor at the user's level nearer). A view measuring the ground
#: more than this below that level (a higher camera) is the lower ground beyond the step, not the
#: floor: the camera's height above the floor under the feet does not jump by a step. The same
#: above it (the far kerb's pavement seen from the road, the near road edge below the view). The
#: level is the median of such views over the last ADOPT_SPAN_S in which there were some (the
#: last view before the edge leaves the view is a thin strip of floor: its fit slid 10 cm).
LOWER_GROUND_M = DISAGREE_M


@dataclass
class CalibrationEvent:
    kind: str  # "adopted", "refreshed", "disagrees", "replaced"
    height_m: float
    message: str


class OnlineCalibration:
    """Pure state machine: per-frame detector results in, the camera height and events out.

    - no stored height: "uncalibrated" until ADOPT_SPAN_S of clear views agree ("adopted");
    - stored height: nudged by :func:`refresh` from clear views that agree ("refreshed", save now
      and then); clear views that consistently disagree are said ("disagrees", once per episode)
      and after REPLACE_SPAN_S of them the measured height replaces the stored one ("replaced").
    """

    def __init__(self, height_m: float | None, default_height_m: float, refresh_enabled: bool = True) -> None:
        self.calibrated = height_m is not None
        self.height_m = float(height_m) if height_m is not None else float(default_height_m)
        self.refresh_enabled = refresh_enabled
        self._views: list[tuple[float, float]] = []  # (stamp_s, measured height) of clear views
        self._disagree_since_s: float | None = None
        self.disagreeing = False
        #: The camera height above the level the user was last seen standing on (see LOWER_GROUND_M).
        self.level_m: float | None = None
        self._level_views: list[tuple[float, float]] = []

    @staticmethod
    def clear_view(res, near_m: float = CLEAR_VIEW_NEAR_M) -> bool:
        return (res.measured_height_m is not None and res.fit_cells >= CLEAR_VIEW_MIN_CELLS
                and res.fit_near_m is not None and res.fit_near_m <= near_m
                and not any(h.sector == "ahead" for h in res.hazards))

    @staticmethod
    def sees_step_down(res) -> bool:
        """The depth confirmed the floor and a drop-off ahead with that floor before it: the fit is
        of the level the user stands on (not the lower ground beyond)."""
        return (bool(getattr(res, "floor_visible", False)) and res.measured_height_m is not None
                and res.fit_cells >= CLEAR_VIEW_MIN_CELLS
                and any(c.sector == "ahead" and c.kind == "drop_off" for c in getattr(res, "candidates", ())))

    def update(self, res, stamp_s: float) -> CalibrationEvent | None:
        if self.clear_view(res) or self.sees_step_down(res):
            self._level_views.append((stamp_s, float(res.measured_height_m)))
            while self._level_views[0][0] < stamp_s - ADOPT_SPAN_S:
                self._level_views.pop(0)
            self.level_m = float(np.median([v[1] for v in self._level_views]))
        if not self.clear_view(res, CLEAR_VIEW_NEAR_M if self.calibrated else ADOPT_NEAR_M):
            return None
        h = float(res.measured_height_m)
        if not self.calibrated and self.level_m is not None and abs(h - self.level_m) > LOWER_GROUND_M:
            return None  # ground beyond a step (lower or higher), not the floor under the feet
        self._views.append((stamp_s, h))
        while self._views and self._views[0][0] < stamp_s - ADOPT_SPAN_S:
            self._views.pop(0)
        if not self.calibrated:
            return self._adopt()
        hs = np.array([v[1] for v in self._views])
        if self._enough_views() and float(np.percentile(hs, 90) - np.percentile(hs, 10)) <= 2 * ADOPT_SPREAD_M:
            med = float(np.median(hs))
            if abs(med - self.height_m) > DISAGREE_M:
                if self._disagree_since_s is None:
                    self._disagree_since_s = self._views[0][0]
                if stamp_s - self._disagree_since_s >= REPLACE_SPAN_S:
                    old = self.height_m
                    self.height_m, self._disagree_since_s, self.disagreeing = round(med, 4), None, False
                    self._views.clear()
                    return CalibrationEvent("replaced", self.height_m,
                                            f"stored camera height {old:.2f} m replaced by the measured floor: "
                                            f"{self.height_m:.2f} m")
                if not self.disagreeing:
                    self.disagreeing = True
                    return CalibrationEvent("disagrees", med, f"measured floor says camera height {med:.2f} m, "
                                            f"stored {self.height_m:.2f} m: calibration may be stale (other user?)")
                return None
            self._disagree_since_s, self.disagreeing = None, False
        if self.refresh_enabled and abs(h - self.height_m) <= REFRESH_MAX_DIFF_M:
            new = refresh(self.height_m, h)
            if new != self.height_m:
                self.height_m = new
                return CalibrationEvent("refreshed", new, "")
        return None

    def _enough_views(self) -> bool:
        return (len(self._views) >= MIN_FITS
                and self._views[-1][0] - self._views[0][0] >= VIEW_SPAN_SHARE * ADOPT_SPAN_S)

    def _adopt(self) -> CalibrationEvent | None:
        if not self._enough_views():
            return None
        hs = np.array([v[1] for v in self._views])
        if float(hs.max() - hs.min()) > 2 * ADOPT_SPREAD_M or float(hs.std()) > ADOPT_SPREAD_M:
            return None
        self.height_m = round(float(np.median(hs)), 4)
        self.calibrated = True
        self._views.clear()
        return CalibrationEvent("adopted", self.height_m,
                                f"camera height {self.height_m:.3f} m from {len(hs)} floor fits while walking")
