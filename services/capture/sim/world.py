"""Scene description for the simulator: analytic primitives, materials and procedural textures.

World frame: x east, y north (walking direction at the start of every scenario), z up, the
walking surface at z = 0 unless a scene says otherwise. Lengths in metres.

Primitives are plain mutable objects: a simulator moves dynamic ones (people, vehicles) by
setting ``center_m`` / ``yaw_deg`` before each render. Each primitive carries

- ``material``: name of a :class:`Material` of the world (colour, texture, how well the D455
  sees it in depth),
- ``obj``: object id shared by the parts of one thing (a vehicle's body and cabin, a stair
  flight), the unit of ground truth and of the label image,
- ``tag``: what it is for ground truth (floor, wall, obstacle, vehicle, person, ...).

Intersection routines take one ray origin (a pinhole camera) and an array of ray directions
whose camera-frame z component is 1, so the ray parameter ``t`` *is* the optical-axis depth of
the hit; they return ``t`` with ``inf`` for a miss.

Textures are built once per world (deterministic from the world seed) as tileable images in
surface coordinates (metres on the surface), with a mip pyramid so distant surfaces do not
alias. Texture kinds: ``noise`` (multi-octave 1/f noise with speckles: rich for optical flow
and corners), ``bricks``, ``tiles``, ``slabs`` (pavement), ``asphalt``, ``blank`` (almost
uniform: the texture-poor failure case), ``stripes`` (road markings, hazard tape), ``car``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

import numpy as np

#: Texture images are SIZE x SIZE texels (power of two so wrapping is a bit mask).
TEXTURE_SIZE = 512
#: Mip levels kept per texture (texel sizes x1 .. x16): enough for 1 cm texels seen up to ~20 m.
MIP_LEVELS = 5
#: Rays closer than this to the camera centre are ignored (the camera housing itself).
NEAR_M = 0.05


# ---------------------------------------------------------------------------------------------
# Materials and textures
# ---------------------------------------------------------------------------------------------


@dataclass
class Material:
    """Appearance of a surface.

    ``color_bgr`` is the mean albedo (0-255); the texture multiplies it by values around 1
    with a spread of ``contrast``. ``texel_m`` is the size of one texel on the surface.
    ``depth_fill`` is the fraction of pixels the D455 stereo matcher returns on this surface
    (1 = all; dark, glossy or glass surfaces return less: see render.DepthNoise).
    ``emissive`` surfaces (sky, lamps) ignore lighting.
    """

    name: str
    kind: str = "noise"
    color_bgr: tuple[float, float, float] = (128.0, 128.0, 128.0)
    contrast: float = 0.35
    texel_m: float = 0.01
    depth_fill: float = 1.0
    emissive: bool = False


def _fft_noise(rng: np.random.Generator, size: int, beta: float, low_cut: float = 1.0) -> np.ndarray:
    """Tileable noise with a 1/f^beta amplitude spectrum, normalised to zero mean, unit std."""
    white = rng.standard_normal((size, size))
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    f = np.sqrt(fx * fx + fy * fy) * size
    f[0, 0] = 1.0
    amp = 1.0 / np.maximum(f, low_cut) ** beta
    amp[0, 0] = 0.0
    out = np.fft.irfft2(np.fft.rfft2(white) * amp, s=(size, size))
    out -= out.mean()
    return out / (out.std() + 1e-12)


def _speckles(rng: np.random.Generator, size: int, count: int, radius_px: float) -> np.ndarray:
    """Random dark/bright dots (stains, gravel): strong corners for feature trackers."""
    img = np.zeros((size, size))
    ys = rng.integers(0, size, count)
    xs = rng.integers(0, size, count)
    vals = rng.choice([-1.0, 1.0], count) * rng.uniform(0.5, 1.0, count)
    r = int(math.ceil(radius_px))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    disk = (xx * xx + yy * yy) <= radius_px * radius_px
    for y, x, v in zip(ys, xs, vals):
        iy = (y + yy[disk]) % size
        ix = (x + xx[disk]) % size
        img[iy, ix] = v
    return img


def make_texture(kind: str, rng: np.random.Generator, size: int = TEXTURE_SIZE) -> np.ndarray:
    """A tileable texture of zero mean and roughly unit contrast (multiplied by Material.contrast)."""
    n = size
    if kind == "blank":
        # Painted wall: only a faint low-frequency shading, nearly nothing to track.
        return 0.08 * _fft_noise(rng, n, 2.0, low_cut=2.0)
    if kind == "noise":
        base = 0.6 * _fft_noise(rng, n, 1.1, low_cut=2.0) + 0.4 * _fft_noise(rng, n, 0.6, low_cut=8.0)
        return base + 0.9 * _speckles(rng, n, n * n // 900, 2.5)
    if kind == "asphalt":
        grain = _fft_noise(rng, n, 0.3, low_cut=16.0)
        return 0.5 * grain + 0.4 * _fft_noise(rng, n, 1.5, low_cut=2.0) + 0.6 * _speckles(rng, n, n * n // 500, 1.5)
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float64)
    fine = _fft_noise(rng, n, 0.9, low_cut=4.0)
    if kind in ("bricks", "tiles", "slabs"):
        if kind == "bricks":
            bw, bh, mortar = n / 8, n / 32, 2  # 64 x 16 texels: 256 x 64 mm bricks with 4 mm texels
        elif kind == "tiles":
            bw, bh, mortar = n / 8, n / 8, 2
        else:
            bw, bh, mortar = n / 4, n / 4, 3
        row = np.floor(yy / bh)
        shift = (row % 2) * (bw / 2) if kind == "bricks" else 0.0
        col = np.floor((xx + shift) / bw)
        ncells = int(n / bw) + 2
        cell_val = rng.uniform(-1.0, 1.0, (int(n / bh) + 2, ncells + 2))
        per_cell = cell_val[row.astype(int) % cell_val.shape[0], col.astype(int) % cell_val.shape[1]]
        in_mortar = ((yy % bh) < mortar) | (((xx + shift) % bw) < mortar)
        out = 0.6 * per_cell + 0.5 * fine
        out[in_mortar] = -1.6
        return out + 0.5 * _speckles(rng, n, n * n // 2500, 2.0)
    if kind == "stripes":
        # Zebra crossing / hazard stripes along the v axis: 0.5 m bars with 1 cm texels.
        bars = np.where((yy % (n / 4)) < (n / 8), 1.0, -1.0)
        return bars + 0.15 * fine
    if kind == "car":
        # Painted metal with a darker band (windows) in the upper part of every 1.28 m of v.
        return 0.15 * fine
    raise ValueError(f"texture kind: expected one of noise/blank/asphalt/bricks/tiles/slabs/stripes/car, got {kind!r}")


def mip_pyramid(tex: np.ndarray, levels: int = MIP_LEVELS) -> list[np.ndarray]:
    """Box-filtered pyramid, every level kept at full size (nearest lookups stay one gather)."""
    out = [tex.astype(np.float32)]
    n = tex.shape[0]
    for k in range(1, levels):
        f = 2**k
        small = tex.reshape(n // f, f, n // f, f).mean(axis=(1, 3))
        out.append(np.repeat(np.repeat(small, f, axis=0), f, axis=1).astype(np.float32))
    return out


DEFAULT_MATERIALS: tuple[Material, ...] = (
    Material("floor_tiles", "tiles", (150, 160, 170), 0.35, 0.01),
    Material("floor_noise", "noise", (120, 130, 140), 0.45, 0.008),
    Material("carpet", "noise", (90, 80, 110), 0.5, 0.005),
    Material("wall_noise", "noise", (170, 175, 185), 0.4, 0.01),
    Material("wall_bricks", "bricks", (70, 90, 150), 0.35, 0.004),
    Material("wall_blank", "blank", (200, 205, 210), 1.0, 0.02),
    Material("ceiling", "noise", (215, 215, 215), 0.15, 0.02),
    Material("pavement", "slabs", (140, 145, 150), 0.3, 0.004),
    Material("asphalt", "asphalt", (70, 72, 75), 0.5, 0.006, depth_fill=0.85),
    Material("kerb", "noise", (175, 175, 170), 0.3, 0.005),
    Material("zebra", "stripes", (200, 200, 200), 0.45, 0.01),
    Material("box_cardboard", "noise", (80, 130, 170), 0.4, 0.004),
    Material("box_dark", "noise", (40, 40, 45), 0.5, 0.004, depth_fill=0.7),
    Material("pole_metal", "noise", (110, 110, 115), 0.25, 0.003),
    Material("pole_yellow", "stripes", (30, 180, 220), 0.4, 0.004),
    Material("person_a", "noise", (60, 70, 120), 0.4, 0.004),
    Material("person_b", "noise", (130, 90, 60), 0.4, 0.004),
    Material("person_c", "noise", (50, 50, 55), 0.4, 0.004, depth_fill=0.8),
    Material("skin", "noise", (120, 150, 200), 0.15, 0.003),
    Material("board", "noise", (40, 110, 160), 0.35, 0.004),
    Material("stairs", "tiles", (120, 120, 125), 0.4, 0.006),
    Material("car_red", "car", (40, 40, 190), 1.0, 0.01),
    Material("car_blue", "car", (160, 80, 40), 1.0, 0.01),
    Material("car_white", "car", (225, 225, 225), 1.0, 0.01),
    Material("car_black", "car", (30, 30, 32), 1.0, 0.01, depth_fill=0.55),
    Material("car_silver", "car", (170, 170, 175), 1.0, 0.01),
    Material("glass", "blank", (60, 50, 45), 1.0, 0.02, depth_fill=0.3),
    Material("tyre", "noise", (25, 25, 25), 0.3, 0.003, depth_fill=0.6),
    Material("grass", "noise", (60, 140, 90), 0.6, 0.004),
    Material("sky", "blank", (235, 200, 160), 0.0, 1.0, emissive=True),
)


# ---------------------------------------------------------------------------------------------
# Primitives
# ---------------------------------------------------------------------------------------------


def _rot_z(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(eq=False)
class Primitive:
    """Base of the analytic primitives.

    Ray directions come as three planar arrays (dx, dy, dz) of any equal shape (world frame,
    camera-frame z = 1 so ``t`` is depth); hit points as three 1-D arrays.
    """

    material: str = "wall_noise"
    obj: str = ""
    tag: str = "static"
    #: False hides the primitive (far-away vehicles): the renderer skips it.
    visible: bool = True

    def aabb(self) -> tuple[np.ndarray, np.ndarray] | None:
        """World axis-aligned bounds (lo, hi), or None when unbounded (render everywhere)."""
        raise NotImplementedError

    def intersect(self, origin: np.ndarray, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray,
                  inv: tuple | None = None) -> np.ndarray:
        """Ray parameter of the first hit in front of the origin, ``inf`` for a miss (float32)."""
        raise NotImplementedError

    def surface(self, px: np.ndarray, py: np.ndarray, pz: np.ndarray):
        """At hit points: (nx, ny, nz) world normal, (u, v) surface coordinates in metres."""
        raise NotImplementedError


@dataclass(eq=False)
class Plane(Primitive):
    """Horizontal plane z = ``z_m``, facing up, optionally bounded to a rectangle (x0, x1, y0, y1)."""

    z_m: float = 0.0
    bounds_m: tuple[float, float, float, float] | None = None
    material: str = "floor_noise"
    tag: str = "floor"

    def aabb(self):
        if self.bounds_m is None:
            return None
        x0, x1, y0, y1 = self.bounds_m
        return np.array([x0, y0, self.z_m]), np.array([x1, y1, self.z_m])

    def intersect(self, origin, dx, dy, dz, inv=None):
        if inv is not None:
            t = np.float32(self.z_m - origin[2]) * inv[2]
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.float32(self.z_m - origin[2]) / dz
        t[~(t > NEAR_M)] = np.inf  # behind, parallel (nan) or seen from the wrong side
        if self.bounds_m is not None:
            x0, x1, y0, y1 = self.bounds_m
            x = origin[0] + t * dx
            y = origin[1] + t * dy
            t[(x < x0) | (x > x1) | (y < y0) | (y > y1)] = np.inf
        return t

    def surface(self, px, py, pz):
        z = np.zeros_like(px)
        return z, z, np.ones_like(px), px, py


@dataclass(eq=False)
class Box(Primitive):
    """Box with centre ``center_m`` (x, y, z of the centre), full ``size_m`` (sx, sy, sz) and
    a yaw about z (degrees, counter-clockwise seen from above)."""

    center_m: tuple[float, float, float] = (0.0, 0.0, 0.5)
    size_m: tuple[float, float, float] = (1.0, 1.0, 1.0)
    yaw_deg: float = 0.0
    material: str = "box_cardboard"
    tag: str = "obstacle"

    @staticmethod
    def from_bounds(x0, x1, y0, y1, z0, z1, **kw) -> "Box":
        return Box(center_m=((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2), size_m=(x1 - x0, y1 - y0, z1 - z0), **kw)

    @property
    def top_m(self) -> float:
        return self.center_m[2] + self.size_m[2] / 2

    @property
    def bottom_m(self) -> float:
        return self.center_m[2] - self.size_m[2] / 2

    def rotation(self) -> np.ndarray:
        return _rot_z(math.radians(self.yaw_deg))

    def single_face(self, origin) -> tuple[int, float] | None:
        """(axis, sign) of the only face visible from ``origin`` (axis-aligned boxes), else None."""
        if self.yaw_deg != 0.0:
            return None
        c = self.center_m
        o = (origin[0] - c[0], origin[1] - c[1], origin[2] - c[2])
        out = [abs(o[i]) > self.size_m[i] / 2 for i in range(3)]
        if sum(out) != 1:
            return None
        i = out.index(True)
        return i, 1.0 if o[i] > 0 else -1.0

    def corners(self) -> np.ndarray:
        h = np.asarray(self.size_m, float) / 2
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        return (signs * h) @ self.rotation().T + np.asarray(self.center_m, float)

    def aabb(self):
        c = self.corners()
        return c.min(axis=0), c.max(axis=0)

    def intersect(self, origin, dx, dy, dz, inv=None):
        """Slab test; ``inv`` = (1/dx, 1/dy, 1/dz) precomputed by the caller (axis-aligned boxes)."""
        c = self.center_m
        o = (origin[0] - c[0], origin[1] - c[1], origin[2] - c[2])
        if self.yaw_deg != 0.0:
            cs, sn = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
            o = (cs * o[0] + sn * o[1], -sn * o[0] + cs * o[1], o[2])
            lx = np.float32(cs) * dx + np.float32(sn) * dy
            ly = np.float32(-sn) * dx + np.float32(cs) * dy
            dirs = (lx, ly, dz)
            with np.errstate(divide="ignore"):
                invs = (np.float32(1.0) / lx, np.float32(1.0) / ly,
                        inv[2] if inv is not None else np.float32(1.0) / dz)
        else:
            dirs = (dx, dy, dz)
            if inv is not None:
                invs = inv
            else:
                with np.errstate(divide="ignore"):
                    invs = (np.float32(1.0) / dx, np.float32(1.0) / dy, np.float32(1.0) / dz)
        h = [s / 2 for s in self.size_m]
        outside = [abs(o[i]) > h[i] for i in range(3)]
        if sum(outside) == 1:
            # The camera is inside the slabs of two axes: only one face (of the third) can be hit.
            i = outside.index(True)
            j, k = [a for a in range(3) if a != i]
            face = h[i] if o[i] > 0 else -h[i]
            dirs_ = dirs
            with np.errstate(invalid="ignore"):
                t = np.float32(face - o[i]) * invs[i]
                qj = np.abs(np.float32(o[j]) + t * dirs_[j])
                qk = np.abs(np.float32(o[k]) + t * dirs_[k])
                miss = ~((qj <= np.float32(h[j])) & (qk <= np.float32(h[k])) & (t > NEAR_M))
            t[miss] = np.inf
            return t
        tmin = tmax = None
        with np.errstate(invalid="ignore"):
            for i in range(3):
                inv_i = invs[i]
                t1 = np.float32(-h[i] - o[i]) * inv_i
                t2 = np.float32(h[i] - o[i]) * inv_i
                lo = np.minimum(t1, t2)
                hi = np.maximum(t1, t2, out=t1)
                if tmin is None:
                    tmin, tmax = lo, hi
                else:
                    np.maximum(tmin, lo, out=tmin)
                    np.minimum(tmax, hi, out=tmax)
        miss = ~((tmax >= tmin) & (tmin > NEAR_M))  # NaN (ray in a face plane) counts as a miss
        tmin[miss] = np.inf
        return tmin

    def surface(self, px, py, pz):
        c = self.center_m
        qx = px - np.float32(c[0])
        qy = py - np.float32(c[1])
        qz = pz - np.float32(c[2])
        cs = sn = None
        if self.yaw_deg != 0.0:
            cs, sn = np.float32(math.cos(math.radians(self.yaw_deg))), np.float32(math.sin(math.radians(self.yaw_deg)))
            qx, qy = cs * qx + sn * qy, -sn * qx + cs * qy
        hx, hy, hz = (np.float32(s / 2) for s in self.size_m)
        rx, ry, rz = np.abs(qx) / hx, np.abs(qy) / hy, np.abs(qz) / hz
        on_x = (rx >= ry) & (rx >= rz)
        on_y = ~on_x & (ry >= rz)
        on_z = ~on_x & ~on_y
        one = np.float32(1.0)
        zero = np.float32(0.0)
        nx = np.where(on_x, np.where(qx > 0, one, -one), zero)
        ny = np.where(on_y, np.where(qy > 0, one, -one), zero)
        nz = np.where(on_z, np.where(qz > 0, one, -one), zero)
        if cs is not None:
            nx, ny = cs * nx - sn * ny, sn * nx + cs * ny
        # Surface coordinates: x faces -> (y, z); y faces -> (x, z); z faces -> (x, y), from the
        # box corner so a face's texture is fixed to the box (moves with it).
        u = np.where(on_x, qy + hy, qx + hx)
        v = np.where(on_z, qy + hy, qz + hz)
        return nx, ny, nz, u, v


@dataclass(eq=False)
class Quad(Primitive):
    """One-sided axis-aligned rectangle (a wall, ceiling or floor face seen from one side only):
    centre ``center_m``, extents ``size_m`` (the extent along the normal axis is ignored) and
    ``normal`` one of (+-1, 0, 0), (0, +-1, 0), (0, 0, +-1). Cheaper than a box: one face."""

    center_m: tuple[float, float, float] = (0.0, 0.0, 1.0)
    size_m: tuple[float, float, float] = (0.0, 1.0, 1.0)
    normal: tuple[float, float, float] = (1.0, 0.0, 0.0)
    material: str = "wall_noise"
    tag: str = "wall"

    @property
    def axis(self) -> int:
        return int(np.argmax(np.abs(self.normal)))

    @property
    def sign(self) -> float:
        return float(np.sign(self.normal[self.axis]))

    def aabb(self):
        c = np.asarray(self.center_m, float)
        h = np.asarray(self.size_m, float) / 2
        h[self.axis] = 0.0
        return c - h, c + h

    def facing(self, origin) -> bool:
        i = self.axis
        return (origin[i] - self.center_m[i]) * self.sign > 0

    def intersect(self, origin, dx, dy, dz, inv=None):
        i = self.axis
        dirs = (dx, dy, dz)
        if not self.facing(origin):
            return np.full(dx.shape, np.inf, np.float32)
        j, k = [a for a in range(3) if a != i]
        c = self.center_m
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_i = inv[i] if inv is not None else np.float32(1.0) / dirs[i]
            t = np.float32(c[i] - origin[i]) * inv_i
            qj = np.abs(np.float32(origin[j] - c[j]) + t * dirs[j])
            qk = np.abs(np.float32(origin[k] - c[k]) + t * dirs[k])
            miss = ~((qj <= np.float32(self.size_m[j] / 2)) & (qk <= np.float32(self.size_m[k] / 2)) & (t > NEAR_M))
        t[miss] = np.inf
        return t

    def surface(self, px, py, pz):
        i = self.axis
        q = (px, py, pz)
        ua, va = {0: (1, 2), 1: (0, 2), 2: (0, 1)}[i]
        c, h = self.center_m, self.size_m
        zero = np.zeros_like(px)
        n = [zero, zero, zero]
        n[i] = np.full_like(px, self.sign)
        return n[0], n[1], n[2], q[ua] - np.float32(c[ua] - h[ua] / 2), q[va] - np.float32(c[va] - h[va] / 2)


@dataclass(eq=False)
class Cylinder(Primitive):
    """Vertical cylinder: axis through (x, y) = ``center_m``, from ``z0_m`` to ``z1_m``, closed top."""

    center_m: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 0.05
    z0_m: float = 0.0
    z1_m: float = 2.5
    material: str = "pole_metal"
    tag: str = "obstacle"

    def aabb(self):
        x, y = self.center_m
        r = self.radius_m
        return np.array([x - r, y - r, self.z0_m]), np.array([x + r, y + r, self.z1_m])

    def intersect(self, origin, dx, dy, dz, inv=None):
        ox = np.float32(origin[0] - self.center_m[0])
        oy = np.float32(origin[1] - self.center_m[1])
        r2 = np.float32(self.radius_m**2)
        a = dx * dx + dy * dy
        b = ox * dx + oy * dy  # half of the usual b
        c = ox * ox + oy * oy - r2
        disc = b * b - a * c
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (-b - np.sqrt(np.maximum(disc, 0))) / a
        z = np.float32(origin[2]) + t * dz
        side_miss = (disc < 0) | ~(t > NEAR_M) | (z < self.z0_m) | (z > self.z1_m)
        t[side_miss] = np.inf
        if origin[2] > self.z1_m:
            with np.errstate(divide="ignore", invalid="ignore"):
                tc = np.float32(self.z1_m - origin[2]) / dz
            xc = ox + tc * dx
            yc = oy + tc * dy
            cap = (dz < 0) & (xc * xc + yc * yc <= r2) & (tc > NEAR_M)
            t = np.where(cap & (tc < t), tc, t)
        return t

    def surface(self, px, py, pz):
        qx = px - np.float32(self.center_m[0])
        qy = py - np.float32(self.center_m[1])
        top = pz >= np.float32(self.z1_m - 1e-3)
        rr = np.sqrt(qx * qx + qy * qy) + np.float32(1e-9)
        zero = np.float32(0.0)
        nx = np.where(top, zero, qx / rr)
        ny = np.where(top, zero, qy / rr)
        nz = top.astype(np.float32)
        u = np.where(top, qx, np.arctan2(qy, qx) * np.float32(self.radius_m))
        v = np.where(top, qy, pz - np.float32(self.z0_m))
        return nx, ny, nz, u, v


# ---------------------------------------------------------------------------------------------
# Hazard annotations (ground truth) and the world
# ---------------------------------------------------------------------------------------------


@dataclass
class HazardSpec:
    """Ground-truth description of one hazard.

    ``footprint_m`` is the horizontal outline as a polygon [(x, y), ...] (boxes, walls, drop
    edges as thin rectangles) or ``circle_m`` = (x, y, r) for poles and people.
    ``height_m``: top height (obstacle/wall), depth (drop_off), bottom height (overhang).
    ``obj`` links to the primitives' object id (label image) for the in-view test.
    """

    id: str
    kind: str  # obstacle | drop_off | overhang | wall
    subtype: str  # box | pole | person | wall | curb | stairs | overhang
    height_m: float
    obj: str
    footprint_m: list[tuple[float, float]] | None = None
    circle_m: tuple[float, float, float] | None = None

    def nearest_point(self, x: float, y: float) -> tuple[float, float]:
        """Nearest point of the footprint to (x, y) in the horizontal plane."""
        if self.circle_m is not None:
            cx, cy, r = self.circle_m
            dx, dy = x - cx, y - cy
            d = math.hypot(dx, dy)
            if d <= r or d == 0:
                return x, y
            return cx + dx * r / d, cy + dy * r / d
        poly = np.asarray(self.footprint_m, float)
        if _point_in_polygon(x, y, poly):
            return x, y
        best, best_d = (x, y), math.inf
        for i in range(len(poly)):
            a, b = poly[i], poly[(i + 1) % len(poly)]
            ab = b - a
            tt = float(np.clip(np.dot((x, y) - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0))
            p = a + tt * ab
            d = math.hypot(p[0] - x, p[1] - y)
            if d < best_d:
                best, best_d = (float(p[0]), float(p[1])), d
        return best


def _point_in_polygon(x: float, y: float, poly: np.ndarray) -> bool:
    inside = False
    n = len(poly)
    for i in range(n):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % n]
        if (y1 > y) != (y2 > y):
            xi = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
            if x < xi:
                inside = not inside
    return inside


def rect_footprint(x0: float, x1: float, y0: float, y1: float) -> list[tuple[float, float]]:
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


@dataclass
class Lighting:
    """Scene lighting: a directional key light (sun or the mean of ceiling lamps) plus ambient.

    ``pools_period_m`` > 0 adds indoor light pools along y (lamps every period); ``gain`` < 1
    darkens the whole scene (dusk, a dim corridor) and the camera raises its gain, so noise grows.
    """

    direction: tuple[float, float, float] = (0.3, -0.4, 0.87)  # towards the light, world frame
    ambient: float = 0.55
    diffuse: float = 0.45
    pools_period_m: float = 0.0
    pools_depth: float = 0.3
    gain: float = 1.0
    sky: bool = False


#: Textures shared between worlds of the same seed (building one costs ~50 ms); FIFO bounded.
_TEXTURE_CACHE: dict[tuple, list[np.ndarray]] = {}
_TEXTURE_CACHE_MAX = 96


class World:
    """A list of primitives, materials (with textures built from ``seed``), lighting, hazards."""

    def __init__(self, seed: int = 0, materials: Iterable[Material] = DEFAULT_MATERIALS,
                 lighting: Lighting | None = None):
        self.seed = int(seed)
        self.prims: list[Primitive] = []
        self.hazards: list[HazardSpec] = []
        self.lighting = lighting or Lighting()
        self.materials: dict[str, Material] = {}
        self.material_index: dict[str, int] = {}
        self._textures: dict[str, list[np.ndarray]] = {}
        self._stacks: dict[str, np.ndarray] = {}
        for m in materials:
            self.add_material(m)
        rng = np.random.default_rng([self.seed, 7919])
        #: Large-scale brightness modulation (dirt, wear, shading) with a 64 m period so the fine
        #: 5 m texture tiles never repeat exactly.
        self.macro = (1.0 + 0.18 * _fft_noise(rng, 256, 1.4, low_cut=1.0)).astype(np.float32)
        self.macro_texel_m = 0.25

    def add_material(self, m: Material) -> None:
        self.material_index.setdefault(m.name, len(self.material_index))
        self.materials[m.name] = m

    def texture(self, name: str) -> list[np.ndarray]:
        pyr = self._textures.get(name)
        if pyr is None:
            m = self.materials[name]
            idx = self.material_index[name]
            key = (m.kind, m.contrast, self.seed, idx)
            pyr = _TEXTURE_CACHE.get(key)
            if pyr is None:
                rng = np.random.default_rng([self.seed, idx, 104729])
                tex = 1.0 + m.contrast * make_texture(m.kind, rng)
                pyr = mip_pyramid(np.clip(tex, 0.05, 3.0))
                if len(_TEXTURE_CACHE) >= _TEXTURE_CACHE_MAX:
                    _TEXTURE_CACHE.pop(next(iter(_TEXTURE_CACHE)))
                _TEXTURE_CACHE[key] = pyr
            self._textures[name] = pyr
        return pyr

    def texture_stack(self, name: str) -> np.ndarray:
        """The mip pyramid of a material as one flat float32 array (level, v, u) for single gathers."""
        st = self._stacks.get(name)
        if st is None:
            st = np.ascontiguousarray(np.stack(self.texture(name))).ravel()
            self._stacks[name] = st
        return st

    def add(self, *prims: Primitive) -> Primitive:
        for p in prims:
            if p.material not in self.materials:
                raise ValueError(f"primitive material: expected one of {sorted(self.materials)}, got {p.material!r}")
            self.prims.append(p)
        return prims[-1] if prims else None

    def add_hazard(self, h: HazardSpec) -> HazardSpec:
        self.hazards.append(h)
        return h

    def objects(self) -> dict[str, list[int]]:
        """Object id -> indices of its primitives (label values are index + 1)."""
        out: dict[str, list[int]] = {}
        for i, p in enumerate(self.prims):
            out.setdefault(p.obj or f"prim{i}", []).append(i)
        return out


# ---------------------------------------------------------------------------------------------
# Builders used by scenarios and by other services' tests
# ---------------------------------------------------------------------------------------------


def add_corridor(world: World, length_m: float, width_m: float = 2.0, height_m: float = 2.8,
                 wall_material: str | list[str] = "wall_noise", floor_material: str = "floor_tiles",
                 segment_m: float = 4.0, y0_m: float = -2.0, x_center_m: float = 0.0,
                 ceiling: bool = True, rng: np.random.Generator | None = None,
                 blank_frac: float = 0.0) -> None:
    """Straight corridor along +y from ``y0_m`` to ``y0_m + length_m``, floor z = 0, walls and
    ceiling as inward-facing quads.

    Walls are laid in ``segment_m`` pieces whose material is drawn from ``wall_material`` (a
    list) or blank with probability ``blank_frac``; neighbouring pieces of the same material are
    merged (the renderer's cost grows with the number of primitives in view).
    """
    world.add(Plane(z_m=0.0, material=floor_material, obj="floor", tag="floor"))
    half = width_m / 2
    n = max(1, int(math.ceil(length_m / segment_m)))
    mats = [wall_material] if isinstance(wall_material, str) else list(wall_material)
    for side, x, nx in (("L", x_center_m - half, 1.0), ("R", x_center_m + half, -1.0)):
        pieces: list[list] = []
        for i in range(n):
            ya = y0_m + i * segment_m
            yb = min(y0_m + length_m, ya + segment_m)
            if rng is not None and rng.random() < blank_frac:
                m = "wall_blank"
            else:
                m = mats[int(rng.integers(len(mats)))] if rng is not None else mats[i % len(mats)]
            if pieces and pieces[-1][2] == m:
                pieces[-1][1] = yb
            else:
                pieces.append([ya, yb, m])
        for ya, yb, m in pieces:
            world.add(Quad(center_m=(x, (ya + yb) / 2, height_m / 2), size_m=(0.0, yb - ya, height_m),
                           normal=(nx, 0.0, 0.0), material=m, obj=f"wall{side}", tag="wall"))
    if ceiling:
        world.add(Quad(center_m=(x_center_m, y0_m + length_m / 2, height_m), size_m=(width_m, length_m, 0.0),
                       normal=(0.0, 0.0, -1.0), material="ceiling", obj="ceiling", tag="ceiling"))
    end_mat = wall_material if isinstance(wall_material, str) else mats[0]
    for y, ny in ((y0_m, 1.0), (y0_m + length_m, -1.0)):
        world.add(Quad(center_m=(x_center_m, y, height_m / 2), size_m=(width_m, 0.0, height_m), normal=(0.0, ny, 0.0),
                       material=end_mat, obj="wallEnd", tag="wall"))
