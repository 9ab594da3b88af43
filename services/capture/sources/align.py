"""Depth-to-colour alignment (pure numpy), the same mapping as librealsense's ``rs.align``.

Used where frames do not arrive as a librealsense frameset (sensors read one by one from a
recording). Every depth pixel is deprojected at its two corners, moved into the colour frame with
the depth->colour extrinsics and projected with the colour intrinsics; the covered colour pixels
take the depth value, the nearest depth winning where several land on one pixel (z-buffer).
"""

from __future__ import annotations

import numpy as np

from services.capture.sources.base import Intrinsics

#: Half a pixel: librealsense maps the two corners of each depth pixel, then rounds.
HALF_PX = 0.5
#: A depth pixel covers ~fx_color/fx_depth colour pixels (about 1.6 on a D4xx); a footprint wider
#: than this is a degenerate projection (a point at the colour camera's centre) and is skipped.
MAX_FOOTPRINT_PX = 8


def _distort(x: np.ndarray, y: np.ndarray, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Normalised undistorted coords -> distorted, per the model of ``rs2_project_point_to_pixel``."""
    k = list(intr.coeffs) + [0.0] * (5 - len(intr.coeffs))
    if intr.model in ("none", "") or not any(k):
        return x, y
    if intr.model in ("brown_conrady", "inverse_brown_conrady", "modified_brown_conrady"):
        r2 = x * x + y * y
        f = 1 + k[0] * r2 + k[1] * r2 * r2 + k[4] * r2 * r2 * r2
        xd = x * f
        yd = y * f
        if intr.model == "modified_brown_conrady":
            x, y = xd, yd
        dx = xd + 2 * k[2] * x * y + k[3] * (r2 + 2 * x * x)
        dy = yd + 2 * k[3] * x * y + k[2] * (r2 + 2 * y * y)
        return dx, dy
    return x, y


def align_depth_to_color(
    depth: np.ndarray,
    depth_intr: Intrinsics,
    color_intr: Intrinsics,
    rotation: np.ndarray,
    translation: np.ndarray,
    depth_units_m: float,
) -> np.ndarray:
    """Depth image (uint16, depth sensor pixels) -> uint16 depth in colour pixels (0 = none).

    ``rotation`` (3x3) and ``translation`` (3, metres) map a point from the depth frame to the
    colour frame: ``p_color = rotation @ p_depth + translation``.
    """
    h, w = depth.shape
    out_h, out_w = color_intr.height, color_intr.width
    vs, us = np.nonzero(depth)
    vs, us = vs.astype(np.float32), us.astype(np.float32)
    raw = depth[depth > 0]
    z = raw.astype(np.float32) * np.float32(depth_units_m)
    rot = np.asarray(rotation, np.float32).reshape(3, 3)
    tr = np.asarray(translation, np.float32).reshape(3)
    corners = []
    for off in (-HALF_PX, HALF_PX):
        xn = (us + np.float32(off - depth_intr.cx_px)) * np.float32(1.0 / depth_intr.fx_px)
        yn = (vs + np.float32(off - depth_intr.cy_px)) * np.float32(1.0 / depth_intr.fy_px)
        px_, py_ = xn * z, yn * z
        # Row by row rather than rot @ points: no BLAS threads fighting over busy cores.
        q = [rot[i, 0] * px_ + rot[i, 1] * py_ + rot[i, 2] * z + tr[i] for i in range(3)]
        with np.errstate(divide="ignore", invalid="ignore"):
            xd, yd = _distort(q[0] / q[2], q[1] / q[2], color_intr)
        px = xd * color_intr.fx_px + color_intr.cx_px
        py = yd * color_intr.fy_px + color_intr.cy_px
        corners.append((np.floor(px + HALF_PX), np.floor(py + HALF_PX)))
    (x0, y0), (x1, y1) = corners
    ok = np.isfinite(x0) & np.isfinite(x1) & np.isfinite(y0) & np.isfinite(y1)
    ok &= (x0 >= 0) & (y0 >= 0) & (x1 < out_w) & (y1 < out_h)
    ok &= (x1 - x0 < MAX_FOOTPRINT_PX) & (y1 - y0 < MAX_FOOTPRINT_PX)
    x0, x1, y0, y1, raw = x0[ok].astype(np.int32), x1[ok].astype(np.int32), y0[ok].astype(np.int32), \
        y1[ok].astype(np.int32), raw[ok]
    # Nearest wins: out[idx] = min(out[idx], v) keeps one arbitrary writer per repeated index;
    # the few writers that lost are then folded in with np.minimum.at (only the collisions).
    empty = np.iinfo(np.uint16).max
    out = np.full(out_h * out_w, empty, np.uint16)
    if raw.size:
        wx, wy = x1 - x0, y1 - y0
        base = y0 * out_w + x0
        for dy in range(int(wy.max()) + 1):
            for dx in range(int(wx.max()) + 1):
                if dx == 0 and dy == 0:
                    idx, vals = base, raw
                else:
                    sel = np.flatnonzero((wx >= dx) & (wy >= dy))
                    if sel.size == 0:
                        continue
                    idx, vals = base[sel] + (dy * out_w + dx), raw[sel]
                out[idx] = np.minimum(out[idx], vals)
                lost = out[idx] > vals
                if lost.any():
                    np.minimum.at(out, idx[lost], vals[lost])
    out[out == empty] = 0
    return out.reshape(out_h, out_w)
