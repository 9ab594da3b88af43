"""The theoretical floor: expected depth of the floor for every pixel, and fitting it to depth.

The floor is the plane ``up . P = -h`` in the camera frame (``up`` = world-up in the camera
frame, unit; ``h`` = camera height above the floor). A pixel (u, v) looks along
``r = ((u - cx) / fx, (v - cy) / fy, 1)``; RealSense depth is the z coordinate, so the point is
``P = z r`` and the floor is met at

    z_floor(u, v) = h / -(up . r)          (only where up . r < 0: below the horizon)

Pitch and roll both enter through ``up``. With roll = 0, ``up . r`` depends on the row only, which
is the paper's per-row table (section VIII): :func:`row_table` keeps it as a fast path.
The height of any measured point above the floor is ``h + z (up . r)``, which is what the
classes are decided on (tolerance growing with distance, see :func:`floor_tolerance_m`).

:func:`fit_floor` refines (up, h) from the depth itself: a robust (Tukey IRLS) plane fit seeded
with the IMU prior, bounded to small corrections; with no usable IMU a seeded RANSAC finds the
floor from depth alone.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from services.obstacles.attitude import angles_from_up
from wayguide.geometry import Intrinsics

log = logging.getLogger(__name__)

#: Tukey biweight cut-off in units of the local tolerance (about 4.7 sigma of a Gaussian).
TUKEY_C = 2.5
#: IRLS iterations: the prior is close, three or four suffice.
IRLS_ITERATIONS = 4
#: A fit needs this many floor cells spread over at least FIT_MIN_SPREAD_M in two directions.
FIT_MIN_POINTS = 40
FIT_MIN_SPREAD_M = 0.4
#: RANSAC without IMU: hypotheses (seeded, deterministic) and the plausible camera set-ups.
RANSAC_ITERATIONS = 80
#: Without gravity, looking straight down at a floor and straight at a wall look the same: a
#: head-worn camera walking looks between 15 deg up and 70 deg down with under 30 deg of roll.
RANSAC_PITCH_RANGE_DEG = (-15.0, 70.0)
RANSAC_MAX_ROLL_DEG = 30.0
RANSAC_HEIGHT_RANGE_M = (0.5, 2.3)
RANSAC_INLIER_M = 0.04
RANSAC_BELOW_M = 0.12
RANSAC_BELOW_PENALTY = 3
RANSAC_MAX_BELOW_SHARE = 0.05
#: The IMU + calibration prior of the depth fit (a MAP fit, not a free one): a strip of floor far
#: ahead (looking up, a wall or a road close in front) determines "height minus distance x pitch"
#: well but not height and pitch apart, and a free fit slides along that valley (seen: 11 cm and
#: 2 deg off, the whole floor then a "drop-off"). The prior picks the plane nearest to it there.
#: Attitude: the complementary filter's error while walking (rms 1-1.5 deg, p99 ~2.5 deg).
PRIOR_ATTITUDE_SIGMA_DEG = 2.0
#: Calibrated height: head bob (3-5 cm peak to peak) and posture.
PRIOR_HEIGHT_SIGMA_M = 0.03
#: Uncalibrated: the height is known only roughly (user height minus a forehead mount).
UNCALIBRATED_HEIGHT_SIGMA_M = 0.3
#: Depth cells are not independent measurements (stereo matching windows, smooth error
#: patterns): against the prior the data weigh as at most this many independent points.
FIT_EFFECTIVE_POINTS = 200


@dataclass
class FloorPlane:
    up: np.ndarray  # world-up in the camera frame (unit)
    height_m: float  # camera height above this plane
    source: str  # "imu", "imu+depth", "depth", "none"
    inliers: int = 0
    residual_m: float | None = None
    #: Covariance of (height, tilt along e1, tilt along e2) (m^2, rad^2), e1/e2 = ``basis``;
    #: None = not known (depth-only fits). The floor height of a point P is then uncertain by
    #: sqrt(J C J^T), J = (1, P.e1, P.e2): small where the depth saw floor, growing away from it.
    cov: np.ndarray | None = None
    basis: tuple[np.ndarray, np.ndarray] | None = None
    #: How far the depth fit moved the prior (deg, m); None without a prior.
    correction: tuple[float, float] | None = None

    def angles_deg(self) -> tuple[float, float]:
        return angles_from_up(self.up)


def tangent_basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to ``up`` and to each other (explicit crosses: called per fit step)."""
    ux, uy, uz = float(up[0]), float(up[1]), float(up[2])
    if abs(ux) < 0.9:  # e1 = up x (1, 0, 0)
        e1 = np.array([0.0, uz, -uy])
    else:  # e1 = up x (0, 1, 0)
        e1 = np.array([-uz, 0.0, ux])
    e1 /= math.sqrt(float(e1 @ e1))
    e2 = np.array([uy * e1[2] - uz * e1[1], uz * e1[0] - ux * e1[2], ux * e1[1] - uy * e1[0]])
    return e1, e2


