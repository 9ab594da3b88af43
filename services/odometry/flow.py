"""Method 2 (paper VI): pixels that stand out, tracked with pyramidal optical flow, depth taken once.

Two modes:

* ``pnp`` (default): the tracked pixels' 3-D positions are taken from depth once, in the keyframe
  where they were first seen; every new frame's 2-D tracks give the 6-DoF pose against that
  keyframe by PnP + RANSAC, refined by Gauss-Newton on the reprojection error plus the depth the
  new frame measures at the tracks (so the translation along the view direction is held by depth,
  not only by parallax). When flow loses the track (large baselines: low frame rate, a fast head
  turn), ORB descriptors are matched between the previous frame and this one instead.
* ``paper``: the paper's own relation, new distance = old distance * (old / new pixel position
  along y, measured from the principal point) * factor, after removing the head rotation measured
  by the gyro; forward motion only, rotation from the gyro. Kept so it can be measured.

The paper's error handling: a speed gate drops points that move faster than a walker could
(dynamic bodies), a rotation faster than ``max_rotation_radps`` resets the tracks, a forward-
backward flow check drops jumps (salt-and-pepper), fewer than ``min_points`` tracked points
trigger a rescan.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from services.odometry import dense as dn
from services.odometry import pose as se3
from services.odometry.config import OdometryConfig
from services.odometry.inputs import Intrinsics

log = logging.getLogger(__name__)

#: Depth noise model sigma_z = a + b z^2 (structured light / active stereo grow with z^2).
DEPTH_SIGMA_A_M = 0.003
DEPTH_SIGMA_B_PER_M = 0.002
#: Pixel noise of a tracked corner (px) used to weight reprojection against depth residuals.
PIXEL_SIGMA_PX = 1.0
#: A track's depth is rejected when its 3x3 neighbourhood spans more than this fraction of it (an edge).
EDGE_DEPTH_SPREAD = 0.05
#: Huber threshold (in sigmas) of the refinement.
HUBER_K = 1.5
REFINE_ITERATIONS = 4
#: With the dense terms: enough for their association gate to shrink to its minimum (dense.py).
DENSE_ITERATIONS = 6
#: The paper's relation needs a pixel some way off the principal row: closer rows give ratios of noise.
PAPER_MIN_OFFSET_PX = 25.0
#: RANSAC iterations / confidence of PnP.
RANSAC_ITERATIONS = 200
RANSAC_CONFIDENCE = 0.999
#: PnP-RANSAC draws from OpenCV's process-wide generator: seeded before every call, the same
#: frames give the same pose whatever else ran in the process (benchmarks differed by 1 % drift
#: between runs of one walk without it).
RANSAC_SEED = 20261213
#: Fewer reference surface points than this (a blank view, no depth): no dense terms.
DENSE_MIN_POINTS = 200
#: Re-tracking from a pose (wide baselines): flow starts at the predicted pixel, so few pyramid
#: levels; a corner found farther than GUIDED_GATE_PX from its prediction is another corner.
GUIDED_LK_LEVELS = 2
GUIDED_GATE_PX = 12.0
#: ... corners of the previous frame sought in the part of it still in view, this many, this far
#: apart (denser than a normal scan: the part may be a quarter of the image), this far from
#: the edges of this frame (a patch must fit).
GUIDED_FEATURES = 400
GUIDED_MIN_DISTANCE_PX = 8
GUIDED_BORDER_PX = 8
#: Confidence reaches 1 at this many inliers.
FULL_CONFIDENCE_INLIERS = 80
#: gyro_gate: a flow step may turn the camera differently from the gyro by at most this much (deg
#: per frame) plus this share of the gyro's rotation (its scale error and mounting, a few %). The
#: gyro's own error per frame is ~0.003 deg of noise and ~0.03 deg of an uncorrected 1 deg/s bias,
#: so only a gross error passes the gate: tracks held by a body moving past close by (a person
#: overtaking at 1 m/s 1.5 m away turns ~1.3 deg per frame against the walls).
GYRO_GATE_DEG = 0.3
GYRO_GATE_SHARE = 0.1
#: keyframe_tracking: the chained flow is refined against the keyframe's image from the chained
#: position, so few pyramid levels; a refinement farther than the gate from it found another corner.
KEYFRAME_LK_LEVELS = 1
KEYFRAME_REFINE_GATE_PX = 2.0
#: gyro_rotation_consensus: the translation found with the gyro's rotation is the world's only
#: if it continues the last step within this speed (m/s) times the frame interval: a head's
#: velocity changes by ~0.1 m/s in a frame and a step's own noise is ~0.1 m/s; a body's own
#: motion (a person walking, ~1 m/s) is 3 cm per frame off.
STEP_CONTINUITY_MPS = 0.4
#: ... judged by the last step solved within this long (s): a walker's velocity holds over a
#: stride's half (~0.3 s), not over seconds.
LAST_STEP_MAX_S = 0.3
#: A point carried across keyframes (carry_points) is fused with each new keyframe's depth, but
#: its depth noise is not taken to fall below this share of one measurement's: a depth camera's
#: error is partly the same from frame to frame (its calibration, the surface's texture), which
#: averaging does not remove.
CARRIED_SIGMA_FLOOR = 0.5
#: ... and only while it fits: its depth now within this many sigmas of where the pose puts it,
#: and its track within this many pixels of its projection (the pose was solved to ~0.3 px).
CARRIED_GATE_SIGMA = 3.0
CARRIED_MAX_OFF_PX = 1.0
#: The tracked image is smoothed by a Gaussian of ``track_prefilter_sigma_px`` before corners are
#: found and flowed (0 = off). The Gaussian's kernel is cut at this many sigmas.
PREFILTER_TRUNCATE_SIGMAS = 3.0
#: skip_refused_cells: the image is cut into square cells this wide (px) to find where a flow
#: step refused its tracks: a person 2-3 m away is ~100-200 px wide at 640x480, so a few cells,
#: and a cell holds ~20 corners at the 6 px spacing, enough to tell a body from a stray outlier.
REFUSED_CELL_PX = 40
#: ... a cell is a body's where at least this many tracks were refused in it since the keyframe
#: (RANSAC's outliers, the speed gate) and they are at least this share of those refused and those
#: still held there: a stray outlier (a track that slid, a depth edge) is alone among inliers.
REFUSED_CELL_MIN_POINTS = 3
REFUSED_CELL_SHARE = 0.5
#: ... and their offsets from where the pose puts them go one way: the length of their sum is at
#: least this share of the sum of their lengths (a body's own motion moves all its points alike;
#: n offsets in random directions give ~1/sqrt(n): 0.41 for 6, 0.33 for 9).
REFUSED_CELL_COHERENCE = 0.7
#: ... and the depth measured at them is off the pose's, one way (the same coherence), by this
#: many sigmas of the depth's noise on average: a body's own motion (a person followed at 1 m/s,
#: 1.6 m ahead, is 3.3 cm per frame off the world's, 4 sigmas); static tracks refused for a
#: tracking error have the pose's depth to within the noise (street 41: the cells the two tests
#: above marked were the floor, walls and parked cars, none a person).
REFUSED_CELL_DEPTH_SIGMAS = 3.0
#: ... and new keyframes take no corners there for this long (s): a person walked behind stays
#: where they are in the image for seconds; a body that left frees the cells after this.
REFUSED_CELL_HOLD_S = 1.0
#: ... except the cells within this many cells' width of the image's edges: there flow's window
#: at the coarsest pyramid level (lk_window_px 15 at 1/4 scale: 30 px each side) is cut by the
#: image edge, and tracks are refused for their tracking error, a few in every keyframe, more
#: than are kept where the view leaves the image (corridor 40, its first 15 s: the side columns
#: were marked in 31 of its 32 keyframes; the offsets there go one way too, so coherence does not
#: tell them from a body).
REFUSED_CELL_BORDER = 1
#: revisit_keyframes: an earlier keyframe is taken again only from within this far (m) and this
#: much rotation (deg) of where it was made. A standing walker's head sways by a few cm; a step
#: is ~0.7 m, past which the keyframe's points are seen at another scale and from another side.
#: 8 deg is a tenth of the colour camera's ~86 deg field: the view's overlap is ~90 %.
REVISIT_MAX_M = 0.15
REVISIT_MAX_DEG = 8.0
#: ... the chain's keyframes kept for it (each holds its image and depth: ~2.5 MB at 640x480); a
#: stand makes one every ~2 s (bench/odometry_stands.py), so this many cover a stand of ~15 s.
REVISIT_KEPT = 8
#: ... its points are sought where the chain's pose predicts them, so few pyramid levels; one
#: found farther than the gate from its prediction is another corner. The chain drifts by
#: ~0.1 deg per keyframe while standing (~0.7 px at f = 384 px), a few keyframes ~2-3 px.
REVISIT_LK_LEVELS = 1
REVISIT_GATE_PX = 6.0
#: ... it is taken again only where at least this share of its points is found again and agrees
#: with the pose (the share below which a keyframe is left: keyframe_min_ratio's default), ...
REVISIT_MIN_SHARE = 0.5
#: ... and where the pose solved against it is within this of the chain's (m, deg): more than a
#: stand's chain drifts in seconds (~0.1 deg and ~1 cm per keyframe) is a match gone wrong (a
#: body that stood in the old view and moved, a repeated texture).
REVISIT_MAX_CORRECTION_M = 0.05
REVISIT_MAX_CORRECTION_DEG = 1.0


@dataclass
class StoredKeyframe:
    """A keyframe kept for revisit_keyframes: its pose in the flow's own chain and its points
    (their fused depth written back when it is left)."""

    T_w_kf: np.ndarray
    gray: np.ndarray
    depth: np.ndarray
    stamp_ns: int
    uv: np.ndarray
    P: np.ndarray
    sigma: np.ndarray
    sigma0: np.ndarray


def refused_grid_shape(height_px: int, width_px: int) -> tuple[int, int]:
    """(rows, columns) of skip_refused_cells' cells over an image, the last ones partial."""
    return -(-height_px // REFUSED_CELL_PX), -(-width_px // REFUSED_CELL_PX)


def refused_cells_inside(height_px: int, width_px: int) -> np.ndarray:
    """The cells (refused_grid_shape) clear of the edge's band of REFUSED_CELL_BORDER cells, in
    pixels: where the image is not a whole number of cells, the last cell is narrower and the
    one before it reaches into the band too."""
    band_px = REFUSED_CELL_BORDER * REFUSED_CELL_PX
    gh, gw = refused_grid_shape(height_px, width_px)
    lo_r, lo_c = np.arange(gh) * REFUSED_CELL_PX, np.arange(gw) * REFUSED_CELL_PX
    inner_r = (lo_r >= band_px) & (lo_r + REFUSED_CELL_PX <= height_px - band_px)
    inner_c = (lo_c >= band_px) & (lo_c + REFUSED_CELL_PX <= width_px - band_px)
    return inner_r[:, None] & inner_c[None, :]


def prefilter(gray: np.ndarray, sigma_px: float) -> np.ndarray:
    """The image flow tracks: ``gray`` smoothed against aliasing (see ``track_prefilter_sigma_px``)."""
    if sigma_px <= 0:
        return gray
    k = 2 * int(math.ceil(PREFILTER_TRUNCATE_SIGMAS * sigma_px)) + 1
    return cv2.GaussianBlur(gray, (k, k), sigma_px, borderType=cv2.BORDER_REPLICATE)


def to_gray(color_bgr: np.ndarray) -> np.ndarray:
    if color_bgr.ndim == 2:
        return color_bgr
    return cv2.cvtColor(color_bgr, cv2.COLOR_BGR2GRAY)


def depth_sigma_m(z: np.ndarray) -> np.ndarray:
    return DEPTH_SIGMA_A_M + DEPTH_SIGMA_B_PER_M * z * z


def sample_depth(depth_m: np.ndarray, pts: np.ndarray, min_m: float, max_m: float) -> np.ndarray:
    """Depth at the (rounded) pixel of each point; 0 where missing, out of range or on an edge."""
    h, w = depth_m.shape
    u = np.clip(np.round(pts[:, 0]).astype(int), 1, w - 2)
    v = np.clip(np.round(pts[:, 1]).astype(int), 1, h - 2)
    z = depth_m[v, u].astype(np.float64)
    patch = np.stack([depth_m[v + dv, u + du] for dv in (-1, 0, 1) for du in (-1, 0, 1)], axis=1)
    spread = patch.max(axis=1) - np.where(patch > 0, patch, np.inf).min(axis=1)
    ok = (z >= min_m) & (z <= max_m) & (patch.min(axis=1) > 0) & (spread <= EDGE_DEPTH_SPREAD * z)
    inside = (pts[:, 0] >= 0) & (pts[:, 0] <= w - 1) & (pts[:, 1] >= 0) & (pts[:, 1] <= h - 1)
    return np.where(ok & inside, z, 0.0)


def fuse_depth_m(z0: np.ndarray, sigma0: np.ndarray, z1: np.ndarray,
                 sigma1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse-variance fusion of two depths of each point: (depth, its sigma); sigma1 = inf
    where there is no second measurement (the first is kept)."""
    w0, w1 = 1.0 / sigma0**2, 1.0 / sigma1**2
    return (z0 * w0 + z1 * w1) / (w0 + w1), 1.0 / np.sqrt(w0 + w1)


def backproject(pts: np.ndarray, z: np.ndarray, intr: Intrinsics) -> np.ndarray:
    return np.column_stack([(pts[:, 0] - intr.cx_px) * z / intr.fx_px, (pts[:, 1] - intr.cy_px) * z / intr.fy_px, z])


def project(P: np.ndarray, intr: Intrinsics) -> np.ndarray:
    z = np.where(np.abs(P[:, 2]) < 1e-9, 1e-9, P[:, 2])
    return np.column_stack([intr.fx_px * P[:, 0] / z + intr.cx_px, intr.fy_px * P[:, 1] / z + intr.cy_px])


def rotate_pixels(pts: np.ndarray, R_to_from: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """Where pixels land after a pure rotation (``R_to_from`` maps 'from' camera vectors to 'to')."""
    rays = np.column_stack([(pts[:, 0] - intr.cx_px) / intr.fx_px, (pts[:, 1] - intr.cy_px) / intr.fy_px, np.ones(len(pts))])
    r = rays @ R_to_from.T
    return project(r, intr)


def in_view(X: np.ndarray, intr: Intrinsics, shape: tuple[int, int], border_px: float,
            min_depth_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Where the camera-frame points ``X`` project (n x 2; zeros for those not in front), and
    which are in front (beyond ``min_depth_m``) and at least ``border_px`` inside an image of
    ``shape`` (h, w)."""
    h, w = shape[:2]
    front = X[:, 2] > min_depth_m
    q = np.zeros((len(X), 2))
    q[front] = project(X[front], intr)
    m = border_px
    return q, front & (q[:, 0] >= m) & (q[:, 0] < w - m) & (q[:, 1] >= m) & (q[:, 1] < h - m)


def depth_fits(z_a_m: np.ndarray, sigma_a_m: np.ndarray, z_b_m: np.ndarray, sigma_b_m: np.ndarray) -> np.ndarray:
    """Two depths of one point agree within CARRIED_GATE_SIGMA of their joint noise."""
    return np.abs(z_a_m - z_b_m) < CARRIED_GATE_SIGMA * np.hypot(sigma_a_m, sigma_b_m)


def pnp_ransac(P: np.ndarray, p: np.ndarray, intr: Intrinsics, reproj_px: float,
               T_guess: np.ndarray | None = None) -> tuple[np.ndarray | None, np.ndarray]:
    """T_cur_ref from 3-D points in the reference frame and their 2-D positions now; inlier mask."""
    if len(P) < 6:
        return None, np.zeros(len(P), bool)
    K = intr.K()
    cv2.setRNGSeed(RANSAC_SEED)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(P.astype(np.float64), p.astype(np.float64), K, None,
                                             iterationsCount=RANSAC_ITERATIONS, reprojectionError=reproj_px,
                                             confidence=RANSAC_CONFIDENCE, flags=cv2.SOLVEPNP_SQPNP)
    if not ok or inl is None or len(inl) < 6:
        return None, np.zeros(len(P), bool)
    mask = np.zeros(len(P), bool)
    mask[inl[:, 0]] = True
    rvec, tvec = cv2.solvePnPRefineLM(P[mask].astype(np.float64), p[mask].astype(np.float64), K, None, rvec, tvec)
    T = se3.make(cv2.Rodrigues(rvec)[0], tvec.ravel())
    # re-select inliers with the refined pose
    err = np.linalg.norm(project(P @ T[:3, :3].T + T[:3, 3], intr) - p, axis=1)
    front = (P @ T[:3, :3].T + T[:3, 3])[:, 2] > 0
    return T, (err < reproj_px) & front


def translation_ransac(P: np.ndarray, p: np.ndarray, R_cur_ref: np.ndarray, intr: Intrinsics, reproj_px: float,
                       iterations: int = RANSAC_ITERATIONS) -> tuple[np.ndarray | None, np.ndarray]:
    """T_cur_ref with its rotation given (the gyro's): the translation from pairs of points (each
    3-D -> 2-D match is two equations linear in t), the largest consensus, then least squares on
    it. Inlier mask as pnp_ransac's."""
    n = len(P)
    if n < 6:
        return None, np.zeros(n, bool)
    X = P @ R_cur_ref.T
    x = (p[:, 0] - intr.cx_px) / intr.fx_px
    y = (p[:, 1] - intr.cy_px) / intr.fy_px
    # t_x - x t_z = x X_z - X_x ; t_y - y t_z = y X_z - X_y
    A = np.zeros((n, 2, 3))
    A[:, 0, 0], A[:, 0, 2] = 1.0, -x
    A[:, 1, 1], A[:, 1, 2] = 1.0, -y
    b = np.column_stack([x * X[:, 2] - X[:, 0], y * X[:, 2] - X[:, 1]])
    rng = np.random.default_rng(RANSAC_SEED)
    best, best_n = None, 0

    def consensus(t):
        Xc = X + t
        err = np.linalg.norm(project(Xc, intr) - p, axis=1)
        return (err < reproj_px) & (Xc[:, 2] > 0)

    for _ in range(iterations):
        i, j = rng.choice(n, 2, replace=False)
        t, *_ = np.linalg.lstsq(np.vstack([A[i], A[j]]), np.concatenate([b[i], b[j]]), rcond=None)
        inl = consensus(t)
        if inl.sum() > best_n:
            best, best_n = inl, int(inl.sum())
    if best is None or best_n < 6:
        return None, np.zeros(n, bool)
    t, *_ = np.linalg.lstsq(A[best].reshape(-1, 3), b[best].reshape(-1), rcond=None)
    return se3.make(R_cur_ref, t), consensus(t)


def track_forward_backward(img0: np.ndarray, img1: np.ndarray, p0: np.ndarray, guess: np.ndarray | None,
                           window_px: int, levels: int, fb_max_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Pyramidal optical flow of ``p0`` (n x 2) from ``img0`` to ``img1``, started at ``guess``
    where given, checked by flowing back: (positions in img1, n x 2; which are good: found both
    ways, back within ``fb_max_px`` of the start (drops salt-and-pepper jumps), inside img1)."""
    lk = dict(winSize=(window_px, window_px), maxLevel=levels,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03))
    q0 = p0.astype(np.float32).reshape(-1, 1, 2)
    # (OpenCV 5's Python binding takes no prebuilt pyramids: each call builds its own)
    if guess is None:
        p1, st, _ = cv2.calcOpticalFlowPyrLK(img0, img1, q0, None, **lk)
    else:
        p1, st, _ = cv2.calcOpticalFlowPyrLK(img0, img1, q0, guess.astype(np.float32).reshape(-1, 1, 2).copy(),
                                             flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(img1, img0, p1, q0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
    fb = np.linalg.norm((back - q0).reshape(-1, 2), axis=1)
    p1 = p1.reshape(-1, 2)
    h, w = img1.shape[:2]
    inside = (p1[:, 0] >= 0) & (p1[:, 0] < w) & (p1[:, 1] >= 0) & (p1[:, 1] < h)
    return p1, (st.ravel() == 1) & (st2.ravel() == 1) & (fb < fb_max_px) & inside


def huber_weights(r_sigmas: np.ndarray) -> np.ndarray:
    """IRLS weights of whitened residuals: 1 inside HUBER_K sigmas, K/|r| beyond."""
    a = np.abs(r_sigmas)
    return np.where(a <= HUBER_K, 1.0, HUBER_K / np.maximum(a, 1e-12))


def whiten_rank_one(r: np.ndarray, J: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per point, whiten residuals of covariance ``I + a a^T`` (``r``: n x m, ``J``: n x m x p,
    ``a``: n x m): multiply by ``(I + a a^T)^(-1/2) = I - c a a^T``, c = (1 - 1/sqrt(1+|a|^2)) / |a|^2."""
    a2 = np.einsum("ni,ni->n", a, a)
    c = np.where(a2 > 1e-12, (1.0 - 1.0 / np.sqrt(1.0 + a2)) / np.maximum(a2, 1e-12), 0.5)
    r_w = r - (c * np.einsum("ni,ni->n", a, r))[:, None] * a
    J_w = J - c[:, None, None] * a[:, :, None] * np.einsum("ni,nik->nk", a, J)[:, None, :]
    return r_w, J_w


def refine_with_depth(T: np.ndarray, P: np.ndarray, p: np.ndarray, z_now: np.ndarray, intr: Intrinsics,
                      iterations: int = REFINE_ITERATIONS, dense: tuple | None = None,
                      ref_sigma_m: np.ndarray | None = None, joint_depth: bool = False,
                      pixel_sigma_px: float = PIXEL_SIGMA_PX, depth_noise_scale: float = 1.0) -> np.ndarray:
    """Gauss-Newton on reprojection (px) + depth measured now at the track (m), Huber-weighted.

    ``z_now`` is 0 where the new frame has no depth at the track. ``dense``: (reference points,
    current :class:`dense.Surface`, weight) adds point-to-plane terms of the two depth images.

    ``ref_sigma_m``: the noise of each reference point's depth (it was measured once, in the
    keyframe). Its error moves the point along its keyframe ray, which shifts all three residuals
    of the point together, more the farther the camera has moved since: each point's residuals
    are whitened with that shared error marginalised out (covariance I + a a^T). Without it a far
    point (sigma 14 cm at 8 m) is trusted like a near one, and its depth error, the same in every
    frame of the keyframe, turns into a pose error that grows with the baseline.

    ``joint_depth`` (with ``ref_sigma_m``): each point's depth along its keyframe ray is estimated
    with the pose instead (one unknown per point, its measured depth the prior, eliminated by its
    Schur complement): a two-view bundle adjustment. The marginalised form linearises every point
    at its measured depth, and a pose fitted to points that are all a little off in depth is
    biased at second order in the depth noise (errors in variables); the joint estimate is not,
    provided the noises are right: ``pixel_sigma_px`` the tracks' and ``depth_noise_scale`` times
    ``ref_sigma_m`` (and the depth now) the depth's. The first iteration is the marginalised one.
    """
    if dense is not None:
        iterations = max(iterations, DENSE_ITERATIONS)
    T = T.copy()
    fx, fy = intr.fx_px, intr.fy_px
    has_z = z_now > 0
    sig_z = depth_noise_scale * depth_sigma_m(np.where(has_z, z_now, 1.0))
    joint = joint_depth and ref_sigma_m is not None
    if ref_sigma_m is not None:
        ref_sigma_m = depth_noise_scale * ref_sigma_m
        ray = P / np.maximum(P[:, 2:3], 1e-6)  # the point's keyframe ray, z = 1
    d_m = np.zeros(len(P))  # joint: each point's depth correction along its ray
    for it in range(iterations):
        Pc = P + ray * d_m[:, None] if joint else P
        RP = Pc @ T[:3, :3].T
        X = RP + T[:3, 3]
        x, y, z = X[:, 0], X[:, 1], np.maximum(X[:, 2], 1e-6)
        uv = np.column_stack([fx * x / z + intr.cx_px, fy * y / z + intr.cy_px])
        r_uv = (uv - p) / pixel_sigma_px
        # d(uv)/dX
        Ju = np.zeros((len(P), 2, 3))
        Ju[:, 0, 0] = fx / z
        Ju[:, 0, 2] = -fx * x / z**2
        Ju[:, 1, 1] = fy / z
        Ju[:, 1, 2] = -fy * y / z**2
        # dX/d(delta) for a left perturbation: [I, -[X]x]
        Jx = np.zeros((len(P), 3, 6))
        Jx[:, :, :3] = np.eye(3)
        Jx[:, 0, 4], Jx[:, 0, 5] = X[:, 2], -X[:, 1]
        Jx[:, 1, 3], Jx[:, 1, 5] = -X[:, 2], X[:, 0]
        Jx[:, 2, 3], Jx[:, 2, 4] = X[:, 1], -X[:, 0]
        J_uv = np.einsum("nij,njk->nik", Ju, Jx) / pixel_sigma_px  # n x 2 x 6
        r_z = np.where(has_z, (X[:, 2] - z_now) / sig_z, 0.0)
        J_z = Jx[:, 2, :] / sig_z[:, None] * has_z[:, None]
        if ref_sigma_m is None:
            res = np.concatenate([r_uv.reshape(-1), r_z])
            J = np.concatenate([J_uv.reshape(-1, 6), J_z])
            w = huber_weights(res)
            H, g = J.T @ (J * w[:, None]), J.T @ (w * res)
        else:
            # the point moved along its ray by one metre of depth: dX = R ray
            dX = ray @ T[:3, :3].T
            jd = np.column_stack([np.einsum("nij,nj->ni", Ju, dX) / pixel_sigma_px,
                                  np.where(has_z, dX[:, 2] / sig_z, 0.0)])  # n x 3
            r3, J3 = np.column_stack([r_uv, r_z]), np.concatenate([J_uv, J_z[:, None, :]], axis=1)
            if joint:
                w3 = huber_weights(r3)
                r_p = d_m / ref_sigma_m  # the depth's prior
                w_p = huber_weights(r_p)
                H_pd = np.einsum("nik,ni,ni->nk", J3, w3, jd)
                H_dd = np.einsum("ni,ni,ni->n", jd, w3, jd) + w_p / ref_sigma_m**2
                g_d = np.einsum("ni,ni,ni->n", jd, w3, r3) + w_p * r_p / ref_sigma_m
                # the depths eliminated: Schur complement of their (diagonal) block
                H = np.einsum("nik,ni,nil->kl", J3, w3, J3) - np.einsum("nk,nl->kl", H_pd / H_dd[:, None], H_pd)
                g = np.einsum("nik,ni,ni->k", J3, w3, r3) - H_pd.T @ (g_d / H_dd)
            else:
                r3, J3 = whiten_rank_one(r3, J3, jd * ref_sigma_m[:, None])
                res, J = r3.reshape(-1), J3.reshape(-1, 6)
                w = huber_weights(res)
                H, g = J.T @ (J * w[:, None]), J.T @ (w * res)
        if dense is not None:
            src, surf, weight = dense
            r_d, J_d = dn.point_to_plane(T, src, surf, dn.gate_m(it), depth_sigma_m)
            w_d = weight * huber_weights(r_d)
            H, g = H + J_d.T @ (J_d * w_d[:, None]), g + J_d.T @ (w_d * r_d)
        try:
            dx = -np.linalg.solve(H + 1e-6 * np.eye(6), g)
        except np.linalg.LinAlgError:
            break
        T = se3.exp_se3(dx) @ T
        if joint:
            d_m = d_m - (g_d + H_pd @ dx) / H_dd
        if np.linalg.norm(dx) < 1e-7 and (dense is None or dn.gate_m(it) == dn.GATE_MIN_M):
            break
    return T


@dataclass
class FlowResult:
    ok: bool
    T_prev_cur: np.ndarray | None  # camera motion of this frame: pose_cur = pose_prev @ T_prev_cur
    confidence: float
    inliers: int
    tracked: int
    reason: str
    source: str = "flow"  # "flow" or "orb" (descriptor fallback) or "paper"
    outlier_pts: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32))
    #: ... each one's offset (px) from where the step's pose puts its keyframe point
    outlier_residual_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    #: ... and the depth measured at each less the depth the pose puts it at, in sigmas of the
    #: depth's noise (NaN: no depth)
    outlier_depth_offset_sigmas: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: The tracks that agreed turned off the gyro: a body moving past holds the view
    moving_body: bool = False


class FlowOdometry:
    """Method 2. Call :meth:`step` once per frame."""

    def __init__(self, intr: Intrinsics, cfg: OdometryConfig | None = None, mode: str = "pnp"):
        if mode not in ("pnp", "paper"):
            raise ValueError(f"FlowOdometry mode: expected 'pnp' or 'paper', got {mode!r}")
        self.intr = intr
        self.cfg = cfg or OdometryConfig()
        self.mode = mode
        self.orb = cv2.ORB_create(self.cfg.orb_features)
        #: online intrinsics (option): kept over resets, the camera does not change with the track
        self.calib = None
        if self.cfg.self_calibrate and mode == "pnp":
            from services.odometry.selfcal import IntrinsicsCalibrator  # it builds on this module

            self.calib = IntrinsicsCalibrator(intr)
        #: frames whose RANSAC consensus the gyro gate refused, and of them those a world
        #: consensus was found for (kept over resets: they count the walk's, for the benchmark)
        self.gate_refused = 0
        self.gate_recovered = 0
        #: keyframes whose corners skipped cells of refused tracks (skip_refused_cells; kept over
        #: resets, for the benchmark: a walk with none is the same walk with the option on or off)
        self.cells_skipped_keyframes = 0
        #: keyframes taken again (revisit_keyframes) and new keyframes it looked for one instead
        #: of (kept over resets, for the benchmark)
        self.revisits = 0
        self.revisit_tries = 0
        self.reset()

    def reset(self) -> None:
        self.prev_gray: np.ndarray | None = None  # the tracked (pre-filtered) image
        self.prev_raw: np.ndarray | None = None  # the same unfiltered (ORB describes it)
        self.prev_depth: np.ndarray | None = None
        self.prev_stamp_ns: int | None = None
        self.kf_P = np.zeros((0, 3))  # 3-D of each track in the keyframe
        self.kf_sigma = np.zeros(0)  # the noise of each kf_P's depth (m)
        self.kf_sigma0 = np.zeros(0)  # one measurement's noise of each (fuse_track_depth's floor)
        self.kf_uv = np.zeros((0, 2), np.float32)  # where each track was first seen
        self.tracks = np.zeros((0, 2), np.float32)  # where each track is in the previous frame
        self.kf_count = 0
        self.kf_depth: np.ndarray | None = None
        self.kf_gray: np.ndarray | None = None
        self._src_of: tuple[np.ndarray, np.ndarray] | None = None  # (reference depth, its dense points)
        self.kf_stamp_ns = 0
        self.T_kf_prev = np.eye(4)
        self.R_kf_prev_gyro = np.eye(3)
        self.resets = 0
        self.last_step_t: np.ndarray | None = None  # the last solved step's translation (prev frame)
        self.last_step_dt_s = 0.0
        self.last_step_ns = 0
        self.keyframes = 0
        #: skip_refused_cells: until when (stamp, ns) each image cell is a body's (0: never), and
        #: how many tracks were refused in each since the keyframe
        self.refused_until_ns: np.ndarray | None = None
        self.refused_since_kf: np.ndarray | None = None
        self.refused_offset_px: np.ndarray | None = None
        self.refused_depth_sigmas: np.ndarray | None = None
        #: revisit_keyframes: the pose of the previous frame in the flow's own chain (the chain
        #: starts again where a step fails), the chain's recent keyframes, which of them is the
        #: current one (None: none), and which of its points each track is
        self.T_w_prev = np.eye(4)
        self.stored: list[StoredKeyframe] = []
        self.kf_stored: StoredKeyframe | None = None
        self.kf_idx = np.zeros(0, int)

    # -- features -------------------------------------------------------------------------
    def _detect(self, gray: np.ndarray, depth: np.ndarray, existing: np.ndarray, stamp_ns: int = 0) -> np.ndarray:
        cfg = self.cfg
        mask = ((depth >= cfg.min_depth_m) & (depth <= cfg.max_depth_m)).astype(np.uint8) * 255
        h, w = mask.shape
        if self.refused_until_ns is not None and self.refused_until_ns.shape == refused_grid_shape(h, w):
            # (marks of another image size say nothing of this one's cells)
            body = self.refused_until_ns > stamp_ns
            if body.any():
                self.cells_skipped_keyframes += 1
                cells = np.kron(body, np.ones((REFUSED_CELL_PX, REFUSED_CELL_PX), bool))
                mask[cells[:h, :w]] = 0
        for x, y in existing:
            cv2.circle(mask, (int(x), int(y)), cfg.min_feature_distance_px, 0, -1)
        want = cfg.max_features - len(existing)
        if want <= 0:
            return np.zeros((0, 2), np.float32)
        pts = cv2.goodFeaturesToTrack(gray, want, cfg.feature_quality, cfg.min_feature_distance_px, mask=mask,
                                      blockSize=5)
        return np.zeros((0, 2), np.float32) if pts is None else pts.reshape(-1, 2).astype(np.float32)

    def _new_keyframe(self, gray: np.ndarray, depth: np.ndarray, stamp_ns: int, keep: np.ndarray,
                      carry: bool = False, T_w_cur: np.ndarray | None = None) -> None:
        """Anchor the kept tracks (their depth now) plus fresh corners in this frame.

        ``carry`` (after a flow step, with ``carry_points``): the current inlier tracks keep
        their 3-D points, moved into this frame by the pose just solved and fused with the depth
        measured here, and ``keep`` is ignored. A point then keeps its position for as long as it
        is tracked, so this keyframe's pose error does not pass to the poses solved from it:
        only the fresh corners inherit it.

        ``T_w_cur``: this frame's pose in the flow's own chain (revisit_keyframes; None: the chain
        starts again here)."""
        cfg = self.cfg
        self._leave_keyframe()
        if carry and len(self.tracks):
            T_cur_kf = se3.inv(self.T_kf_prev)
            P_c = self.kf_P @ T_cur_kf[:3, :3].T + T_cur_kf[:3, 3]
            front = P_c[:, 2] > cfg.min_depth_m
            c_uv, P_c, sig_c = self.tracks[front], P_c[front], self.kf_sigma[front]
            z_m = sample_depth(depth, c_uv, cfg.min_depth_m, cfg.max_depth_m)
            has = z_m > 0
            sig_m = depth_sigma_m(np.where(has, z_m, 1.0))
            # a point that no longer fits (its depth now or its pixel disagrees with where the pose
            # puts it: a body that moved, a track that slid onto another surface) starts again here
            off_px = np.linalg.norm(project(P_c, self.intr) - c_uv, axis=1)
            fits = (off_px < CARRIED_MAX_OFF_PX) & (~has | depth_fits(P_c[:, 2], sig_c, z_m, sig_m))
            z_f, sig_f = fuse_depth_m(P_c[:, 2], sig_c, z_m, np.where(has, sig_m, np.inf))
            sig_f = np.maximum(sig_f, CARRIED_SIGMA_FLOOR * depth_sigma_m(z_f))
            P_c = P_c * (z_f / P_c[:, 2])[:, None]  # along the point's own ray: its bearing is kept
            again = ~fits & has
            P_c[again] = backproject(c_uv[again], z_m[again], self.intr)
            sig_f[again] = sig_m[again]
            keep_c = fits | again
            c_uv, P_c, sig_f = c_uv[keep_c], P_c[keep_c], sig_f[keep_c]
        else:
            c_uv, P_c, sig_f = keep.reshape(-1, 2).astype(np.float32), np.zeros((0, 3)), np.zeros(0)
        fresh = self._detect(gray, depth, c_uv, stamp_ns)
        if carry:
            pts = fresh
        else:
            pts, c_uv = np.vstack([c_uv, fresh]).astype(np.float32), np.zeros((0, 2), np.float32)
        z = sample_depth(depth, pts, cfg.min_depth_m, cfg.max_depth_m)
        ok = z > 0
        self.tracks = np.vstack([c_uv, pts[ok]]).astype(np.float32)
        self.kf_uv = self.tracks.copy()
        self.kf_P = np.vstack([P_c, backproject(pts[ok], z[ok], self.intr)])
        self.kf_sigma = np.concatenate([sig_f, depth_sigma_m(z[ok])])
        self.kf_sigma0 = self.kf_sigma.copy()
        self.kf_count = len(self.tracks)
        self.kf_idx = np.arange(self.kf_count)
        self.kf_depth = depth
        self.kf_gray = gray
        self.kf_stamp_ns = stamp_ns
        self.T_kf_prev = np.eye(4)
        self.R_kf_prev_gyro = np.eye(3)
        self.keyframes += 1
        self._clear_refused_counts()
        if self.cfg.revisit_keyframes and self.mode == "pnp":
            if T_w_cur is None:  # the chain starts again: its keyframes are not in this one's frame
                self.stored.clear()
                T_w_cur = np.eye(4)
            self.kf_stored = StoredKeyframe(T_w_cur.copy(), gray, depth, stamp_ns, self.kf_uv.copy(),
                                            self.kf_P.copy(), self.kf_sigma.copy(), self.kf_sigma0.copy())
            self.stored.append(self.kf_stored)
            del self.stored[:-REVISIT_KEPT]

    def _clear_refused_counts(self) -> None:
        if self.refused_since_kf is not None:
            self.refused_since_kf[:] = 0
            self.refused_offset_px[:] = 0
            self.refused_depth_sigmas[:] = 0

    def _leave_keyframe(self) -> None:
        """revisit_keyframes: the depth fused into the current keyframe's points since it was made
        (or taken again) is written back to its stored copy."""
        kf = self.kf_stored
        if kf is None or len(self.kf_idx) != len(self.kf_P):
            return
        kf.P[self.kf_idx] = self.kf_P
        kf.sigma[self.kf_idx] = self.kf_sigma
        self.kf_stored = None

    # -- the step -------------------------------------------------------------------------
    def step(self, color_or_gray: np.ndarray, depth_m: np.ndarray, stamp_ns: int,
             R_prev_cur_gyro: np.ndarray | None = None, gyro_rate_radps: float = 0.0,
             gyro_judges: bool = True) -> FlowResult:
        """One frame. ``gyro_judges``: the gyro's rotation spans this frame's interval, so the
        gyro gate may judge the step by it (a late or short batch still guides the tracking)."""
        R_gate = R_prev_cur_gyro if gyro_judges else None  # what the gyro gate judges by
        raw = to_gray(color_or_gray)
        cfg = self.cfg
        gray = prefilter(raw, cfg.track_prefilter_sigma_px)
        if self.prev_gray is None:
            self._new_keyframe(gray, depth_m, stamp_ns, np.zeros((0, 2), np.float32))
            self.T_w_prev = np.eye(4)
            self._remember(gray, raw, depth_m, stamp_ns)
            return FlowResult(True, np.eye(4), 0.0, 0, len(self.tracks), "first frame")
        dt_s = max((stamp_ns - self.prev_stamp_ns) * 1e-9, 1e-3)
        if self.mode == "paper" and gyro_rate_radps > cfg.max_rotation_radps:
            # the paper: a fast head rotation fakes distance; reset and rescan
            self.resets += 1
            R = R_prev_cur_gyro if R_prev_cur_gyro is not None else np.eye(3)
            self._new_keyframe(gray, depth_m, stamp_ns, np.zeros((0, 2), np.float32))
            self._remember(gray, raw, depth_m, stamp_ns)
            return FlowResult(False, se3.make(R, np.zeros(3)), 0.0, 0, 0, "fast rotation: tracks reset", "paper")

        tracked, good = self._track(gray, R_prev_cur_gyro)
        if self.mode == "paper":
            res = self._paper_step(tracked, good, R_prev_cur_gyro, dt_s)
        else:
            res = self._pnp_step(tracked, good, depth_m, dt_s, R_gate)
            if not res.ok or res.confidence < cfg.flow_min_confidence:
                # weak or lost track (a wide baseline, a fast turn): try descriptors, keep the better
                fallback = self._orb_step(gray, raw, depth_m, dt_s)
                if fallback is not None:
                    off_deg = self._gyro_disagrees_deg(fallback.T_prev_cur, R_gate)
                    if off_deg is not None:
                        fallback = None if res.ok else FlowResult(
                            False, None, 0.0, fallback.inliers, fallback.tracked,
                            f"{res.reason}; ORB's matches turn {off_deg:.1f} deg off the gyro", "orb",
                            moving_body=True)
                if fallback is not None and (not res.ok or fallback.inliers > res.inliers):
                    res = fallback
        if cfg.skip_refused_cells and res.ok and res.source == "flow":
            self._mark_refused_cells(res.outlier_pts, res.outlier_residual_px, res.outlier_depth_offset_sigmas,
                                     self.tracks, gray.shape, stamp_ns)
        # this frame's pose in the flow's own chain (None: the step failed, the chain breaks)
        T_w_cur = self.T_w_prev @ res.T_prev_cur if res.ok and res.T_prev_cur is not None else None
        # rescan / new keyframe when too few points remain or after a fallback
        alive = int(good.sum())
        if res.source == "orb" or not res.ok or alive < max(cfg.min_points, cfg.keyframe_min_ratio * self.kf_count):
            flowed = res.ok and res.source == "flow"
            if not flowed:
                keep = np.zeros((0, 2), np.float32)
            else:  # after a flow step, self.tracks holds its inliers
                keep = self.tracks if cfg.keyframe_keeps_inliers else tracked[good]
            if flowed and self.calib is not None:
                self._calibrate(depth_m)
            T_w_again = None
            if flowed and cfg.revisit_keyframes and self.mode == "pnp":
                T_w_again = self._revisit(gray, depth_m, stamp_ns, T_w_cur, R_gate)
            if T_w_again is not None:
                # the step corrected to the pose solved against the keyframe taken again
                res.T_prev_cur = se3.inv(self.T_w_prev) @ T_w_again
                res.reason = "ok, an earlier keyframe taken again"
                T_w_cur = T_w_again
            else:
                self._new_keyframe(gray, depth_m, stamp_ns, keep, carry=flowed and cfg.carry_points, T_w_cur=T_w_cur)
        # (a failed step made a new keyframe above, which began the chain again at it)
        self.T_w_prev = np.eye(4) if T_w_cur is None else T_w_cur
        self._remember(gray, raw, depth_m, stamp_ns)
        if res.ok and res.T_prev_cur is not None:  # kept over refused steps (for LAST_STEP_MAX_S)
            self.last_step_t, self.last_step_dt_s, self.last_step_ns = res.T_prev_cur[:3, 3].copy(), dt_s, stamp_ns
        return res

    def _revisit(self, gray: np.ndarray, depth_m: np.ndarray, stamp_ns: int, T_w_cur: np.ndarray,
                 R_gate: np.ndarray | None) -> np.ndarray | None:
        """revisit_keyframes, where a new keyframe would be made: an earlier keyframe of the chain
        near this pose (REVISIT_MAX_M, REVISIT_MAX_DEG) whose points are found again in this
        frame, from where the chain's pose puts them, and hold a pose within
        REVISIT_MAX_CORRECTION of the chain's. Taken again as the keyframe (its points, image,
        depth; the tracks where they were found), and this frame's pose in the chain solved
        against it returned; None where no keyframe is taken again."""
        cfg = self.cfg
        intr = self.intr
        best = None
        for kf in self.stored:
            # (the keyframe being left is one of them: while the walker stands, its tracks are
            # lost to flow's checks more than to the view, and its points are found again)
            T_kf_cur = se3.inv(kf.T_w_kf) @ T_w_cur
            if np.linalg.norm(T_kf_cur[:3, 3]) > REVISIT_MAX_M or se3.angle_deg(T_kf_cur[:3, :3]) > REVISIT_MAX_DEG:
                continue
            T_cur_kf = se3.inv(T_kf_cur)
            pred, seen = in_view(kf.P @ T_cur_kf[:3, :3].T + T_cur_kf[:3, 3], intr, gray.shape, GUIDED_BORDER_PX,
                                 cfg.min_depth_m)
            need = max(cfg.min_points, REVISIT_MIN_SHARE * len(kf.P))
            if seen.sum() >= need and (best is None or seen.sum() > best[3].sum()):
                best = (kf, T_cur_kf, pred, seen, need)
        if best is None:
            return None
        self.revisit_tries += 1
        kf, T_guess, pred, seen, need = best
        idx = np.flatnonzero(seen)
        p1, good = track_forward_backward(kf.gray, gray, kf.uv[idx], pred[idx], cfg.lk_window_px, REVISIT_LK_LEVELS,
                                          cfg.fb_max_px)
        good &= np.linalg.norm(p1 - pred[idx], axis=1) < REVISIT_GATE_PX
        # a point whose depth now is off where the chain puts it moved (a body) or is another surface
        z_now = sample_depth(depth_m, p1, cfg.min_depth_m, cfg.max_depth_m)
        X = kf.P[idx] @ T_guess[:3, :3].T + T_guess[:3, 3]
        sig_now = depth_sigma_m(np.where(z_now > 0, z_now, 1.0))
        good &= (z_now <= 0) | depth_fits(X[:, 2], kf.sigma[idx], z_now, sig_now)
        if good.sum() < need:
            return None
        idx, p1, z_now = idx[good], p1[good], z_now[good]
        P = kf.P[idx]
        T_cur_kf, inl = pnp_ransac(P, p1, intr, cfg.ransac_reproj_px)
        if T_cur_kf is None or inl.sum() < need:
            return None
        if cfg.refine_depth:
            T_cur_kf = self._refine(T_cur_kf, P[inl], p1[inl], z_now[inl],
                                    self._dense(kf.depth, depth_m, int(inl.sum())),
                                    self._ref_sigma(P[inl], kf.sigma[idx][inl]))
        T_w_again = kf.T_w_kf @ se3.inv(T_cur_kf)
        corr = se3.inv(T_w_cur) @ T_w_again
        corr_m, corr_deg = float(np.linalg.norm(corr[:3, 3])), se3.angle_deg(corr[:3, :3])
        if corr_m > REVISIT_MAX_CORRECTION_M or corr_deg > REVISIT_MAX_CORRECTION_DEG:
            log.debug("keyframe of %d not taken again: it is %.3f m, %.2f deg off the chain", kf.stamp_ns, corr_m,
                      corr_deg)
            return None
        if self._gyro_disagrees_deg(se3.inv(self.T_w_prev) @ T_w_again, R_gate) is not None:
            return None
        # taken again: tracking goes on from it
        self._leave_keyframe()
        idx, p1 = idx[inl], p1[inl]
        self.kf_stored = kf
        self.kf_idx = idx
        self.tracks = p1.astype(np.float32)
        self.kf_uv = kf.uv[idx].copy()
        self.kf_P = kf.P[idx].copy()
        self.kf_sigma = kf.sigma[idx].copy()
        self.kf_sigma0 = kf.sigma0[idx].copy()
        self.kf_count = len(idx)
        self.kf_depth = kf.depth
        self.kf_gray = kf.gray
        # the speed gate measures from here: the points' depth was just checked against the pose
        self.kf_stamp_ns = stamp_ns
        self.T_kf_prev = se3.inv(T_cur_kf)
        self.R_kf_prev_gyro = self.T_kf_prev[:3, :3].copy()
        self._clear_refused_counts()
        self.revisits += 1
        return T_w_again

    def _mark_refused_cells(self, refused: np.ndarray, residual_px: np.ndarray, depth_offset_sigmas: np.ndarray,
                            kept: np.ndarray, shape: tuple[int, int], stamp_ns: int) -> None:
        """Mark the cells where most of the keyframe's tracks were refused (a body moving with or
        past the walker): the next keyframes take no corners there for REFUSED_CELL_HOLD_S. Else a
        person walked behind, refused once their points break off the world's motion, is re-taken
        by each new keyframe, and every first step after one is pulled by them (stops 10).

        ``refused``: this step's refused tracks, counted where they were refused, added to those
        refused since the keyframe (a body's points break off over a few frames, a few at a time);
        ``residual_px``: their offsets from where the pose puts them (a body's go one way
        together, tracking errors every way); ``depth_offset_sigmas``: the depth measured at them
        less the pose's, in sigmas of the depth's noise (a body's grow with its own motion, one way,
        far beyond the noise; a static surface's tracks refused for their tracking error have the
        depth the pose gives them, to within the noise);
        ``kept``: the tracks still held now."""
        gh, gw = refused_grid_shape(*shape)
        if self.refused_until_ns is None or self.refused_until_ns.shape != (gh, gw):
            self.refused_until_ns = np.zeros((gh, gw), np.int64)
            self.refused_since_kf = np.zeros((gh, gw), np.int64)
            self.refused_offset_px = np.zeros((3, gh, gw))  # the sums of the offsets and of their lengths
            # the number with depth, the sums of their depth offsets (sigmas) and of their sizes
            self.refused_depth_sigmas = np.zeros((3, gh, gw))

        def cell_of(pts: np.ndarray) -> np.ndarray:
            c = np.clip((np.asarray(pts, np.float64).reshape(-1, 2) // REFUSED_CELL_PX).astype(int), 0,
                        [gw - 1, gh - 1])
            return c[:, 1] * gw + c[:, 0]

        def counts(cells: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
            return np.bincount(cells, weights, minlength=gh * gw).reshape(gh, gw)

        ref = cell_of(refused)
        self.refused_since_kf += counts(ref).astype(np.int64)
        r = np.asarray(residual_px, np.float64).reshape(-1, 2)
        for k, wts in enumerate((r[:, 0], r[:, 1], np.hypot(r[:, 0], r[:, 1]))):
            self.refused_offset_px[k] += counts(ref, wts)
        dz = np.asarray(depth_offset_sigmas, np.float64).reshape(-1)
        has = np.isfinite(dz)
        for k, wts in enumerate((None, dz[has], np.abs(dz[has]))):
            self.refused_depth_sigmas[k] += counts(ref[has], wts)
        n_ref = self.refused_since_kf
        sx, sy, s_len = self.refused_offset_px
        coherent = np.hypot(sx, sy) >= REFUSED_CELL_COHERENCE * np.maximum(s_len, 1e-9)
        n_z, s_dz, s_adz = self.refused_depth_sigmas
        moved = (n_z >= REFUSED_CELL_MIN_POINTS) & (np.abs(s_dz) >= REFUSED_CELL_COHERENCE * np.maximum(s_adz, 1e-9)) \
            & (np.abs(s_dz) >= REFUSED_CELL_DEPTH_SIGMAS * n_z)
        body = (n_ref >= REFUSED_CELL_MIN_POINTS) & (n_ref >= REFUSED_CELL_SHARE * (n_ref + counts(cell_of(kept)))) \
            & coherent & moved & refused_cells_inside(*shape)
        min_offset_px = self.cfg.refused_cell_min_offset_ratio * self.cfg.ransac_reproj_px
        if min_offset_px > 0:  # a body's offsets lie well past RANSAC's threshold, tracking errors just past it
            body &= s_len >= min_offset_px * np.maximum(n_ref, 1)
        self.refused_until_ns[body] = stamp_ns + int(REFUSED_CELL_HOLD_S * 1e9)

    def _calibrate(self, depth_m: np.ndarray) -> None:
        """Give the keyframe pair that ends here (the inliers just solved) to the self-calibration;
        the next keyframe's points are taken with its estimate."""
        z_now = sample_depth(depth_m, self.tracks, self.cfg.min_depth_m, self.cfg.max_depth_m)
        if self.calib.add_pair(se3.inv(self.T_kf_prev), self.kf_uv.astype(np.float64), self.kf_P[:, 2],
                               self.kf_sigma, self.tracks.astype(np.float64), z_now,
                               depth_sigma_m(np.where(z_now > 0, z_now, 1.0))):
            self.intr = self.calib.intrinsics()

    def _remember(self, gray, raw, depth, stamp_ns) -> None:
        self.prev_gray, self.prev_raw, self.prev_depth, self.prev_stamp_ns = gray, raw, depth, stamp_ns

    def _track(self, gray: np.ndarray, R_prev_cur: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.cfg
        if len(self.tracks) == 0:
            return self.tracks, np.zeros(0, bool)
        guess = None if R_prev_cur is None else rotate_pixels(self.tracks, R_prev_cur.T, self.intr)
        p1, good = track_forward_backward(self.prev_gray, gray, self.tracks, guess, cfg.lk_window_px, cfg.lk_levels,
                                          cfg.fb_max_px)
        if cfg.keyframe_tracking and self.kf_gray is not None and self.kf_gray is not self.prev_gray \
                and self._near_keyframe():
            # each frame's flow errs by a fraction of a pixel, and chained from frame to frame the
            # errors add up (on a slow walk, flows of a fraction of a pixel are biased toward
            # whole pixels): the chained position is refined against the keyframe's own patch
            same_scale = self._patch_scale_unchanged()
            if same_scale.any():
                q, ok = track_forward_backward(self.kf_gray, gray, self.kf_uv[same_scale], p1[same_scale],
                                               cfg.lk_window_px, KEYFRAME_LK_LEVELS, cfg.fb_max_px)
                close = good[same_scale] & ok & (np.linalg.norm(q - p1[same_scale], axis=1) < KEYFRAME_REFINE_GATE_PX)
                use = np.zeros(len(p1), bool)
                use[same_scale] = close
                p1[use] = q[close]
        return p1, good

    def _patch_scale_unchanged(self) -> np.ndarray:
        """Which tracks' keyframe patches are seen at nearly their keyframe's scale from the
        previous frame (config keyframe_tracking_max_scale: the point's range then against now,
        off by less than that share; 0: every track)."""
        max_scale = self.cfg.keyframe_tracking_max_scale
        if max_scale <= 0:
            return np.ones(len(self.tracks), bool)
        # a patch's size in the image goes as 1 / the point's range (not its depth, which a
        # turn of the head alone changes off the image's centre)
        T_prev_kf = se3.inv(self.T_kf_prev)
        P_prev = self.kf_P @ T_prev_kf[:3, :3].T + T_prev_kf[:3, 3]
        range_kf_m = np.linalg.norm(self.kf_P, axis=1)
        range_prev_m = np.linalg.norm(P_prev, axis=1)
        return (P_prev[:, 2] > 0) & (np.abs(range_kf_m - range_prev_m) < max_scale * range_prev_m)

    def _near_keyframe(self) -> bool:
        """Whether the previous frame is near enough to where the keyframe was made, or the camera
        slow enough since, for a track to be refined against the keyframe's patch (config
        keyframe_tracking_within_m, keyframe_tracking_max_speed_mps)."""
        within_m, max_speed_mps = self.cfg.keyframe_tracking_within_m, self.cfg.keyframe_tracking_max_speed_mps
        moved_m = float(np.linalg.norm(self.T_kf_prev[:3, 3]))
        if within_m > 0 and moved_m >= within_m:
            return False
        if max_speed_mps > 0:
            since_kf_s = (self.prev_stamp_ns - self.kf_stamp_ns) * 1e-9
            return since_kf_s > 0 and moved_m < max_speed_mps * since_kf_s
        return True

    def _keep(self, tracked: np.ndarray, keep: np.ndarray) -> None:
        self.tracks = tracked[keep]
        self.kf_P = self.kf_P[keep]
        self.kf_sigma = self.kf_sigma[keep]
        self.kf_sigma0 = self.kf_sigma0[keep]
        self.kf_uv = self.kf_uv[keep]
        self.kf_idx = self.kf_idx[keep]

    def _gyro_disagrees_deg(self, T_prev_cur: np.ndarray, R_prev_cur_gyro: np.ndarray | None) -> float | None:
        """How far (deg) a step's rotation is from the gyro's beyond the gate; None where it agrees
        (or with no gyro, or the gate off)."""
        if R_prev_cur_gyro is None or not self.cfg.gyro_gate:
            return None
        off_deg = se3.angle_deg(T_prev_cur[:3, :3].T @ R_prev_cur_gyro)
        gyro_deg = se3.angle_deg(R_prev_cur_gyro)
        return off_deg if off_deg > GYRO_GATE_DEG + GYRO_GATE_SHARE * gyro_deg else None

    def _confidence(self, inliers: int, total: int) -> float:
        if total <= 0:
            return 0.0
        return float(min(1.0, inliers / FULL_CONFIDENCE_INLIERS) * math.sqrt(inliers / total))

    def _pnp_step(self, tracked, good, depth_m, dt_s, R_gate) -> FlowResult:
        """PnP against the keyframe; ``R_gate``: the gyro's rotation the gate judges the step by
        (None: not judged)."""
        cfg = self.cfg
        n_good = int(good.sum())
        if n_good < cfg.min_inliers:
            return FlowResult(False, None, 0.0, 0, n_good, f"only {n_good} tracks survived the flow")
        P, p = self.kf_P[good], tracked[good]
        T_guess = None
        T_cur_kf, inl = pnp_ransac(P, p, self.intr, cfg.ransac_reproj_px, T_guess)
        if T_cur_kf is None or inl.sum() < cfg.min_inliers:
            return FlowResult(False, None, 0.0, int(inl.sum()), n_good, "PnP found no consistent motion")
        off_deg = self._gyro_disagrees_deg(self._step_to(T_cur_kf), R_gate)
        gyro_rotated = False  # the consensus was sought again with the gyro's rotation
        if off_deg is not None:
            # the points that agree most turn off the gyro: they are on a body moving past (it
            # fills the view when the walker is slow), or the consensus mixes one with the world
            self.gate_refused += 1
            world = self._world_consensus(P, p, inl, R_gate, dt_s)
            if world is None:
                return FlowResult(False, None, 0.0, int(inl.sum()), n_good,
                                  f"the tracked points turn {off_deg:.1f} deg off the gyro (a moving body)",
                                  moving_body=True)
            T_cur_kf, inl, gyro_rotated = world
            self.gate_recovered += 1
        z_now = sample_depth(depth_m, p, cfg.min_depth_m, cfg.max_depth_m)
        # speed gate: a point whose depth now disagrees with the motion by more than a walker could
        # move since the keyframe is on a dynamic body
        dt_kf = max((self.prev_stamp_ns + dt_s * 1e9 - self.kf_stamp_ns) * 1e-9, dt_s)
        X = P @ T_cur_kf[:3, :3].T + T_cur_kf[:3, 3]
        gate = cfg.max_walk_speed_mps * dt_kf + 3 * depth_sigma_m(X[:, 2])
        dynamic = (z_now > 0) & (np.abs(X[:, 2] - z_now) > gate)
        inl &= ~dynamic
        if inl.sum() < cfg.min_inliers:
            return FlowResult(False, None, 0.0, int(inl.sum()), n_good, "too few static points (dynamic scene)")
        ref_sigma = self._ref_sigma(P[inl], self.kf_sigma[good][inl])
        if cfg.refine_depth:
            T_cur_kf = self._refine(T_cur_kf, P[inl], p[inl], z_now[inl], self._dense(self.kf_depth, depth_m, int(inl.sum())),
                                    ref_sigma)
        T_kf_cur = se3.inv(T_cur_kf)
        T_prev_cur = se3.inv(self.T_kf_prev) @ T_kf_cur
        if gyro_rotated:
            # the refinement frees the rotation again: if it goes back off the gyro (or the step
            # off the last one), the points that agreed with the gyro's rotation were not enough to
            # hold it, and the step is refused
            off2_deg = self._gyro_disagrees_deg(T_prev_cur, R_gate)
            if off2_deg is not None or self._continues_last_step(T_cur_kf, dt_s) is not True:
                why = f"turn {off2_deg:.1f} deg off the gyro" if off2_deg is not None else \
                    "break off the last step"
                return FlowResult(False, None, 0.0, int(inl.sum()), n_good,
                                  f"the tracked points {why} (a moving body)", moving_body=True)
        if cfg.same_set_steps and self.kf_stamp_ns != self.prev_stamp_ns and self.prev_depth is not None:
            # the previous frame solved again from this frame's point set: the step is then the
            # difference of two poses from the same points, and a point leaving the set (the
            # image edge, an outlier) no longer moves the pose by what it had pulled
            p_prev = self.tracks[good][inl]
            z_prev = sample_depth(self.prev_depth, p_prev, cfg.min_depth_m, cfg.max_depth_m)
            T_prev_kf = self._refine(se3.inv(self.T_kf_prev), P[inl], p_prev, z_prev,
                                     self._dense(self.kf_depth, self.prev_depth, int(inl.sum())), ref_sigma)
            T_prev_cur = T_prev_kf @ T_kf_cur
        self.T_kf_prev = T_kf_cur
        if cfg.fuse_track_depth:
            zi = z_now[inl]
            self._fuse_depth(np.flatnonzero(good)[inl], p[inl], zi, depth_sigma_m(np.where(zi > 0, zi, 1.0)), T_kf_cur)
        # keep the inliers as tracks; outliers are reported (dynamic mask material)
        idx = np.flatnonzero(good)
        keep = np.zeros(len(tracked), bool)
        keep[idx[inl]] = True
        outliers = tracked[good][~inl]
        self._keep(tracked, keep)
        n_inl = int(inl.sum())
        res = FlowResult(True, T_prev_cur, self._confidence(n_inl, n_good), n_inl, n_good, "ok", "flow", outliers)
        if cfg.skip_refused_cells:  # the outliers' offsets from the pose, which only it reads
            X_out = P[~inl] @ T_cur_kf[:3, :3].T + T_cur_kf[:3, 3]
            front = X_out[:, 2] > cfg.min_depth_m  # a point the pose puts behind the camera has no offset
            res.outlier_residual_px = np.zeros((len(outliers), 2))
            res.outlier_residual_px[front] = outliers[front] - project(X_out[front], self.intr)
            z_out = z_now[~inl]
            with np.errstate(invalid="ignore"):
                res.outlier_depth_offset_sigmas = np.where(
                    front & (z_out > 0), (z_out - X_out[:, 2]) / depth_sigma_m(np.maximum(z_out, 0.0)), np.nan)
        return res

    def _step_to(self, T_cur_kf: np.ndarray) -> np.ndarray:
        """The step (T_prev_cur) that a keyframe pose T_cur_kf makes from the previous frame."""
        return se3.inv(self.T_kf_prev) @ se3.inv(T_cur_kf)

    def _world_consensus(self, P: np.ndarray, p: np.ndarray, inl: np.ndarray, R_gate: np.ndarray,
                         dt_s: float) -> tuple[np.ndarray, np.ndarray, bool] | None:
        """After the gyro gate refused RANSAC's consensus ``inl``: the world's (T_cur_kf, its
        inliers, whether its rotation is the gyro's), or None.

        The second consensus among the points left out is the world if it turns as the gyro
        does. With gyro_rotation_consensus it must also continue the last step: people coming
        towards the walker turn with the gyro as the world does. If it does not, the first
        consensus may have been a mix of the world and such a body (its rotation slid along the
        yaw / sideways-step ambiguity of a short baseline): with the rotation taken from the gyro
        the world and the body differ in translation, and the world is the consensus that
        continues the last step."""
        cfg = self.cfg
        rest = np.flatnonzero(~inl)
        T2, inl2 = pnp_ransac(P[rest], p[rest], self.intr, cfg.ransac_reproj_px)
        if T2 is not None and inl2.sum() >= cfg.min_inliers and \
                self._gyro_disagrees_deg(self._step_to(T2), R_gate) is None and \
                not (cfg.gyro_rotation_consensus and self._continues_last_step(T2, dt_s) is False):
            mask = np.zeros(len(P), bool)
            mask[rest[inl2]] = True
            return T2, mask, False
        if not cfg.gyro_rotation_consensus:
            return None
        R_cur_kf = (self.T_kf_prev[:3, :3] @ R_gate).T
        T3, inl3 = translation_ransac(P, p, R_cur_kf, self.intr, cfg.ransac_reproj_px)
        if T3 is None or inl3.sum() < cfg.min_inliers or self._continues_last_step(T3, dt_s) is not True:
            return None
        return T3, inl3, True

    def _continues_last_step(self, T_cur_kf: np.ndarray, dt_s: float) -> bool | None:
        """Whether the step to ``T_cur_kf`` is within STEP_CONTINUITY_MPS * dt of the last step
        solved (scaled to this frame's interval); None with none in the last LAST_STEP_MAX_S (no
        way to tell the world from a body by it then)."""
        now_ns = (self.prev_stamp_ns or 0) + dt_s * 1e9
        if self.last_step_t is None or now_ns - self.last_step_ns > LAST_STEP_MAX_S * 1e9:
            return None
        pred = self.last_step_t * (dt_s / max(self.last_step_dt_s, 1e-3))
        t = self._step_to(T_cur_kf)[:3, 3]
        return float(np.linalg.norm(t - pred)) <= STEP_CONTINUITY_MPS * dt_s

    def _fuse_depth(self, idx: np.ndarray, p: np.ndarray, z_now: np.ndarray, sig_now: np.ndarray,
                    T_kf_cur: np.ndarray) -> None:
        """Fuse the depth measured now at each inlier track (carried into the keyframe by the pose
        just solved) into its keyframe point, along the point's own keyframe ray: by the end of a
        keyframe a point's depth is the average of ~10 measurements instead of one. The noise is
        not taken below CARRIED_SIGMA_FLOOR of one measurement's (part of a depth camera's error
        repeats from frame to frame); a measurement that disagrees with the point by more than
        CARRIED_GATE_SIGMA (a body moved, the track slid onto another surface) is not fused."""
        has = z_now > 0
        if not has.any():
            return
        idx, p, z_now, sig_now = idx[has], p[has], z_now[has], sig_now[has]
        P = self.kf_P[idx]
        ray = P / np.maximum(P[:, 2:3], 1e-6)  # (x/z, y/z, 1)
        X = backproject(p, z_now, self.intr) @ T_kf_cur[:3, :3].T + T_kf_cur[:3, 3]
        z_k = np.einsum("ni,ni->n", X, ray) / np.einsum("ni,ni->n", ray, ray)  # nearest point of the ray
        sig = self.kf_sigma[idx]
        ok = depth_fits(z_k, sig_now, P[:, 2], sig)
        z_f, sig_f = fuse_depth_m(P[:, 2], sig, z_k, sig_now)
        sig_f = np.maximum(sig_f, CARRIED_SIGMA_FLOOR * self.kf_sigma0[idx])
        i = idx[ok]
        self.kf_P[i] = ray[ok] * z_f[ok, None]
        self.kf_sigma[i] = sig_f[ok]

    def _refine(self, T: np.ndarray, P: np.ndarray, p: np.ndarray, z_now: np.ndarray, dense: tuple | None,
                ref_sigma_m: np.ndarray | None) -> np.ndarray:
        """refine_with_depth with this odometry's intrinsics and noise model."""
        cfg = self.cfg
        return refine_with_depth(T, P, p, z_now, self.intr, dense=dense, ref_sigma_m=ref_sigma_m,
                                 joint_depth=cfg.joint_keyframe_depth, pixel_sigma_px=cfg.track_sigma_px,
                                 depth_noise_scale=cfg.depth_noise_scale)

    def _ref_sigma(self, P: np.ndarray, sigma_m: np.ndarray | None = None) -> np.ndarray | None:
        """The depth noise of reference points (``sigma_m`` where known, e.g. fused carried points;
        else one measurement's at their depth), when the refinement is to account for it."""
        if not self.cfg.ref_depth_noise:
            return None
        return depth_sigma_m(P[:, 2]) if sigma_m is None else sigma_m

    def _dense(self, ref_depth: np.ndarray | None, depth_m: np.ndarray, corners: int) -> tuple | None:
        """The dense terms' inputs for refine_with_depth (None: off, enough corners, or too
        little depth). The reference's points are made once per reference image, when needed."""
        cfg = self.cfg
        if cfg.dense_weight <= 0 or corners >= cfg.dense_below_inliers or ref_depth is None:
            return None
        if self._src_of is None or self._src_of[0] is not ref_depth:
            self._src_of = (ref_depth, dn.source_points(ref_depth, self.intr, cfg.min_depth_m, cfg.max_depth_m))
        src = self._src_of[1]
        if len(src) < DENSE_MIN_POINTS:
            return None
        return src, dn.surface(depth_m, self.intr, cfg.min_depth_m, cfg.max_depth_m), cfg.dense_weight

    def _orb_step(self, gray, raw, depth_m, dt_s) -> FlowResult | None:
        """Descriptor matching previous -> current frame when flow has lost the track (ORB on the
        unfiltered images ``raw``; the re-tracking on the tracked ones ``gray``)."""
        cfg = self.cfg
        k0, d0 = self.orb.detectAndCompute(self.prev_raw, None)
        k1, d1 = self.orb.detectAndCompute(raw, None)
        if d0 is None or d1 is None or len(k0) < cfg.min_inliers or len(k1) < cfg.min_inliers:
            return None
        pairs = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(d0, d1, k=2)
        good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < cfg.orb_ratio * m[1].distance]
        if len(good) < cfg.min_inliers:
            return None
        p0 = np.float32([k0[m.queryIdx].pt for m in good])
        p1 = np.float32([k1[m.trainIdx].pt for m in good])
        z0 = sample_depth(self.prev_depth, p0, cfg.min_depth_m, cfg.max_depth_m)
        ok = z0 > 0
        if ok.sum() < cfg.min_inliers:
            return None
        P = backproject(p0[ok], z0[ok], self.intr)
        T_cur_prev, inl = pnp_ransac(P, p1[ok], self.intr, cfg.ransac_reproj_px)
        if T_cur_prev is None or inl.sum() < cfg.min_inliers:
            return None
        if cfg.refine_depth:
            z1 = sample_depth(depth_m, p1[ok], cfg.min_depth_m, cfg.max_depth_m)
            T_cur_prev = self._refine(T_cur_prev, P[inl], p1[ok][inl], z1[inl],
                                      self._dense(self.prev_depth, depth_m, int(inl.sum())), self._ref_sigma(P[inl]))
        n_inl, n_all = int(inl.sum()), int(ok.sum())
        reason = "flow lost: ORB matching"
        if cfg.guided_retrack:
            guided = self._guided_step(gray, depth_m, T_cur_prev, P[inl], p1[ok][inl])
            if guided is not None and guided[1] > n_inl:
                T_cur_prev, n_inl, n_all = guided
                reason += f", {n_inl} points with corners re-tracked from its pose"
        # a fallback result is less certain than a tracked one (weaker geometry, wider baseline)
        conf = 0.8 * self._confidence(n_inl, n_all)
        return FlowResult(True, se3.inv(T_cur_prev), conf, n_inl, n_all, reason, "orb")

    def _guided_step(self, gray, depth_m, T_cur_prev, P_orb, p_orb) -> tuple[np.ndarray, int, int] | None:
        """Wide baselines: ORB gives few matches (tens), so a coarse pose. With it, corners of the
        previous frame are predicted in this one (their depth, the pose) and found there by
        optical flow started at the prediction, on the previous image turned by the pose's
        rotation (so the patches only shift); the pose is solved again from them and the ORB
        inliers (``P_orb``, ``p_orb``). Corners are sought only where the previous frame's
        depth says they are still in view (a wide baseline keeps a fraction of the view)."""
        cfg = self.cfg
        intr = self.intr
        h, w = gray.shape
        z_all = self.prev_depth.astype(np.float64)
        vv, uu = np.nonzero((z_all >= cfg.min_depth_m) & (z_all <= cfg.max_depth_m))
        X_all = backproject(np.column_stack([uu, vv]).astype(np.float64), z_all[vv, uu], intr)
        X_all = X_all @ T_cur_prev[:3, :3].T + T_cur_prev[:3, 3]
        _, seen = in_view(X_all, intr, gray.shape, GUIDED_BORDER_PX, cfg.min_depth_m)
        mask = np.zeros((h, w), np.uint8)
        mask[vv[seen], uu[seen]] = 255
        p0 = cv2.goodFeaturesToTrack(self.prev_gray, GUIDED_FEATURES, cfg.feature_quality, GUIDED_MIN_DISTANCE_PX,
                                     mask=mask, blockSize=5)
        if p0 is None:
            return None
        p0 = p0.reshape(-1, 2).astype(np.float32)
        z0 = sample_depth(self.prev_depth, p0, cfg.min_depth_m, cfg.max_depth_m)
        ok = z0 > 0
        if ok.sum() < cfg.min_inliers:
            return None
        p0, P = p0[ok], backproject(p0[ok], z0[ok], intr)
        X = P @ T_cur_prev[:3, :3].T + T_cur_prev[:3, 3]
        front = X[:, 2] > cfg.min_depth_m
        p0, P, X = p0[front], P[front], X[front]
        if len(p0) < cfg.min_inliers:
            return None
        pred = project(X, intr).astype(np.float32)
        K = intr.K()
        H = K @ T_cur_prev[:3, :3] @ np.linalg.inv(K)  # previous pixel -> this one, for a point at infinity
        warped = cv2.warpPerspective(self.prev_gray, H, (w, h), flags=cv2.INTER_LINEAR)
        q0 = cv2.perspectiveTransform(p0.reshape(-1, 1, 2).astype(np.float64), H).astype(np.float32)
        p1, good = track_forward_backward(warped, gray, q0.reshape(-1, 2), pred, cfg.lk_window_px, GUIDED_LK_LEVELS,
                                          cfg.fb_max_px)
        good &= np.linalg.norm(p1 - pred, axis=1) < GUIDED_GATE_PX
        P_all, p_all = np.vstack([P_orb, P[good]]), np.vstack([p_orb, p1[good]])
        T, inl = pnp_ransac(P_all, p_all, intr, cfg.ransac_reproj_px)
        if T is None or inl.sum() < cfg.min_inliers:
            return None
        Pg, pg = P_all[inl], p_all[inl]
        if cfg.refine_depth:
            z1 = sample_depth(depth_m, pg, cfg.min_depth_m, cfg.max_depth_m)
            T = self._refine(T, Pg, pg, z1, self._dense(self.prev_depth, depth_m, len(Pg)), self._ref_sigma(Pg))
        return T, int(inl.sum()), len(P_all)

    def _paper_rotate_only(self, R_kf_cur: np.ndarray) -> None:
        self.T_kf_prev = se3.make(R_kf_cur, self.T_kf_prev[:3, 3])
        self.R_kf_prev_gyro = R_kf_cur

    def _paper_step(self, tracked, good, R_prev_cur_gyro, dt_s) -> FlowResult:
        cfg = self.cfg
        R_step = R_prev_cur_gyro if R_prev_cur_gyro is not None else np.eye(3)
        R_kf_cur = self.R_kf_prev_gyro @ R_step
        n_good = int(good.sum())
        if n_good < cfg.min_points:
            self._paper_rotate_only(R_kf_cur)
            return FlowResult(False, se3.make(R_step, np.zeros(3)), 0.0, 0, n_good,
                              f"only {n_good} tracks: rescan", "paper")
        # remove the head rotation: where the track would be had the camera kept the keyframe's attitude
        p = rotate_pixels(tracked[good], R_kf_cur, self.intr)
        y_old = self.kf_uv[good][:, 1] - self.intr.cy_px
        y_new = p[:, 1] - self.intr.cy_px
        z_old = self.kf_P[good][:, 2]
        usable = (np.abs(y_old) > PAPER_MIN_OFFSET_PX) & (np.sign(y_old) == np.sign(y_new)) & (np.abs(y_new) > 1.0)
        if usable.sum() < 2:  # the paper: at least 2 points or rescan
            self._paper_rotate_only(R_kf_cur)
            return FlowResult(False, se3.make(R_step, np.zeros(3)), 0.0, 0, n_good, "too few usable points", "paper")
        z_new = z_old[usable] * (y_old[usable] / y_new[usable]) * cfg.paper_factor
        moved = z_old[usable] - z_new
        # drop jumps: points further than 3 MAD from the median (salt-and-pepper)
        med = float(np.median(moved))
        mad = float(np.median(np.abs(moved - med))) + 1e-6
        keep = np.abs(moved - med) < 3 * 1.4826 * mad
        forward_m = float(np.mean(moved[keep])) if keep.any() else med
        T_kf_cur = se3.make(R_kf_cur, R_kf_cur @ np.zeros(3))
        T_kf_cur[:3, 3] = [0.0, 0.0, forward_m]
        T_prev_cur = se3.inv(self.T_kf_prev) @ T_kf_cur
        speed = float(np.linalg.norm(T_prev_cur[:3, 3])) / dt_s
        if speed > cfg.max_walk_speed_mps:
            self._paper_rotate_only(R_kf_cur)
            return FlowResult(False, se3.make(R_step, np.zeros(3)), 0.0, int(keep.sum()), n_good,
                              f"implausible speed {speed:.1f} m/s (dynamic)", "paper")
        self.T_kf_prev = T_kf_cur
        self.R_kf_prev_gyro = R_kf_cur
        self._keep(tracked, good)
        n = int(keep.sum())
        return FlowResult(True, T_prev_cur, self._confidence(n, n_good), n, n_good, "ok", "paper")
