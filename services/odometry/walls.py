"""Heading from walls: the directions of vertical planes as landmarks of heading.

The visual chain's heading is a random walk (~0.08 deg per keyframe on the simulated walks, a
keyframe every ~0.4 m), and the heading error turns every later step: that is nearly all of the
final drift. A built environment holds what a random walk does not: walls, facades, kerb risers,
parked cars' sides are vertical planes that do not turn. Their direction, measured from depth in
the gravity-aligned world, is an absolute reference of heading for as long as they are in view.

Per frame (:func:`vertical_plane_directions`): planes fitted to the inverse depth (affine on a
plane) in 40-pixel windows of a coarse grid of blocks, kept where the fit is within the noise,
turned into the world with the current attitude; the near-vertical ones vote, weighted by their
precision, for their azimuth modulo 180 deg (the two sides of a street face opposite ways but
are one direction). Peaks of that histogram with enough support are the directions of the
planes in view, each the direction of the mean of its votes' n / d (unbiased: linear in the
measured inverse depth).

:class:`WallHeading` is a Kalman filter of the heading error and the directions seen so far
(landmarks; a new direction becomes one once seen :data:`CANDIDATE_FRAMES` frames in a row). No
angle between walls is assumed (not Manhattan): a plane not near a landmark is a landmark of its
own. A measured direction near a landmark measures the heading error; the heading error grows as
the visual chain's random walk between measurements. The filter's estimate of the heading error
is applied to the pose every frame. The association gate is the innovation's sigma with one
frame's own noise, which grows with the path walked since the landmark was seen; a direction
beyond the gate but not clearly apart from the landmark is ambiguous and used for nothing; a
landmark unseen for LANDMARK_EXPIRY_M walked is dropped.

Where it fails: a plane near a landmark's direction that is not parallel to it (the next
building of a street, turned by a fraction of a degree) is taken for it and pulls the heading,
and the landmark, by that angle: building by building the heading follows the street's bends.
On simulated streets whose buildings are turned by up to 3 deg this is worse than the chain alone
(services/odometry/README.md, "Why it is off"), so ``[odometry].wall_heading`` is off by default.
Large planar bodies that move and turn (a bus turning) could mislead too while they fill the
view. Outside built structure (open space, vegetation) there are no peaks and the chain runs alone.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np

from services.odometry.pose import exp_so3
from wayguide.geometry import Intrinsics

log = logging.getLogger(__name__)

#: The depth image is reduced to blocks GRID_PX apart (80 x 60 at 640 x 480): the mean depth of
#: the BLOCK_PX x BLOCK_PX pixels around each (at least BLOCK_MIN_VALID of them in range).
GRID_PX = 8
BLOCK_PX = 5
BLOCK_MIN_VALID = 0.6
#: The D455's depth noise is correlated over ~3 px: a mean of n pixels has ~n / 8 independent values.
PIXELS_PER_INDEPENDENT = 8.0
#: A plane is fitted to the inverse depth of the blocks in a window of 2 FIT_RADIUS + 1 blocks
#: (40 px: a long baseline, so a precise direction even for a far wall seen at a grazing angle),
#: at least FIT_MIN_SHARE of them valid; the window is on a plane when the fit's residual per
#: degree of freedom is under FIT_MAX_CHI2 (in units of the modelled noise, which grows at grazing
#: angles beyond the model: hence a loose bound; an edge or a corner is far beyond it).
FIT_RADIUS = 2
FIT_MIN_SHARE = 0.8
FIT_MAX_CHI2 = 9.0
#: A normal within this angle of horizontal is on a vertical surface (walls; kerb risers).
VERTICAL_MAX_TILT_DEG = 10.0
#: Histogram of azimuths (mod 180 deg): bin width and smoothing (it only finds a peak's bin).
BIN_DEG = 0.5
SMOOTH_DEG = 1.0
#: A peak's votes: the spread (MAD) of those within PEAK_SEARCH_DEG of its bin, then the weighted
#: mean of those within PEAK_WINDOW_SIGMAS spreads (at least PEAK_WINDOW_MIN_DEG), recentred
#: PEAK_REFINE_ITERATIONS times. Two planes closer than the window are one direction.
PEAK_SEARCH_DEG = 10.0
PEAK_WINDOW_SIGMAS = 3.0
PEAK_WINDOW_MIN_DEG = 1.5
PEAK_REFINE_ITERATIONS = 4
MAD_TO_SIGMA = 1.4826
#: A peak is a plane direction with at least this many blocks and this share of the vertical
#: surfaces' weight (a small planar object is no reference).
PEAK_MIN_BLOCKS = 60
PEAK_MIN_SHARE = 0.15
#: At most this many peaks are looked for (a share of PEAK_MIN_SHARE allows six at most).
MAX_PEAKS = 6
#: A measured direction's noise never counts as lower than this (systematic depth errors,
#: a facade's relief): one frame cannot claim more than this precision.
MEASUREMENT_FLOOR_DEG = 0.1
#: A new direction becomes a landmark once seen this many frames in a row (0.5 s at 30 Hz),
#: within CANDIDATE_SPREAD_DEG of its running mean.
CANDIDATE_FRAMES = 15
CANDIDATE_SPREAD_DEG = 0.5
#: The visual chain's heading random walk, per square root of metre walked (0.083 deg per
#: keyframe every ~0.4 m on the simulated walks, services/odometry/README.md, i.e. 0.13), with
#: margin; and per degree turned (the focal length's error makes rotations ~0.5 % wrong).
DRIFT_DEG_PER_SQRT_M = 0.2
DRIFT_PER_DEG_TURNED = 0.01
#: One frame's measured direction is no better than this (1-sigma): with the true attitude, the
#: walls' direction scatters 0.03 deg from frame to frame in a corridor 2 m wide and 0.17 deg in a
#: street 7 m wide (simulated D455 depth, tuning seeds 104 and 101).
MEASUREMENT_SIGMA_MIN_DEG = 0.1
#: ... and successive frames' errors are not independent (the same wall, a slowly changing
#: view): each frame counts as 1 / CORRELATED_FRAMES of an independent measurement.
CORRELATED_FRAMES = 10
#: A direction is the landmark's when its innovation is within MATCH_SIGMAS sigma (and at least
#: MATCH_MIN_DEG); within twice that it is ambiguous (used for nothing); beyond, a new direction.
MATCH_MIN_DEG = 0.3
MATCH_SIGMAS = 3.0
#: At most this many landmarks are kept (the one seen longest ago goes first).
MAX_LANDMARKS = 16
#: A landmark unseen for this far walked is dropped (the heading's drift since, ~0.3 deg, is as
#: large as the angle between neighbouring buildings; they would be taken for one another).
LANDMARK_EXPIRY_M = 2.0


@dataclass
class PlaneDirection:
    azimuth_deg: float  # in [0, 180): the world azimuth of the plane's normal, mod 180
    sigma_deg: float
    blocks: int
    share: float


def wrap180(a_deg: float | np.ndarray) -> float | np.ndarray:
    """An angle difference modulo 180 deg, in [-90, 90)."""
    out = (np.asarray(a_deg, float) + 90.0) % 180.0 - 90.0
    return out if isinstance(a_deg, np.ndarray) else float(out)


def block_grid(depth_m: np.ndarray, intr: Intrinsics, min_m: float, max_m: float,
               depth_sigma) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The depth image on a grid of blocks GRID_PX apart: (inverse depth of each block's mean
    depth, its sigma, the block centres' pixel offsets from the principal point u and v);
    a block with less than BLOCK_MIN_VALID of its pixels in range has sigma inf."""
    d = depth_m.astype(np.float32)
    valid = ((d >= min_m) & (d <= max_m)).astype(np.float32)
    k = (BLOCK_PX, BLOCK_PX)
    s = cv2.boxFilter(d * valid, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    c = cv2.boxFilter(valid, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    h, w = d.shape
    off = GRID_PX // 2
    vs, us = np.arange(off, h, GRID_PX), np.arange(off, w, GRID_PX)
    sg, cg = s[np.ix_(vs, us)].astype(np.float64), c[np.ix_(vs, us)].astype(np.float64)
    ok = cg >= BLOCK_MIN_VALID * BLOCK_PX * BLOCK_PX
    z = np.where(ok, sg / np.maximum(cg, 1.0), 1.0)
    # the mean of n pixels of correlated noise: ~n / 8 independent values (the D455's noise is
    # correlated over ~3 px), at least one
    sig_z = depth_sigma(z) / np.sqrt(np.maximum(cg / PIXELS_PER_INDEPENDENT, 1.0))
    inv = np.where(ok, 1.0 / z, 0.0)
    inv_sig = np.where(ok, sig_z / z**2, np.inf)
    uu, vv = np.meshgrid(us - intr.cx_px, vs - intr.cy_px)
    return inv, inv_sig, uu, vv


def vertical_plane_directions(depth_m: np.ndarray, intr: Intrinsics, R_w_c: np.ndarray, min_m: float,
                              max_m: float, depth_sigma) -> list[PlaneDirection]:
    """Directions (world azimuth of the normal, mod 180 deg) of the vertical planes in view.

    A plane n.X = -d (n toward the camera) has inverse depth w = -(n . ray) / d, affine in the
    pixel. Around every block, a window of (2 FIT_RADIUS + 1)^2 blocks is fitted with
    w = a u + b v + c (weighted least squares, u and v from the principal point); where the fit
    is within the noise (a plane) m = (a fx, b fy, c) = -n / d. m is linear in the measured
    inverse depth, so the mean of many windows' m is unbiased, where their normalised normals
    are not (depth noise along the rays of a surface seen at a grazing angle tilts each
    window's normal toward the rays)."""
    inv, inv_sig, uu, vv = block_grid(depth_m, intr, min_m, max_m, depth_sigma)
    q = np.where(np.isfinite(inv_sig), 1.0 / inv_sig**2, 0.0)
    k = (2 * FIT_RADIUS + 1, 2 * FIT_RADIUS + 1)

    def box(x):
        return cv2.boxFilter(x, cv2.CV_64F, k, normalize=False, borderType=cv2.BORDER_CONSTANT)

    n_ok = box((q > 0).astype(np.float64))
    S = [box(q), box(q * uu), box(q * vv), box(q * uu * uu), box(q * uu * vv), box(q * vv * vv)]
    Sw, Suw, Svw, Sww = box(q * inv), box(q * uu * inv), box(q * vv * inv), box(q * inv * inv)
    s0, su, sv, suu, suv, svv = S
    A = np.stack([np.stack([suu, suv, su], -1), np.stack([suv, svv, sv], -1), np.stack([su, sv, s0], -1)], -2)
    rhs = np.stack([Suw, Svw, Sw], -1)
    full = n_ok >= FIT_MIN_SHARE * k[0] * k[1]
    with np.errstate(invalid="ignore", over="ignore"):
        det = np.linalg.det(np.where(full[..., None, None], A, np.eye(3)))
    use = full & (np.abs(det) > 0)
    if use.sum() < PEAK_MIN_BLOCKS:
        return []
    rhs = rhs[use]
    cov = np.linalg.inv(A[use])  # the normal matrix's inverse: the solution's covariance
    theta = np.einsum("nij,nj->ni", cov, rhs)  # (a, b, c)
    # weighted residual sum of squares: sum q w^2 - theta . rhs; per degree of freedom
    chi2 = (Sww[use] - np.einsum("ni,ni->n", theta, rhs)) / np.maximum(n_ok[use] - 3.0, 1.0)
    plane = chi2 < FIT_MAX_CHI2
    cov, theta = cov[plane], theta[plane]
    v = -np.column_stack([theta[:, 0] * intr.fx_px, theta[:, 1] * intr.fy_px, theta[:, 2]])  # n / d, camera
    var = cov[:, 0, 0] * intr.fx_px**2 + cov[:, 1, 1] * intr.fy_px**2 + cov[:, 2, 2]
    weight = 1.0 / var
    vw = v @ R_w_c.T
    norm = np.linalg.norm(vw, axis=1)
    good = norm > 1e-12
    vw, weight, norm = vw[good], weight[good], norm[good]
    vertical = np.abs(vw[:, 1]) < math.sin(math.radians(VERTICAL_MAX_TILT_DEG)) * norm
    if vertical.sum() < PEAK_MIN_BLOCKS:
        return []
    vw, weight = vw[vertical], weight[vertical]
    az = np.degrees(np.arctan2(vw[:, 0], vw[:, 2])) % 180.0
    return _peaks(az, weight, vw[:, [0, 2]])


def _peaks(az_deg: np.ndarray, weight: np.ndarray, vec: np.ndarray) -> list[PlaneDirection]:
    """The plane directions among the votes (``az_deg``; ``vec``: each vote's horizontal n / d,
    world x and z): the strongest histogram peak, its votes those within a window sized to their
    spread around it, the direction that of their weighted mean ``vec`` (folded to one side);
    the votes removed, and again (at most MAX_PEAKS times)."""
    nb = int(round(180.0 / BIN_DEG))
    r = int(math.ceil(3 * SMOOTH_DEG / BIN_DEG))
    kern = np.exp(-0.5 * (np.arange(-r, r + 1) * BIN_DEG / SMOOTH_DEG) ** 2)
    total = float(weight.sum())
    left = np.ones(len(az_deg), bool)
    out: list[PlaneDirection] = []
    for _ in range(MAX_PEAKS):
        if left.sum() < PEAK_MIN_BLOCKS:
            break
        a, w, vv = az_deg[left], weight[left], vec[left]
        hist = np.bincount(np.minimum((a / BIN_DEG).astype(int), nb - 1), weights=w, minlength=nb)
        sm = np.convolve(np.concatenate([hist[-r:], hist, hist[:r]]), kern, mode="valid")  # circular
        centre = (int(np.argmax(sm)) + 0.5) * BIN_DEG
        d = wrap180(a - centre)
        near = np.abs(d) <= PEAK_SEARCH_DEG
        if near.sum() < PEAK_MIN_BLOCKS:
            left[np.flatnonzero(left)[near]] = False
            continue
        spread = float(np.median(np.abs(d[near]))) * MAD_TO_SIGMA
        window = float(np.clip(PEAK_WINDOW_SIGMAS * spread, PEAK_WINDOW_MIN_DEG, PEAK_SEARCH_DEG))
        for _it in range(PEAK_REFINE_ITERATIONS):  # weighted mean in the window, recentred
            inw = np.abs(d) <= window
            centre = (centre + float(np.average(d[inw], weights=w[inw]))) % 180.0
            d = wrap180(a - centre)
        inw = np.abs(d) <= window
        left[np.flatnonzero(left)[inw]] = False
        w_in = w[inw]
        axis = np.array([math.sin(math.radians(centre)), math.cos(math.radians(centre))])
        vin = vv[inw]
        vin = np.where((vin @ axis < 0)[:, None], -vin, vin)
        mean = (vin * w_in[:, None]).sum(axis=0)
        centre = math.degrees(math.atan2(mean[0], mean[1])) % 180.0
        share = float(w_in.sum()) / total if total > 0 else 0.0
        if inw.sum() < PEAK_MIN_BLOCKS or share < PEAK_MIN_SHARE:
            continue
        n_eff = float(w_in.sum() ** 2 / np.sum(w_in**2))
        std = float(np.sqrt(np.average(wrap180(a[inw] - centre) ** 2, weights=w_in)))
        out.append(PlaneDirection(float(centre), max(MEASUREMENT_FLOOR_DEG, std / math.sqrt(max(n_eff, 1.0))),
                                  int(inw.sum()), share))
    return out


class WallHeading:
    """A Kalman filter of the heading error and the wall directions (landmarks).

    State: ``e``, the error of the current heading estimate (deg; 0 after every correction,
    since the correction is applied to the pose at once), and each landmark's azimuth. The
    heading error grows as the visual chain's random walk (per metre walked, per degree
    turned); a wall's measured azimuth is landmark + e + noise. At the start e is known to be 0
    (the start defines the world's zero heading), so the first seconds mostly refine the new
    landmarks from many views; later the landmarks hold e. Call :meth:`update` once per frame
    with the frame's plane directions (measured with the current attitude)."""

    def __init__(self):
        self.az = np.zeros(0)  # landmark azimuths (deg, mod 180)
        self.P = np.zeros((1, 1))  # covariance of [e, landmarks...] (deg^2)
        self.last_seen_frame = np.zeros(0, int)
        self.last_seen_path_m = np.zeros(0)
        self.path_m = 0.0
        self.candidates: list[list[float]] = []
        self.frame = 0
        self.corrected_frames = 0

    @property
    def landmarks(self) -> list[float]:
        return [float(a) for a in self.az]

    def _sigma2(self, pl: PlaneDirection) -> float:
        return max(pl.sigma_deg, MEASUREMENT_SIGMA_MIN_DEG) ** 2

    def _r(self, pl: PlaneDirection) -> float:
        return self._sigma2(pl) * CORRELATED_FRAMES

    def update(self, planes: list[PlaneDirection], step_m: float, turned_deg: float) -> tuple[float, str]:
        """(the heading correction to apply now, deg: turn the world azimuths by it; why)."""
        self.frame += 1
        self.path_m += max(step_m, 0.0)
        self.P[0, 0] += DRIFT_DEG_PER_SQRT_M**2 * max(step_m, 0.0) + (DRIFT_PER_DEG_TURNED * turned_deg) ** 2
        self._expire()
        e = 0.0
        used: list[str] = []
        seen: set[int] = set()
        for pl in planes:
            if len(self.az):
                y_all = wrap180(pl.azimuth_deg - (self.az + e))
                j = int(np.argmin(np.abs(y_all)))
                y = float(y_all[j])
                r = self._r(pl)
                k = j + 1
                S_state = self.P[0, 0] + self.P[k, k] + 2 * self.P[0, k]
                S = S_state + r
                # the gate with this frame's own noise, not the correlation-inflated r: a wall
                # seen a moment ago is where the chain says within its (small) drift since, so
                # another plane a few tenths of a degree off (the next building) is not taken
                # for it
                gate = max(MATCH_MIN_DEG, MATCH_SIGMAS * math.sqrt(S_state + self._sigma2(pl)))
                if abs(y) <= gate:
                    H = np.zeros(len(self.P))
                    H[0] = H[k] = 1.0
                    K = self.P @ H / S
                    e += K[0] * y
                    self.az = (self.az + K[1:] * y) % 180.0
                    self.P = self.P - np.outer(K, H @ self.P)
                    self.P = 0.5 * (self.P + self.P.T)
                    self.last_seen_frame[j] = self.frame
                    self.last_seen_path_m[j] = self.path_m
                    used.append(f"{self.az[j]:.0f}")
                    continue
                if abs(y) <= 2 * gate:
                    continue  # ambiguous: another plane or a drifted view of this one
            self._candidate(pl, e, seen)
        self.candidates = [c for i, c in enumerate(self.candidates) if i in seen and c]
        if not used:
            return 0.0, ""
        # the correction is applied to the pose now: the heading error estimate is 0 again (its
        # uncertainty and its correlation with the landmarks stay)
        self.corrected_frames += 1
        return -e, f"heading held by walls at {'/'.join(used)} deg ({e:+.2f} deg corrected)"

    def _candidate(self, pl: PlaneDirection, e: float, seen: set[int]) -> None:
        value = pl.azimuth_deg - e
        for i, c in enumerate(self.candidates):
            if i in seen:
                continue
            mean = c[0] + float(np.mean(wrap180(np.asarray(c) - c[0])))
            if abs(wrap180(value - mean)) <= CANDIDATE_SPREAD_DEG:
                c.append(value)
                seen.add(i)
                if len(c) >= CANDIDATE_FRAMES:
                    self._add_landmark(mean % 180.0, self._r(pl))
                    c.clear()  # made a landmark: dropped at the end of the frame
                return
        self.candidates.append([value])
        seen.add(len(self.candidates) - 1)

    def _add_landmark(self, az: float, r: float) -> None:
        """A landmark az = measured - e: its error is the measurement's minus the heading's."""
        n = len(self.P)
        P = np.zeros((n + 1, n + 1))
        P[:n, :n] = self.P
        P[n, :n] = P[:n, n] = -self.P[0, :n]
        P[n, n] = self.P[0, 0] + r
        self.P = P
        self.az = np.append(self.az, az)
        self.last_seen_frame = np.append(self.last_seen_frame, self.frame)
        self.last_seen_path_m = np.append(self.last_seen_path_m, self.path_m)
        log.debug("wall heading: new landmark at %.2f deg", az)
        if len(self.az) > MAX_LANDMARKS:
            self._drop(np.arange(len(self.az)) != int(np.argmin(self.last_seen_frame)))

    def _expire(self) -> None:
        """Landmarks not seen for LANDMARK_EXPIRY_M walked are dropped: after that the chain's
        drift since is as large as the angle between two buildings of a street, and the next
        plane in that direction could be either."""
        if len(self.az):
            keep = self.path_m - self.last_seen_path_m <= LANDMARK_EXPIRY_M
            if not keep.all():
                self._drop(keep)

    def _drop(self, keep: np.ndarray) -> None:
        idx = np.r_[0, np.flatnonzero(keep) + 1]
        self.P = self.P[np.ix_(idx, idx)]
        self.az = self.az[keep]
        self.last_seen_frame = self.last_seen_frame[keep]
        self.last_seen_path_m = self.last_seen_path_m[keep]


def yaw_about_vertical(angle_deg: float) -> np.ndarray:
    """World rotation about the vertical (y, down) that adds ``angle_deg`` to every azimuth
    atan2(x, z)."""
    return exp_so3((0.0, math.radians(angle_deg), 0.0))


__all__ = ["PlaneDirection", "WallHeading", "vertical_plane_directions", "wrap180", "yaw_about_vertical"]