def prior_plane(up: np.ndarray, height_m: float, height_known: bool) -> FloorPlane:
    """The IMU + calibration plane alone, with its uncertainty."""
    sh = PRIOR_HEIGHT_SIGMA_M if height_known else UNCALIBRATED_HEIGHT_SIGMA_M
    sa = math.radians(PRIOR_ATTITUDE_SIGMA_DEG)
    return FloorPlane(np.asarray(up, float), float(height_m), "imu", cov=np.diag([sh * sh, sa * sa, sa * sa]),
                      basis=tangent_basis(np.asarray(up, float)))


def up_dot_ray(intr: Intrinsics, up: np.ndarray) -> np.ndarray:
    """``up . r`` for every pixel (H x W float32); the floor is below the horizon where < 0."""
    xs, ys = intr.rays()
    return (np.float32(up[0]) * xs + np.float32(up[1]) * ys + np.float32(up[2])).astype(np.float32)


def expected_floor_depth(intr: Intrinsics, up: np.ndarray, height_m: float) -> np.ndarray:
    """Theoretical floor depth (z, metres) per pixel; 0 where the ray never meets the floor."""
    d = up_dot_ray(intr, up)
    out = np.zeros(d.shape, np.float32)
    below = d < -1e-6
    out[below] = np.float32(height_m) / -d[below]
    return out


def row_table(intr: Intrinsics, pitch_deg: float, height_m: float) -> np.ndarray:
    """The paper's fast path: floor depth per image row for a camera with no roll (length H)."""
    p = math.radians(pitch_deg)
    _, ys = intr.rays()
    d = (-math.cos(p) * ys[:, 0] - math.sin(p)).astype(np.float32)
    out = np.zeros(d.shape, np.float32)
    below = d < -1e-6
    out[below] = np.float32(height_m) / -d[below]
    return out


def height_above_floor(depth_m: np.ndarray, d_up: np.ndarray, height_m: float) -> np.ndarray:
    """Height of each measured point above the floor (``h + z up.r``); NaN where no depth."""
    out = np.float32(height_m) + depth_m * d_up
    out[depth_m <= 0] = np.nan
    return out


def floor_tolerance_m(distance_m: np.ndarray, base_m: float, per_m: float, per_m2: float) -> np.ndarray:
    """Allowed |height| of a floor point at horizontal distance d: noise and attitude error grow."""
    return base_m + per_m * distance_m + per_m2 * distance_m * distance_m


def _tukey(u: np.ndarray) -> np.ndarray:
    w = 1.0 - (u / TUKEY_C) ** 2
    return np.where(np.abs(u) < TUKEY_C, w * w, 0.0)


def _weighted_plane(points: np.ndarray, weights: np.ndarray, up_hint: np.ndarray) -> tuple[np.ndarray, float] | None:
    wsum = float(weights.sum())
    if wsum <= 1e-9:
        return None
    mu = (points * weights[:, None]).sum(0) / wsum
    q = points - mu
    cov = (q * weights[:, None]).T @ q  # 3 x 3
    evals, evecs = np.linalg.eigh(cov)
    n = evecs[:, 0]
    if float(n @ up_hint) < 0:
        n = -n
    return n / np.linalg.norm(n), float(-n @ mu)


def _spread_ok(points: np.ndarray, up: np.ndarray) -> bool:
    """Inliers must span the floor in two directions, or the plane's tilt is not determined."""
    q = points - points.mean(0)
    q = q - np.outer(q @ up, up)
    cov = q.T @ q / max(1, len(points))
    evals = np.sort(np.linalg.eigvalsh(cov))
    return bool(math.sqrt(max(evals[1], 0.0)) * 2 > FIT_MIN_SPREAD_M / 2 and math.sqrt(max(evals[2], 0.0)) * 2 > FIT_MIN_SPREAD_M)


def irls_plane(points: np.ndarray, scale_m: np.ndarray, up0: np.ndarray, h0: float,
               iterations: int = IRLS_ITERATIONS, first_scale_m: np.ndarray | None = None
               ) -> tuple[np.ndarray, float, np.ndarray]:
    """Tukey-IRLS plane fit started at (up0, h0). Returns (up, h, weights).

    ``first_scale_m`` (wider) is used for the first iterations, halving towards ``scale_m``, so a
    prior that is a few degrees off still catches the floor (graduated non-convexity).
    """
    up, h = up0.astype(float), float(h0)
    w = np.zeros(len(points))
    for it in range(iterations):
        res = h + points @ up
        scale = scale_m
        if first_scale_m is not None:
            scale = np.maximum(scale_m, first_scale_m * 0.5 ** it)
        w = _tukey(res / scale)
        fit = _weighted_plane(points, w, up0)
        if fit is None:
            break
        up, h = fit
    res = h + points @ up
    w = _tukey(res / scale_m)
    return up, h, w


