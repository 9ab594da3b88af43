"""Vectorised ray caster (numpy) against the analytic primitives of a World, and sensor models.

``Renderer(world, intrinsics).render(T_world_camera)`` returns

- ``color_bgr`` (H, W, 3) uint8, with photon/read noise and auto-gain,
- ``depth_m`` (H, W) float32, the *true* optical-axis depth (0 where nothing is hit),
- ``labels`` (H, W) int16: index + 1 of the primitive hit (0: nothing / sky).

``T_world_camera`` is the 4x4 camera-to-world transform, camera optical frame (x right,
y down, z forward). Speed: each primitive is only intersected with the rays of its projected
screen rectangle (its world bounding box clipped at the near plane), so cost follows the screen
area covered, not the number of objects.

``DepthNoise(seed).apply(depth_m)`` turns true depth into what a D455 returns (uint16 mm, 0 = no
depth); the model and its sources are documented on the class.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from services.capture.sim.world import MIP_LEVELS, NEAR_M, TEXTURE_SIZE, Box, Plane, Primitive, Quad, World
from wayguide.geometry import Intrinsics


#: D455 colour stream at 640x480 (OV9782 sensor, 4:3 crop of the 1280x800 array): librealsense
#: reports fx ~ fy ~ 380-390 px and a principal point a pixel or two off centre for this mode,
#: i.e. HFOV ~ 79 deg / VFOV ~ 64 deg. Depth is aligned to colour, so it shares these.
D455_COLOR = Intrinsics(640, 480, 386.0, 386.0, 321.2, 238.6)
#: A generic USB webcam at 640x480 with ~60 deg horizontal field of view (fx = 320 / tan 30deg).
WEBCAM = Intrinsics(640, 480, 554.3, 554.3, 319.5, 239.5)
WEBCAM_HFOV_DEG = 60.0


def webcam_intrinsics(width: int = WEBCAM.width, height: int = WEBCAM.height,
                      hfov_deg: float = WEBCAM_HFOV_DEG) -> Intrinsics:
    """A distortion-free side camera of ``width`` x ``height`` pixels and ``hfov_deg`` horizontal
    field of view, square pixels, principal point at the image centre (pixel centres are integer
    coordinates). The default is :data:`WEBCAM` itself (the paper's webcams); e.g. 1920x1080 at
    30 deg is a tele side lens that sees a car ~10x farther."""
    if (width, height, hfov_deg) == (WEBCAM.width, WEBCAM.height, WEBCAM_HFOV_DEG):
        return WEBCAM
    if width <= 0 or height <= 0 or not 1.0 <= hfov_deg <= 170.0:
        raise ValueError(f"side camera: expected width, height > 0 and 1 <= hfov_deg <= 170, "
                         f"got {width}x{height} at {hfov_deg} deg")
    f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
    return Intrinsics(int(width), int(height), f, f, (width - 1) / 2, (height - 1) / 2)

#: Optical axes (x right, y down, z forward) expressed in a body FLU frame (x fwd, y left, z up).
R_FLU_OPT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def look_pose(x_m: float, y_m: float, z_m: float, heading_deg: float = 90.0, pitch_deg: float = 0.0,
              roll_deg: float = 0.0) -> np.ndarray:
    """Camera-to-world 4x4 (optical frame) for a camera at (x, y, z) looking along ``heading_deg``
    (counter-clockwise from east: 90 = north), pitched ``pitch_deg`` (+ = up) and rolled
    ``roll_deg`` (+ = right side down): handy to render single test scenes."""
    ps, th, ro = math.radians(heading_deg), math.radians(pitch_deg), math.radians(roll_deg)
    Rz = np.array([[math.cos(ps), -math.sin(ps), 0], [math.sin(ps), math.cos(ps), 0], [0, 0, 1.0]])
    Ry = np.array([[math.cos(-th), 0, math.sin(-th)], [0, 1.0, 0], [-math.sin(-th), 0, math.cos(-th)]])
    Rx = np.array([[1.0, 0, 0], [0, math.cos(ro), -math.sin(ro)], [0, math.sin(ro), math.cos(ro)]])  # left side up
    T = np.eye(4)
    T[:3, :3] = Rz @ Ry @ Rx @ R_FLU_OPT
    T[:3, 3] = (x_m, y_m, z_m)
    return T


#: Farther hits are treated as the horizon (nothing hit).
FAR_M = 500.0

#: Sky colour gradient (BGR) from the horizon to the zenith.
SKY_HORIZON_BGR = np.array([235.0, 215.0, 195.0], np.float32)
SKY_ZENITH_BGR = np.array([215.0, 160.0, 110.0], np.float32)
#: Mip level bias: <0 keeps more detail (some aliasing), >0 blurs. 0.5 ~ what a lens + Bayer
#: demosaic do (a texel must cover ~1.4 pixels before it is resolved).
MIP_BIAS = 0.5


def _clip_rect(pc: np.ndarray, intr: Intrinsics) -> tuple[int, int, int, int] | None:
    """Pixel rectangle covered by the convex hull of camera-frame points ``pc`` (8 box corners)."""
    edges = ((0, 1), (0, 2), (0, 4), (1, 3), (1, 5), (2, 3), (2, 6), (3, 7), (4, 5), (4, 6), (5, 7), (6, 7))
    z = pc[:, 2]
    front = z > NEAR_M
    if not front.any():
        return None
    pts = [pc[front]]
    if not front.all():
        extra = []
        for a, b in edges:
            if front[a] != front[b]:
                s = (NEAR_M - z[a]) / (z[b] - z[a])
                extra.append(pc[a] + s * (pc[b] - pc[a]))
        if extra:
            pts.append(np.asarray(extra))
    p = np.concatenate(pts)
    zz = np.maximum(p[:, 2], NEAR_M)
    u = intr.fx_px * p[:, 0] / zz + intr.cx_px
    v = intr.fy_px * p[:, 1] / zz + intr.cy_px
    u0 = max(0, int(math.floor(u.min())))
    u1 = min(intr.width, int(math.ceil(u.max())) + 1)
    v0 = max(0, int(math.floor(v.min())))
    v1 = min(intr.height, int(math.ceil(v.max())) + 1)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


_CORNER_SEL = [[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)]


def _cached_aabb(p: Primitive):
    """World AABB of a primitive, recomputed only when its placement changed."""
    key = (getattr(p, "center_m", None), getattr(p, "size_m", None), getattr(p, "yaw_deg", None),
           getattr(p, "radius_m", None), getattr(p, "z0_m", None), getattr(p, "z1_m", None),
           getattr(p, "bounds_m", None), getattr(p, "z_m", None))
    cached = p.__dict__.get("_aabb_cache")
    if cached is not None and cached[0] == key:
        return cached[1]
    bb = p.aabb()
    p.__dict__["_aabb_cache"] = (key, bb)
    return bb


class Renderer:
    """Ray caster for one camera (one set of intrinsics) over a world."""

    def __init__(self, world: World, intrinsics: Intrinsics, seed: int = 0, color_noise: bool = True):
        self.world = world
        self.intr = intrinsics
        h, w = intrinsics.height, intrinsics.width
        self._u = ((np.arange(w, dtype=np.float64) - intrinsics.cx_px) / intrinsics.fx_px).astype(np.float32)
        self._v = ((np.arange(h, dtype=np.float64) - intrinsics.cy_px) / intrinsics.fy_px).astype(np.float32)
        #: |d| per pixel for camera rays (u, v, 1): range = depth * |d|.
        self._dnorm = np.sqrt(self._u[None, :] ** 2 + self._v[:, None] ** 2 + 1.0).astype(np.float32)
        self.color_noise = color_noise
        self._rng = np.random.default_rng([int(seed), 2654435761 % 2**31])
        pad = 64
        #: Unit-normal bank; every frame takes a random window (cheaper than fresh normals).
        self._noise_bank = self._rng.standard_normal((3, h + pad, w + pad), dtype=np.float32)  # planar
        self._pad = pad
        #: Per-frame byproducts other models use: cosine of incidence, primitive screen rects.
        self.last_cos = np.ones((h, w), np.float32)
        self.last_rects: list[tuple[int, int, int, int] | None] = []

    # -- geometry ---------------------------------------------------------------------------

    def world_dirs(self, R_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World-frame ray directions as three (H, W) planes: R @ (u, v, 1)."""
        R = np.asarray(R_wc, np.float32)
        out = []
        for k in range(3):
            row = R[k, 0] * self._u  # (W,)
            col = R[k, 1] * self._v + R[k, 2]  # (H,)
            out.append(col[:, None] + row[None, :])
        return tuple(out)

    def rect_of(self, prim: Primitive, R_wc: np.ndarray, origin: np.ndarray):
        return self.rects(R_wc, origin, [prim])[0]

    def rects(self, R_wc: np.ndarray, origin: np.ndarray, prims: list[Primitive]):
        """Screen rectangle (v0, v1, u0, u1) of each primitive's bounding box, None if off screen."""
        n = len(prims)
        out: list = [None] * n
        if n == 0:
            return out
        lo = np.empty((n, 3))
        hi = np.empty((n, 3))
        unbounded = np.zeros(n, bool)
        hidden = np.zeros(n, bool)
        for i, p in enumerate(prims):
            if not p.visible:
                hidden[i] = True
                lo[i] = hi[i] = 0.0
                continue
            bb = _cached_aabb(p)
            if bb is None:
                unbounded[i] = True
                lo[i] = hi[i] = 0.0
            else:
                lo[i], hi[i] = bb
        sel = np.array(_CORNER_SEL)  # (8, 3) of 0/1
        corners = lo[:, None, :] * (1 - sel) + hi[:, None, :] * sel  # (n, 8, 3)
        pc = (corners - origin) @ R_wc  # R^T (x - o)
        z = pc[..., 2]
        front = z > NEAR_M
        all_front = front.all(axis=1)
        any_front = front.any(axis=1)
        zz = np.maximum(z, NEAR_M)
        intr = self.intr
        u = intr.fx_px * pc[..., 0] / zz + intr.cx_px
        v = intr.fy_px * pc[..., 1] / zz + intr.cy_px
        u0 = np.maximum(0, np.floor(u.min(1))).astype(int)
        u1 = np.minimum(intr.width, np.ceil(u.max(1)).astype(int) + 1)
        v0 = np.maximum(0, np.floor(v.min(1))).astype(int)
        v1 = np.minimum(intr.height, np.ceil(v.max(1)).astype(int) + 1)
        for i in range(n):
            if hidden[i]:
                continue
            if unbounded[i]:
                out[i] = (0, intr.height, 0, intr.width)
            elif all_front[i]:
                if u0[i] < u1[i] and v0[i] < v1[i]:
                    out[i] = (int(v0[i]), int(v1[i]), int(u0[i]), int(u1[i]))
            elif any_front[i]:
                out[i] = _clip_rect(pc[i], intr)
        return out

    def cast(self, T_world_camera: np.ndarray, prims: list[Primitive] | None = None):
        """Nearest hit per pixel: (t (H,W) float32 depth with inf for none, labels int16, dirs)."""
        T = np.asarray(T_world_camera, np.float64)
        R = T[:3, :3]
        o = T[:3, 3]
        dx, dy, dz = self.world_dirs(R)
        h, w = self.intr.height, self.intr.width
        tbest = np.full((h, w), np.inf, np.float32)
        lab = np.zeros((h, w), np.int16)
        plist = self.world.prims if prims is None else prims
        rects = self.rects(R, o, plist)
        with np.errstate(divide="ignore", invalid="ignore"):
            ix, iy, iz = np.float32(1.0) / dx, np.float32(1.0) / dy, np.float32(1.0) / dz
            for i, (p, rect) in enumerate(zip(plist, rects)):
                if rect is None:
                    continue
                v0, v1, u0, u1 = rect
                win = (slice(v0, v1), slice(u0, u1))
                t = p.intersect(o, dx[win], dy[win], dz[win], (ix[win], iy[win], iz[win]))
                tb = tbest[win]
                m = t < tb
                np.copyto(tb, t, where=m)
                np.copyto(lab[win], np.int16(i + 1), where=m)
        # Grazing hits of infinite planes kilometres away count as the horizon (sky); it also keeps
        # texture coordinates inside int32.
        far = tbest > FAR_M
        tbest[far] = np.inf
        lab[far] = 0
        self.last_rects = rects
        return tbest, lab, (dx, dy, dz)

    # -- shading ----------------------------------------------------------------------------

    def _sample(self, stack: np.ndarray, texel_m: float, u: np.ndarray, v: np.ndarray,
                footprint_m: np.ndarray) -> np.ndarray:
        """Nearest-texel lookup in the mip level matching the pixel footprint (one gather)."""
        mask = TEXTURE_SIZE - 1
        inv = np.float32(1.0 / texel_m)
        iu = np.floor(u * inv).astype(np.int32) & mask
        iv = np.floor(v * inv).astype(np.int32) & mask
        # Level k once the footprint covers 2^(k - MIP_BIAS) texels (a sum of comparisons is much
        # cheaper than log2 on every pixel).
        # frexp's exponent e satisfies 2^(e-1) <= x < 2^e: level k once x >= 2^(k - MIP_BIAS).
        _, e = np.frexp(footprint_m * np.float32(inv * 2.0**MIP_BIAS))
        level = np.clip(e, 0, MIP_LEVELS - 1)
        flat = (level * TEXTURE_SIZE + iv) * TEXTURE_SIZE + iu
        return np.take(stack, flat)

    def render(self, T_world_camera: np.ndarray, color: bool = True):
        tbest, lab, (dx, dy, dz) = self.cast(T_world_camera)
        hit = np.isfinite(tbest)
        depth = np.where(hit, tbest, np.float32(0.0))
        if not color:
            return None, depth, lab
        T = np.asarray(T_world_camera, np.float64)
        o = T[:3, 3].astype(np.float32)
        h, w = self.intr.height, self.intr.width
        world = self.world
        light = world.lighting
        L = np.asarray(light.direction, np.float64)
        L = (L / np.linalg.norm(L)).astype(np.float32)
        inv_f = np.float32(1.0 / self.intr.fx_px)
        macro = world.macro.ravel()
        msize = world.macro.shape[0]
        inv_macro = np.float32(1.0 / world.macro_texel_m)
        one = np.float32(1.0)
        # Pixels sorted by label: every primitive then works on contiguous slices (no masks).
        labf = lab.ravel()
        order = np.argsort(labf, kind="stable")
        counts = np.bincount(labf.astype(np.intp), minlength=len(world.prims) + 1)
        starts = np.concatenate([[0], np.cumsum(counts)])
        first = int(counts[0])  # label 0 (nothing hit) first
        hit_order = order[first:]
        ts = np.take(tbest.ravel(), hit_order)
        sdx = np.take(dx.ravel(), hit_order)
        sdy = np.take(dy.ravel(), hit_order)
        sdz = np.take(dz.ravel(), hit_order)
        sdn = np.take(self._dnorm.ravel(), hit_order)
        sval = np.empty(len(hit_order), np.float32)
        scos = np.empty(len(hit_order), np.float32)
        for i, p in enumerate(world.prims):
            c = int(counts[i + 1])
            if c == 0:
                continue
            a0, a1 = int(starts[i + 1]) - first, int(starts[i + 2]) - first
            t = ts[a0:a1]
            ddx, ddy, ddz = sdx[a0:a1], sdy[a0:a1], sdz[a0:a1]
            dn = sdn[a0:a1]
            mat = world.materials[p.material]
            flat = None
            if isinstance(p, Plane):
                flat = (2, 1.0)
            elif isinstance(p, Quad):
                flat = (p.axis, p.sign)
            elif isinstance(p, Box):
                flat = p.single_face(o)
            if flat is not None:
                # One flat face: constant normal, so the lighting is one number and the surface
                # coordinates are two of the hit point's coordinates (far fewer array passes).
                axis, sign = flat
                dsel = (ddx, ddy, ddz)
                cos_inc = np.abs(dsel[axis]) / dn
                if isinstance(p, Plane):
                    uu = o[0] + t * ddx
                    vv = o[1] + t * ddy
                    py = vv
                else:
                    c, hs = p.center_m, p.size_m  # Box and Quad: coordinates from the face corner
                    ua, va = {0: (1, 2), 1: (0, 2), 2: (0, 1)}[axis]
                    uu = np.float32(o[ua] - c[ua] + hs[ua] / 2) + t * dsel[ua]
                    vv = np.float32(o[va] - c[va] + hs[va] / 2) + t * dsel[va]
                    py = (vv + np.float32(c[1] - hs[1] / 2)) if va == 1 else (
                        (uu + np.float32(c[1] - hs[1] / 2)) if ua == 1 else None)
                nvec = [0.0, 0.0, 0.0]
                nvec[axis] = sign
                shade_c = np.float32(light.ambient + light.diffuse * max(0.0, float(np.dot(nvec, L))))
                nz = np.float32(nvec[2])
            else:
                px = o[0] + t * ddx
                py = o[1] + t * ddy
                pz = o[2] + t * ddz
                nx, ny, nz, uu, vv = p.surface(px, py, pz)
                cos_inc = np.abs(nx * ddx + ny * ddy + nz * ddz) / dn
                shade_c = None
            scos[a0:a1] = cos_inc
            if mat.emissive:
                sval[a0:a1] = one
                continue
            footprint = t * dn * inv_f / np.maximum(cos_inc, np.float32(0.1))
            out = self._sample(world.texture_stack(p.material), mat.texel_m, uu, vv, footprint)
            if p.tag in ("floor", "wall", "ceiling"):
                # Large-scale wear/dirt on big surfaces only (small objects do not need it).
                im = np.floor((uu + vv * np.float32(0.7)) * inv_macro).astype(np.int32) & (msize - 1)
                jm = np.floor((vv - uu * np.float32(0.7)) * inv_macro).astype(np.int32) & (msize - 1)
                out *= np.take(macro, jm * msize + im)
            if shade_c is not None:
                shade = shade_c
            else:
                shade = np.maximum(nx * L[0] + ny * L[1] + nz * L[2], np.float32(0.0))
                shade *= np.float32(light.diffuse)
                shade += np.float32(light.ambient)
            if light.pools_period_m > 0:
                if py is None:
                    py = o[1] + t * ddy
                phase = np.cos(py * np.float32(2 * math.pi / light.pools_period_m))
                shade = shade * (one - np.float32(light.pools_depth * 0.5) * (one - phase))
            out *= shade
            if mat.kind == "car":
                # Windows: dark glass band on the upper part of vehicle sides and ends.
                win = (nz < 0.5) & (vv > 1.0) & (vv < 1.45)
                out[win] *= np.float32(0.25)
            sval[a0:a1] = out
        val = np.zeros(h * w, np.float32)
        val[hit_order] = sval
        val = val.reshape(h, w)
        cosmap = np.ones(h * w, np.float32)
        cosmap[hit_order] = scos
        cosmap = cosmap.reshape(h, w)
        self.last_cos = cosmap
        n_prims = len(world.prims)
        lut = np.zeros((n_prims + 1, 3), np.float32)
        for i, p in enumerate(world.prims):
            lut[i + 1] = world.materials[p.material].color_bgr
        cam_gain = float(min(4.0, max(1.0, 1.0 / max(light.gain, 1e-3))))
        val *= np.float32(light.gain * cam_gain)
        labi = lab.astype(np.intp)
        chans = [np.take(lut[:, k], labi) * val for k in range(3)]
        if not hit.all():
            sky = ~hit
            # Gradient in the sine of the elevation (no arctan per pixel).
            s = np.clip(-dz / self._dnorm, 0.0, 1.0)
            dim = np.float32((1.0 if light.sky else 0.15) * light.gain * cam_gain)
            for k in range(3):
                np.copyto(chans[k], (SKY_HORIZON_BGR[k] + (SKY_ZENITH_BGR[k] - SKY_HORIZON_BGR[k]) * s) * dim,
                          where=sky)
        if self.color_noise:
            oy, ox = self._rng.integers(0, self._pad, 2)
            # sigma^2 = read^2 + shot * I in 8-bit DN: read ~1.2 DN, shot ~0.02 DN per DN (a small
            # CMOS at unity gain), both scaled by the analogue gain. Luminance noise (common to the
            # three channels, as after demosaicing) plus a weaker independent chroma part.
            lum = (chans[0] + chans[1] + chans[2]) * np.float32(1.0 / 3.0)
            sigma = cv2.sqrt(lum * np.float32(0.02) + np.float32(1.5))
            if cam_gain != 1.0:
                sigma *= np.float32(cam_gain)
            bank = self._noise_bank
            nl = bank[0, oy : oy + h, ox : ox + w] * sigma
            chroma = np.float32(0.8)
            for k in range(3):
                chans[k] += nl
                if k:
                    chans[k] += bank[k, oy : oy + h, ox : ox + w] * chroma
        img = cv2.merge([cv2.convertScaleAbs(c) for c in chans])
        return img, depth, lab

    def silhouette_px(self, T_world_camera: np.ndarray, prims: list[Primitive], box: list[float]) -> int:
        """Pixels inside ``box`` (x1, y1, x2, y2) where ``prims`` alone would be hit (no occluders)."""
        T = np.asarray(T_world_camera, np.float64)
        R = T[:3, :3].astype(np.float32)
        o = T[:3, 3]
        u0, v0 = max(0, int(box[0])), max(0, int(box[1]))
        u1, v1 = min(self.intr.width, int(box[2]) + 1), min(self.intr.height, int(box[3]) + 1)
        if u0 >= u1 or v0 >= v1:
            return 0
        uu, vv = self._u[u0:u1], self._v[v0:v1]
        dirs = [(R[k, 1] * vv + R[k, 2])[:, None] + (R[k, 0] * uu)[None, :] for k in range(3)]
        hit = np.zeros((v1 - v0, u1 - u0), bool)
        with np.errstate(divide="ignore", invalid="ignore"):
            for p in prims:
                hit |= np.isfinite(p.intersect(o, *dirs))
        return int(hit.sum())

    def fill_map(self, labels: np.ndarray) -> np.ndarray:
        """Per-pixel depth fill fraction of the material hit (1 where nothing is hit)."""
        lut = np.ones(len(self.world.prims) + 1, np.float32)
        for i, p in enumerate(self.world.prims):
            lut[i + 1] = self.world.materials[p.material].depth_fill
        return lut[labels]


# ---------------------------------------------------------------------------------------------
# D455 depth model
# ---------------------------------------------------------------------------------------------

#: D455 stereo baseline (datasheet: 95 mm).
D455_BASELINE_M = 0.095
#: Sub-pixel RMS of the D4xx stereo matcher: Intel's "Tuning depth cameras for best performance"
#: (Grunnet-Jepsen et al.) gives RMS_z = z^2 * subpixel / (f_px * baseline) with subpixel ~0.08
#: on textured targets; the D455 datasheet promises < 2 % at 4 m (this gives ~0.9 % at 4 m with f=386).
D455_SUBPIXEL = 0.08
#: Min-Z: datasheet 52 cm at 1280x720 depth, min-z scales with resolution -> ~40 cm at 640x480.
D455_MIN_M = 0.40
#: Reported depth beyond this is dropped (capture clamps; D455 error at 10 m is already ~5 %).
D455_MAX_M = 10.0


#: Margin of the noise banks around the image size (random window offsets per frame).
BANK_PAD_PX = 96


class ScaledRenderer:
    """A camera ray-cast at ``scale`` of its resolution and resized to full size (bilinear
    colour, nearest depth and labels): ~``scale**2`` of the cost. The image then holds only the
    detail of the smaller render, so it suits recordings whose side images are not read by a
    detector (``crossroad --detector sim`` uses the true boxes); geometry (``intr``, boxes,
    label counts, silhouettes) stays at full resolution."""

    def __init__(self, world: World, intrinsics: Intrinsics, scale: float, seed: int = 0, color_noise: bool = True):
        if not 0.0 < scale <= 1.0:
            raise ValueError(f"render scale: expected 0 < scale <= 1, got {scale}")
        self.intr = intrinsics
        self.scale = float(scale)
        w, h = max(1, round(intrinsics.width * scale)), max(1, round(intrinsics.height * scale))
        sx, sy = w / intrinsics.width, h / intrinsics.height
        # Pixel centres map as (u + 0.5) * s - 0.5 (what cv2.resize assumes).
        small = Intrinsics(w, h, intrinsics.fx_px * sx, intrinsics.fy_px * sy,
                           (intrinsics.cx_px + 0.5) * sx - 0.5, (intrinsics.cy_px + 0.5) * sy - 0.5)
        self._sx, self._sy = sx, sy
        self.inner = Renderer(world, small, seed=seed, color_noise=color_noise)

    def render(self, T_world_camera: np.ndarray, color: bool = True):
        img, depth, lab = self.inner.render(T_world_camera, color)
        size = (self.intr.width, self.intr.height)
        if img is not None:
            img = cv2.resize(img, size, interpolation=cv2.INTER_LINEAR)
        depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
        lab = cv2.resize(lab, size, interpolation=cv2.INTER_NEAREST)
        return img, depth, lab

    def silhouette_px(self, T_world_camera: np.ndarray, prims: list[Primitive], box: list[float]) -> int:
        """Full-resolution pixel count of the silhouette (counted at the render scale)."""
        small = [box[0] * self._sx, box[1] * self._sy, box[2] * self._sx, box[3] * self._sy]
        return int(round(self.inner.silhouette_px(T_world_camera, prims, small) / (self._sx * self._sy)))


class DepthNoise:
    """What a D455 makes of a true depth image.

    Sources modelled (each with its named parameter):

    - Axial noise ``sigma_z = z^2 * subpixel / (f * B)`` (Intel tuning white paper), half white,
      half spatially correlated over ~3 px (the census/SAD window of the matcher), growing with
      1/cos of the incidence angle at grazing surfaces.
    - Min-Z: nothing below ``min_m`` (the matcher's disparity search range) -> 0.
    - Max range ``max_m`` -> 0.
    - Left invalid band: the left imager is the reference; columns u < f*B/z see nothing in the
      right imager -> 0 (a band ~18 px wide at 2 m, wider when close).
    - Occlusion shadow: background just left of a foreground edge is hidden from the right
      imager -> 0, computed exactly from disparities along each row.
    - Flying pixels: at depth edges some pixels take a value between foreground and background.
    - Dropouts: random speckle (``speckle_frac``), clustered blobs (``blob_frac``), low-return
      materials (Material.depth_fill: dark, glossy, glass) in clusters, grazing angles.
    - Quantisation to 1 mm (depth units 0.001).
    """

    def __init__(self, seed: int = 0, intrinsics: Intrinsics = D455_COLOR, baseline_m: float = D455_BASELINE_M,
                 subpixel: float = D455_SUBPIXEL, min_m: float = D455_MIN_M, max_m: float = D455_MAX_M,
                 speckle_frac: float = 0.004, blob_frac: float = 0.015, flying_frac: float = 0.3,
                 grazing_cos: float = 0.08, noise_scale: float = 1.0):
        self.intr = intrinsics
        self.baseline_m = baseline_m
        self.subpixel = subpixel
        self.min_m = min_m
        self.max_m = max_m
        self.speckle_frac = speckle_frac
        self.blob_frac = blob_frac
        self.flying_frac = flying_frac
        self.grazing_cos = grazing_cos
        self.noise_scale = noise_scale
        self._rng = np.random.default_rng([int(seed), 31337])
        self._bank_shape = None

    def _make_banks(self, h: int, w: int) -> None:
        # Banks a little larger than the image; each frame takes a random window (and the windows
        # of the different banks are drawn independently), far cheaper than fresh noise.
        H, W = h + BANK_PAD_PX, w + BANK_PAD_PX
        rng = self._rng
        white = rng.standard_normal((H, W), dtype=np.float32)
        corr = cv2.GaussianBlur(rng.standard_normal((H, W), dtype=np.float32), (0, 0), 1.5)
        corr /= corr.std()
        self._gauss = (white + corr) * np.float32(math.sqrt(0.5))
        self._uniform = rng.random((H, W), dtype=np.float32)
        # Correlated uniform field (clusters): blurred normal mapped through its CDF.
        # Two scales so that dropout clusters are irregular, not round spots.
        blob = cv2.GaussianBlur(rng.standard_normal((H, W), dtype=np.float32), (0, 0), 6.0)
        blob /= blob.std()
        fine = cv2.GaussianBlur(rng.standard_normal((H, W), dtype=np.float32), (0, 0), 1.5)
        blob += 0.6 * fine / fine.std()
        # Rank transform: exactly uniform marginals, spatially clustered.
        ranks = np.empty(blob.size, np.float32)
        ranks[np.argsort(blob, axis=None)] = (np.arange(blob.size, dtype=np.float32) + 0.5) / blob.size
        self._cuniform = ranks.reshape(H, W)
        # Random speckle and clustered blobs do not depend on the scene: one boolean bank.
        self._random_drop = (self._uniform < self.speckle_frac) | (
            self._cuniform[::-1, ::-1] < self.blob_frac)  # flipped: independent of the fill clusters
        self._bank_shape = (h, w)

    def _crop(self, bank: np.ndarray, h: int, w: int) -> np.ndarray:
        oy = int(self._rng.integers(0, bank.shape[0] - h + 1))
        ox = int(self._rng.integers(0, bank.shape[1] - w + 1))
        return bank[oy : oy + h, ox : ox + w]

    def apply(self, depth_m: np.ndarray, fill: np.ndarray | None = None,
              cos_incidence: np.ndarray | None = None) -> np.ndarray:
        """True depth (m, 0 = nothing) -> D455 depth, uint16 millimetres, 0 = no depth."""
        z = np.asarray(depth_m, np.float32)
        h, w = z.shape
        if self._bank_shape != (h, w):
            self._make_banks(h, w)
        f = np.float32(self.intr.fx_px * w / self.intr.width)
        fb = f * np.float32(self.baseline_m)
        valid = z > 0
        sigma = z * z * np.float32(self.subpixel * self.noise_scale) / fb
        if cos_incidence is not None:
            sigma = sigma / np.maximum(cos_incidence, np.float32(0.2))
        zn = z + sigma * self._crop(self._gauss, h, w)

        # Flying pixels at depth edges: a value between the neighbourhood min and max.
        if self.flying_frac > 0:
            zbg = np.where(valid, z, np.float32(self.max_m * 2))
            kernel = np.ones((3, 3), np.uint8)
            zmin = cv2.erode(zbg, kernel)
            zmax = cv2.dilate(zbg, kernel)
            edge = (zmax - zmin) > np.float32(0.08) * zmin + np.float32(0.05)
            u = self._crop(self._uniform, h, w)
            fly = edge & valid & (zmax < self.max_m * 1.5) & (u < self.flying_frac)
            mix = u / np.float32(max(self.flying_frac, 1e-6))
            zn = np.where(fly, zmin + (zmax - zmin) * mix, zn)

        drop = ~valid | (zn < self.min_m) | (zn > self.max_m)
        # Left invalid band: u < f*B/z.
        disp = np.zeros_like(z)
        np.divide(fb, z, out=disp, where=valid)
        cols = np.arange(w, dtype=np.float32)[None, :]
        drop |= cols < disp
        # Occlusion shadow: pixel x (disparity d) is hidden if some x' > x has x' - d' <= x - d.
        xr = cols - disp
        rev = np.minimum.accumulate(xr[:, ::-1], axis=1)[:, ::-1]
        nxt = np.empty_like(rev)
        nxt[:, :-1] = rev[:, 1:]
        nxt[:, -1] = np.inf
        drop |= xr > nxt + np.float32(0.5)
        # Dropouts.
        drop |= self._crop(self._random_drop, h, w)
        if fill is not None:
            drop |= self._crop(self._cuniform, h, w) > fill
        if cos_incidence is not None and self.grazing_cos > 0:
            drop |= cos_incidence < self._crop(self._uniform, h, w) * np.float32(self.grazing_cos)
        zn *= np.float32(1000.0)
        zn += np.float32(0.5)  # round to the nearest mm on the cast below (values are >= 0 here)
        zn[drop] = 0
        np.clip(zn, 0, 65535, out=zn)
        return zn.astype(np.uint16)
