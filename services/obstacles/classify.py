"""Per-cell classes on a downsampled grid: floor, obstacle, drop-off, overhang, wall, unknown.

The depth frame is block-averaged to cells of ``step`` x ``step`` pixels (valid pixels only),
which both cuts the work by step^2 and the stereo noise by about ``step``. For every cell the
measured point is expressed in a gravity-aligned frame on the floor: ``height`` above the fitted
floor, ``forward`` and ``lateral`` along the floor (forward = where the head faces), ``horiz`` =
horizontal distance from the camera's foot point.

- floor: ``|height| <= tol(horiz)``;
- drop_off: ``height < -tol``: depth beyond where the floor should be (curb, stairs, hole);
- obstacle: ``tol < height <= head``; overhang: such a cell at or above ``overhang_min_height_m``
  whose floor bin holds nothing lower (free space under it that a cane sweeps through);
- wall is decided per hazard in hazards.py (wide and tall); unknown: no depth;
- other: beyond range, or above the head (ceilings, canopies, sky).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from services.obstacles.floor import FloorPlane, Intrinsics, floor_tolerance_m

OTHER, FLOOR, OBSTACLE, DROP_OFF, OVERHANG, WALL, UNKNOWN = 0, 1, 2, 3, 4, 5, 6
LABELS = {"other": OTHER, "floor": FLOOR, "obstacle": OBSTACLE, "drop_off": DROP_OFF,
          "overhang": OVERHANG, "wall": WALL, "unknown": UNKNOWN}
#: Share of a cell's pixels that must have depth for the cell to have depth.
MIN_VALID_SHARE = 0.5
#: Floor bins for the overhang test (metres): about a cane's sweep resolution.
BIN_M = 0.15
#: The floor tolerance is widened by this many sigmas of the floor plane's own uncertainty
#: (added in quadrature): nothing where the depth fit saw the floor, a lot where the plane is the
#: IMU prior alone (2 deg of attitude error is 7 cm at 2 m).
PLANE_SIGMA_K = 2.0
#: Forward along the floor is the optical axis's floor projection; when that projection is
#: shorter than this (the axis within 30 deg of straight down, sin 30 = 0.5: pitch >= 60 deg)
#: image-up is mixed in, fully when straight down, so forward stays defined. Walking pitches
#: (10-40 deg) stay well below it, so there roll no longer swings the corridor sideways.
LOOK_DOWN_AXIS_HORIZ = 0.5


def downsample_depth(depth_m: np.ndarray, step: int) -> np.ndarray:
    """Block mean of the valid (> 0) depth; 0 where less than half the block has depth."""
    h, w = depth_m.shape
    gh, gw = h // step, w // step
    d = depth_m[: gh * step, : gw * step].astype(np.float32, copy=False)
    if step == 1:
        return d.copy()
    valid = (d > 0).astype(np.float32)
    s = cv2.resize(d, (gw, gh), interpolation=cv2.INTER_AREA)
    c = cv2.resize(valid, (gw, gh), interpolation=cv2.INTER_AREA)
    out = np.zeros_like(s)
    ok = c >= MIN_VALID_SHARE
    out[ok] = s[ok] / c[ok]
    return out


#: Flying pixels (a value between a near edge and the far background, D4xx and any stereo or
#: ToF camera make them) float in mid-air beside thin things: a cell lying more than this
#: (plus FLYING_JUMP_PER_M * z) above its nearest and below its farthest left/right neighbour
#: is one. Left/right only: the phantoms that matter spill sideways into the next sector, and
#: the rows of a staircase seen from above are all "between" the treads above and below them.
FLYING_JUMP_M = 0.05
FLYING_JUMP_PER_M = 0.05


def remove_flying(cells: np.ndarray) -> np.ndarray:
    """Cells strictly between a much nearer and a much farther row neighbour: set to 0 (no depth).

    A thin pole (one cell wide) is a local minimum and stays; only in-between values go.
    """
    big = np.float32(1e3)
    z = cells
    kernel = np.ones((1, 3), np.uint8)  # the row neighbours
    near = cv2.erode(np.where(z > 0, z, big), kernel)
    far = cv2.dilate(z, kernel)
    jump = np.float32(FLYING_JUMP_M) + np.float32(FLYING_JUMP_PER_M) * z
    flying = (z > 0) & (z - near > jump) & (far - z > jump)
    out = z.copy()
    out[flying] = 0.0
    return out


@dataclass
class Geometry:
    """Per-cell geometry under one floor plane (all H x W float32 of the grid)."""

    depth_m: np.ndarray
    valid: np.ndarray
    height_m: np.ndarray
    forward_m: np.ndarray
    lateral_m: np.ndarray
    horiz_m: np.ndarray
    d_up: np.ndarray  # up . r
    d_fw: np.ndarray  # forward . r (forward_m = z d_fw, also where there is no depth)
    d_rt: np.ndarray  # right . r
    tol_m: np.ndarray


def floor_axes(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward and right unit vectors along the floor, in the camera frame.

    Forward is the camera's optical axis (z) projected on the floor: the heading, whatever the
    head's roll (image-up mixed in always swung the "ahead" corridor sideways with roll: 15 deg
    of roll at 10 deg pitch put a pole 3 m straight ahead out of it). Only when looking nearly
    straight down, where the axis's floor projection shrinks to nothing, is image-up (-y) mixed
    in (weight rising from 0 at LOOK_DOWN_AXIS_HORIZ to 1 straight down), so forward stays
    defined (then the top of the image is forward).
    """
    z = np.array([0.0, 0.0, 1.0])
    z_h = np.linalg.norm(z - (z @ up) * up)  # length of the optical axis's floor projection
    w = float(np.clip((LOOK_DOWN_AXIS_HORIZ - z_h) / LOOK_DOWN_AXIS_HORIZ, 0.0, 1.0))
    v = z + w * np.array([0.0, -1.0, 0.0])
    fwd = v - (v @ up) * up
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, up)
    return fwd, right / np.linalg.norm(right)