def map_plane(points: np.ndarray, scale_m: np.ndarray, up0: np.ndarray, h0: float, sigma_h_m: float,
              sigma_att_rad: float, iterations: int = IRLS_ITERATIONS + 1, first_scale_m: np.ndarray | None = None
              ) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Robust (Tukey IRLS) plane fit with a Gaussian prior on (h, up) around (h0, up0).

    Each iteration linearises the residual ``h + P.up`` in (dh, a, b), ``up' = up + a e1 + b e2``,
    and solves the weighted normal equations with the prior terms added (Gauss-Newton MAP).
    ``first_scale_m`` (wider) is used first, halving towards ``scale_m`` (graduated non-convexity).
    Returns (up, h, weights, covariance of (dh, a, b), (e1, e2)).
    """
    up0 = np.asarray(up0, float)
    up, h = up0.copy(), float(h0)
    prior_inf = np.diag([1.0 / sigma_h_m ** 2, 1.0 / sigma_att_rad ** 2, 1.0 / sigma_att_rad ** 2])
    cov = np.linalg.inv(prior_inf)
    e1, e2 = tangent_basis(up)
    w = np.zeros(len(points))
    for it in range(iterations + 1):
        last = it == iterations
        scale = scale_m
        if first_scale_m is not None and not last:
            scale = np.maximum(scale_m, first_scale_m * 0.5 ** it)
        e1, e2 = tangent_basis(up)
        r = h + points @ up
        w = _tukey(r / scale)
        n_in = float(np.count_nonzero(w > 0.05))
        # Correlated cells: the data together weigh as at most FIT_EFFECTIVE_POINTS points.
        wd = w / (scale * scale) * min(1.0, FIT_EFFECTIVE_POINTS / max(n_in, 1.0))
        q1, q2 = points @ e1, points @ e2
        w1, w2 = wd * q1, wd * q2
        s0, s1, s2 = float(wd.sum()), float(w1.sum()), float(w2.sum())
        s11, s12, s22 = float(w1 @ q1), float(w1 @ q2), float(w2 @ q2)
        A = np.array([[s0, s1, s2], [s1, s11, s12], [s2, s12, s22]]) + prior_inf
        g = -np.array([float(wd @ r), float(w1 @ r), float(w2 @ r)])
        g += prior_inf @ np.array([h0 - h, up0 @ e1, up0 @ e2])
        cov = np.linalg.inv(A)
        if last:
            break
        dh, a, b = cov @ g
        h += float(dh)
        up = up + a * e1 + b * e2
        up /= np.linalg.norm(up)
    return up, h, w, cov, (e1, e2)


def fit_floor(points: np.ndarray, horiz_m: np.ndarray, prior_up: np.ndarray | None, prior_h: float,
              tol_fn, max_angle_deg: float, max_dh_m: float, height_known: bool,
              band_m: np.ndarray | None = None) -> FloorPlane | None:
    """Refine the floor from candidate points (N x 3, camera frame) near the prior plane.

    ``horiz_m``: each point's horizontal distance under the prior (for the tolerance);
    ``band_m``: the band the candidates were selected in (the first IRLS iterations' width).
    Returns None when the depth does not determine a floor that agrees with the prior.
    """
    if prior_up is None:
        return ransac_floor(points, prior_h if height_known else None, tol_fn)
    return fit_floor_prior(points, horiz_m, prior_up, prior_h, tol_fn, max_angle_deg, max_dh_m, height_known,
                           band_m)[0]


@dataclass
class PriorFit:
    """What the depth said about the floor near the prior, accepted or not (for the status)."""

    plane: FloorPlane | None  # the fit, unbounded (None: too little floor-like depth)
    reason: str = ""  # why it was not accepted ("" = accepted)
    near_m: float | None = None  # 5th percentile of the inliers' horizontal distance
    height_disagrees: bool = False  # rejected only for its height (vs the calibration)


def fit_floor_prior(points: np.ndarray, horiz_m: np.ndarray, prior_up: np.ndarray, prior_h: float, tol_fn,
                    max_angle_deg: float, max_dh_m: float, height_known: bool,
                    band_m: np.ndarray | None = None) -> tuple[FloorPlane | None, PriorFit]:
    """:func:`fit_floor` with a prior; also returns the unbounded fit and why it was rejected."""
    if len(points) < FIT_MIN_POINTS:
        return None, PriorFit(None, "too little floor-like depth")
    scale = tol_fn(horiz_m) * 0.6
    wide = (band_m if band_m is not None else 3 * scale) / TUKEY_C
    sigma_h = PRIOR_HEIGHT_SIGMA_M if height_known else UNCALIBRATED_HEIGHT_SIGMA_M
    up, h, w, cov, basis = map_plane(points, scale, prior_up, prior_h, sigma_h, math.radians(PRIOR_ATTITUDE_SIGMA_DEG),
                                     IRLS_ITERATIONS + 1, wide)
    inl = w > 0.05
    n_in = int(inl.sum())
    angle = math.degrees(math.acos(float(np.clip(up @ prior_up, -1.0, 1.0))))
    res = h + points[inl] @ up
    plane = FloorPlane(up, h, "imu+depth", n_in, float(np.sqrt(np.mean(res * res))) if n_in else None, cov, basis,
                       (round(angle, 3), round(h - prior_h, 4)))
    near = float(np.percentile(horiz_m[inl], 5)) if n_in else None
    if n_in < FIT_MIN_POINTS:
        return None, PriorFit(plane, f"only {n_in} floor cells fit", near)
    if angle > max_angle_deg:
        log.debug("floor fit rejected: %.1f deg from the IMU (max %.1f)", angle, max_angle_deg)
        return None, PriorFit(plane, f"floor {angle:.1f} deg from the IMU (max {max_angle_deg:.1f})", near)
    if height_known and abs(h - prior_h) > max_dh_m:
        log.debug("floor fit rejected: height %.3f m vs calibrated %.3f m", h, prior_h)
        what = "lower" if h > prior_h else "higher"
        return None, PriorFit(plane, f"the ground in view is {abs(h - prior_h):.2f} m {what} than the calibrated "
                                     "height (a step, or a stale calibration)", near, True)
    return plane, PriorFit(plane, "", near)


def ransac_floor(points: np.ndarray, known_h: float | None, tol_fn, seed: int = 0,
                 pitch_range_deg: tuple[float, float] = RANSAC_PITCH_RANGE_DEG) -> FloorPlane | None:
    """Floor from depth alone (no IMU): seeded RANSAC among plausible head-worn set-ups."""
    n = len(points)
    if n < FIT_MIN_POINTS:
        return None
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(RANSAC_ITERATIONS, 3))
    a, b, c = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-6
    normals[ok] /= norms[ok, None]
    # Orient each normal so that the camera (origin) is on its positive side: h = -n.a > 0.
    hs = -(normals * a).sum(1)
    flip = hs < 0
    normals[flip] *= -1
    hs[flip] *= -1
    pitch = np.degrees(np.arcsin(np.clip(-normals[:, 2], -1, 1)))
    roll = np.degrees(np.arctan2(-normals[:, 0], -normals[:, 1]))
    plausible = (ok & (hs >= RANSAC_HEIGHT_RANGE_M[0]) & (hs <= RANSAC_HEIGHT_RANGE_M[1])
                 & (pitch >= pitch_range_deg[0]) & (pitch <= pitch_range_deg[1])
                 & (np.abs(roll) <= RANSAC_MAX_ROLL_DEG))
    cand = np.flatnonzero(plausible)
    if len(cand) == 0:
        return None
    res = hs[cand][:, None] + normals[cand] @ points.T  # signed heights, hypotheses x points
    # The camera cannot see through the floor: points far below a hypothesis count against it
    # (a wall taken for the floor has the rest of the room "under" it).
    score = (np.abs(res) < RANSAC_INLIER_M).sum(1) - RANSAC_BELOW_PENALTY * (res < -RANSAC_BELOW_M).sum(1)
    score = score.astype(float)
    if known_h is not None:
        score *= np.exp(-((hs[cand] - known_h) / 0.15) ** 2)
    if score.max() < FIT_MIN_POINTS:
        return None
    i = cand[int(np.argmax(score))]
    best = (normals[i], float(hs[i]))
    up, h = best
    horiz = np.linalg.norm(points - np.outer(points @ up, up), axis=1)
    up, h, w = irls_plane(points, tol_fn(horiz) * 0.6, up, h)
    inl = w > 0.05
    if int(inl.sum()) < FIT_MIN_POINTS or not _spread_ok(points[inl], up):
        return None
    pitch, roll = angles_from_up(up)
    if not (pitch_range_deg[0] <= pitch <= pitch_range_deg[1]) or abs(roll) > RANSAC_MAX_ROLL_DEG \
            or not RANSAC_HEIGHT_RANGE_M[0] <= h <= RANSAC_HEIGHT_RANGE_M[1]:
        return None
    below = float(((h + points @ up) < -RANSAC_BELOW_M).mean())
    if below > RANSAC_MAX_BELOW_SHARE:
        log.debug("depth-only floor rejected: %.0f%% of the points lie under it", 100 * below)
        return None
    res = h + points[inl] @ up
    return FloorPlane(up, h, "depth", int(inl.sum()), float(np.sqrt(np.mean(res * res))))
