"""Dense point-to-plane terms for the pose refinement (pure numpy; no I/O).

The tracked corners constrain a frame's motion through their pixels (and their depth); on wide
baselines few survive (slambook2's pairs: 20-40 inliers of 1000 descriptors) and the pose they
give is a few centimetres off. The depth images themselves hold thousands of surface points:
each point of the reference frame, moved by the pose, should lie on the surface the current frame
measures where it projects (projective association, as in KinectFusion's ICP). Added to the
corner terms, with a robust weight, they pull the translation and the small rotations onto the
walls and the floor.

Sampling: the reference every :data:`SOURCE_STEP_PX` pixels, the current frame's surface on a grid
every :data:`TARGET_STEP_PX` pixels (normals from its neighbours, skipped across depth edges).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

#: Reference points every this many pixels (80 x 60 = 4800 at 640 x 480).
SOURCE_STEP_PX = 8
#: A reference point's pixel neighbours agree with it within this fraction of its depth (the
#: depth noise is ~1.5 % at 6 m; a flying pixel between a façade and what is behind is off by more).
SOURCE_FLAT_RATIO = 0.03
#: The current surface on a grid every this many pixels (160 x 120 at 640 x 480).
TARGET_STEP_PX = 4
#: Point-to-plane model error on top of the depth noise: the target grid's spacing on a slanted
#: surface and the normals' error (1 cm at 2 m with a 4 px grid).
PLANE_SIGMA_M = 0.01
#: A neighbour this much farther (relative) than the point is across a depth edge: no normal.
EDGE_RATIO = 0.1
#: Association gate: the first iteration takes pairs up to this far apart ...
GATE_START_M = 0.10
#: ... each next one this fraction of the last, down to :data:`GATE_MIN_M`.
GATE_SHRINK = 0.6
GATE_MIN_M = 0.02
#: A pair is also no farther apart along the surface than this many target grid spacings (the
#: point falls between grid points; on a slanted floor seen at a glance they are farther apart).
SPACINGS_ALONG = 3.0


@dataclass
class Surface:
    """The current frame's depth as points and normals on a coarse grid."""

    points: np.ndarray  # (h, w, 3) camera frame, metres
    normals: np.ndarray  # (h, w, 3) unit, towards the camera
    ok: np.ndarray  # (h, w) bool: a point with a normal
    fx: float
    fy: float
    cx: float
    cy: float


def _rays_times_depth(u: np.ndarray, v: np.ndarray, z: np.ndarray, intr) -> np.ndarray:
    """Pixels (any shape) with depth -> camera-frame points, stacked on a last axis of 3."""
    return np.stack([(u - intr.cx_px) / intr.fx_px * z, (v - intr.cy_px) / intr.fy_px * z, z], axis=-1)


def _grid_points(depth_m: np.ndarray, intr, step: int, min_m: float, max_m: float) -> np.ndarray:
    h, w = depth_m.shape
    v, u = np.mgrid[step // 2:h:step, step // 2:w:step]
    z = depth_m[v, u].astype(np.float64)
    return _rays_times_depth(u, v, np.where((z >= min_m) & (z <= max_m), z, 0.0), intr)


def source_points(depth_m: np.ndarray, intr, min_m: float, max_m: float) -> np.ndarray:
    """(n, 3) points of the reference frame with valid depth, off depth edges.

    A point whose four pixel neighbours do not all agree with it within :data:`SOURCE_FLAT_RATIO`
    is dropped: at a depth edge a D455 gives "flying pixels" between the foreground and the
    background, points in mid-air that pulled the pose (street, seed 2: the yaw error grew 3x
    faster with them in the dense terms).
    """
    h, w = depth_m.shape
    s = SOURCE_STEP_PX
    v, u = np.mgrid[s // 2:h - 1:s, s // 2:w - 1:s]
    z = depth_m[v, u].astype(np.float64)
    flat = (z >= min_m) & (z <= max_m)
    for dv, du in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        zn = depth_m[np.clip(v + dv, 0, h - 1), np.clip(u + du, 0, w - 1)]
        flat &= np.abs(zn - z) <= SOURCE_FLAT_RATIO * z
    return _rays_times_depth(u[flat], v[flat], z[flat], intr)


def _same(za: np.ndarray, zb: np.ndarray) -> np.ndarray:
    return (za > 0) & (zb > 0) & (np.abs(za - zb) <= EDGE_RATIO * np.maximum(za, zb))


def surface(depth_m: np.ndarray, intr, min_m: float, max_m: float) -> Surface:
    s = TARGET_STEP_PX
    C = _grid_points(depth_m, intr, s, min_m, max_m)
    z = C[..., 2]
    dx = np.zeros_like(C)
    dy = np.zeros_like(C)
    dx[:, 1:-1] = C[:, 2:] - C[:, :-2]
    dy[1:-1] = C[2:] - C[:-2]
    ok = np.zeros(z.shape, bool)
    # both neighbours in a row and in a column valid and on the same surface (no depth edge)
    ok[1:-1, 1:-1] = (z[1:-1, 1:-1] > 0) & _same(z[1:-1, 2:], z[1:-1, :-2]) & _same(z[2:, 1:-1], z[:-2, 1:-1])
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=2)
    ok &= norm > 0
    n = n / np.maximum(norm, 1e-12)[..., None]
    n = np.where((np.sum(n * C, axis=2) > 0)[..., None], -n, n)  # face the camera
    return Surface(C, n, ok, intr.fx_px / s, intr.fy_px / s, (intr.cx_px - s // 2) / s, (intr.cy_px - s // 2) / s)


def gate_m(iteration: int) -> float:
    return max(GATE_MIN_M, GATE_START_M * GATE_SHRINK ** iteration)


def point_to_plane(T_cur_ref: np.ndarray, src: np.ndarray, surf: Surface, gate: float,
                   depth_sigma_m: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Whitened residuals (n,) and Jacobians (n, 6) for a left perturbation [rho, phi] of T;
    ``depth_sigma_m(z)`` is the sensor's depth noise (flow.depth_sigma_m)."""
    X = src @ T_cur_ref[:3, :3].T + T_cur_ref[:3, 3]
    z = X[:, 2]
    front = z > 1e-3
    zs = np.where(front, z, 1.0)
    u = np.rint(surf.fx * X[:, 0] / zs + surf.cx).astype(np.int64)
    v = np.rint(surf.fy * X[:, 1] / zs + surf.cy).astype(np.int64)
    h, w = surf.ok.shape
    inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    idx = np.flatnonzero(inside)
    uu, vv = u[idx], v[idx]
    has = surf.ok[vv, uu]
    idx, uu, vv = idx[has], uu[has], vv[has]
    Q, N, Xs = surf.points[vv, uu], surf.normals[vv, uu], X[idx]
    dist = np.sum((Xs - Q) * N, axis=1)
    spacing = Q[:, 2] / surf.fx  # metres between grid points at that depth
    near = (np.abs(dist) < gate) & (np.linalg.norm(Xs - Q, axis=1) < gate + SPACINGS_ALONG * spacing)
    Q, N, Xs, dist = Q[near], N[near], Xs[near], dist[near]
    if len(Xs) == 0:
        return np.zeros(0), np.zeros((0, 6))
    sig = np.sqrt(depth_sigma_m(Q[:, 2]) ** 2 + PLANE_SIGMA_M ** 2)
    r = dist / sig
    J = np.hstack([N, np.cross(Xs, N)]) / sig[:, None]
    return r, J