def cell_points(grid: Intrinsics, depth_m: np.ndarray) -> np.ndarray:
    """3-D points (H x W x 3) of the cells in the camera frame."""
    xs, ys = grid.rays()
    return np.stack([depth_m * xs, depth_m * ys, depth_m], axis=-1)


def geometry(grid: Intrinsics, depth_m: np.ndarray, plane: FloorPlane, cfg) -> Geometry:
    xs, ys = grid.rays()
    up = plane.up.astype(np.float32)
    fwd, right = floor_axes(plane.up)
    fwd, right = fwd.astype(np.float32), right.astype(np.float32)
    d_up = up[0] * xs + up[1] * ys + up[2]
    d_fw = fwd[0] * xs + fwd[1] * ys + fwd[2]
    d_rt = right[0] * xs + right[1] * ys + right[2]
    z = depth_m
    valid = (z >= cfg.min_range_m) & (z <= cfg.max_range_m)
    height = np.float32(plane.height_m) + z * d_up
    forward = z * d_fw
    lateral = z * d_rt
    horiz = np.sqrt(forward * forward + lateral * lateral)
    tol = floor_tolerance_m(horiz, cfg.floor_tol_base_m, cfg.floor_tol_per_m, cfg.floor_tol_per_m2)
    if plane.cov is not None and plane.basis is not None:
        e1, e2 = (b.astype(np.float32) for b in plane.basis)
        q1 = z * (e1[0] * xs + e1[1] * ys + e1[2])
        q2 = z * (e2[0] * xs + e2[1] * ys + e2[2])
        c = plane.cov.astype(np.float32)
        var = (c[0, 0] + c[1, 1] * q1 * q1 + c[2, 2] * q2 * q2
               + 2 * (c[0, 1] * q1 + c[0, 2] * q2 + c[1, 2] * q1 * q2))
        tol = np.sqrt(tol * tol + np.float32(PLANE_SIGMA_K ** 2) * np.maximum(var, 0))
    return Geometry(z, valid, height, forward, lateral, horiz, d_up, d_fw, d_rt, tol.astype(np.float32))


def classify(geo: Geometry, cfg) -> np.ndarray:
    """Label per cell (uint8, values of LABELS; wall is assigned later per hazard)."""
    labels = np.full(geo.depth_m.shape, OTHER, np.uint8)
    labels[geo.depth_m <= 0] = UNKNOWN
    v = geo.valid
    h, tol = geo.height_m, geo.tol_m
    head = cfg.user_height_m + cfg.head_margin_m
    floor = v & (np.abs(h) <= tol)
    # Ground read deeper than max_range_m where the floor should be (d_up < 0: the ray meets the
    # floor) is lower ground, not "other": a 1.5-3 m drop (loading dock, platform edge,
    # stairwell) seen 2-3 m ahead reads 5 m or more. Only for drop-offs: the depth itself is not
    # trusted there for anything raised.
    beyond = geo.depth_m > cfg.max_range_m
    drop = (v | beyond) & (h < -tol) & (geo.d_up < 0)
    raised = v & (h > tol) & (h <= head)
    labels[floor] = FLOOR
    labels[drop] = DROP_OFF
    labels[raised] = OBSTACLE
    high = raised & (h >= cfg.overhang_min_height_m)
    if high.any():
        # The lowest raised point in each floor bin: with nothing low under it, it is an overhang.
        fi = np.floor(geo.forward_m[raised] / BIN_M).astype(np.int32)
        li = np.floor(geo.lateral_m[raised] / BIN_M).astype(np.int32)
        fi -= fi.min()
        li -= li.min()
        ncol = int(li.max()) + 1
        key = fi * ncol + li
        lowest = np.full(int(key.max()) + 1, np.inf, np.float32)
        np.minimum.at(lowest, key, h[raised])
        cell_low = np.full(h.shape, np.inf, np.float32)
        cell_low[raised] = lowest[key]
        labels[high & (cell_low >= cfg.overhang_min_height_m)] = OVERHANG
    return labels


def upsample_labels(labels: np.ndarray, step: int, shape: tuple[int, int]) -> np.ndarray:
    """Grid labels back to the image size (nearest), for the label image and the overlay."""
    full = np.repeat(np.repeat(labels, step, axis=0), step, axis=1)
    out = np.zeros(shape, np.uint8)
    hh, ww = min(shape[0], full.shape[0]), min(shape[1], full.shape[1])
    out[:hh, :ww] = full[:hh, :ww]
    return out
