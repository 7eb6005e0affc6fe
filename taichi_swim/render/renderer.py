"""Offscreen CPU ray-caster for the pool scene (no display, no OpenGL).

World frame: metres, z up. The pool floor is z=0 over x, y in [-4, 4]; four walls rise to z=2.4 (a wall
is drawn only from inside the pool, so a camera outside looks through the near wall); a deck at z=2.4
surrounds the pool. The water surface is z = water_level + eta(x, y) inside the pool.

Two Taichi kernels, one thread per pixel each: ``_water_kernel`` casts the camera ray, finds where it
meets the water surface (marching the bilinear height field) and writes a per-pixel record of the ray to
trace on (refracted or straight) and how to blend it; ``_shade_kernel`` traces that ray against boxes,
bar, floor, walls and deck, shades the hit (Lambert, one sun, hard box/bar shadows) and composes the
8-bit colour. (Splitting keeps the first compile near 7 s; one fused kernel took about 19 s.)

All kernel inputs are typed ``ti.f32`` ndarray arguments: scene buffers are float32 numpy arrays that
the kernels read in place, the per-pixel records a ``ti.ndarray`` allocated once per resolution. Every
value is cast to the runtime's default float on read, so the kernels compile without precision warnings
under ``float32`` and ``float64`` alike, and one compiled kernel serves every resolution and ``Renderer``.
"""

import math
from dataclasses import dataclass

import numpy as np
import taichi as ti
from PIL import Image, ImageDraw, ImageFont

from .. import runtime

POOL_HALF = 4.0            # m, pool spans [-POOL_HALF, POOL_HALF] in x and y
WALL_TOP = 2.4             # m, wall and deck height
BAR_RADIUS = 0.02          # m, high bar: cylinder along y at x = 0 spanning the pool width
TILE = 0.5                 # m, floor checker tile size
LIGHT_DIR = (0.35, 0.25, 1.0)  # direction towards the sun (normalised on use)
ORBIT_PERIOD = 12.0        # s per revolution of Camera.follow(mode="orbit")
CAMERA_ELEVATION = math.radians(15.0)  # follow cameras look down at the target by this angle

DEFAULT_PALETTE = np.array([
    [0.90, 0.45, 0.20], [0.95, 0.80, 0.25], [0.30, 0.70, 0.35], [0.85, 0.30, 0.45],
    [0.55, 0.40, 0.85], [0.95, 0.60, 0.55], [0.35, 0.75, 0.80], [0.80, 0.80, 0.80],
], dtype=np.float32)

# Layout of the per-frame parameter vector (float32).
_P_EYE, _P_FWD, _P_RIGHT, _P_UP = 0, 3, 6, 9
_P_TAN, _P_ASPECT = 12, 13
_P_HAS_WATER, _P_LEVEL, _P_ZLO, _P_ZHI, _P_NX, _P_NY = 14, 15, 16, 17, 18, 19
_P_NBOX, _P_HAS_BAR, _P_BAR_Z = 20, 21, 22
_P_LIGHT = 23
_P_BOUND_LO, _P_BOUND_HI = 26, 29  # world AABB around all boxes (broad phase)
_P_SU, _P_SV = 32, 33              # height-field cells per metre along x and y
_N_PARAMS = 34
_BOX_STRIDE = 18           # per box: center(3), box axes in world (3 x 3), half extents(3), colour(3)


@dataclass
class Scene:
    """One frame of the pool scene.

    centers (B,3) m, rotations (B,3,3) with columns = box axes in world, half_extents (B,3) m,
    colors (B,3) in [0,1] or None for ``DEFAULT_PALETTE``; eta (nx,ny) m surface displacement at the cell
    centres of a regular grid over [-4,4]^2 (index [i,j] = x_i, y_j; bilinear, clamped at the border) or
    None for flat water; water_level m (None = no water); bar_height m of the high bar, a cylinder of
    radius 0.02 m along y through x = 0 from wall to wall (None = no bar).
    """

    centers: np.ndarray
    rotations: np.ndarray
    half_extents: np.ndarray
    colors: np.ndarray | None = None
    eta: np.ndarray | None = None
    water_level: float | None = 2.0
    bar_height: float | None = None

    def __post_init__(self):
        self.centers = np.asarray(self.centers, dtype=np.float64).reshape(-1, 3)
        n = len(self.centers)
        self.rotations = np.asarray(self.rotations, dtype=np.float64)
        self.half_extents = np.asarray(self.half_extents, dtype=np.float64)
        if self.rotations.shape != (n, 3, 3):
            raise ValueError(f"rotations must have shape ({n}, 3, 3), got {self.rotations.shape}")
        if self.half_extents.shape != (n, 3) or np.any(self.half_extents <= 0):
            raise ValueError(f"half_extents must be positive with shape ({n}, 3), got {self.half_extents.shape}")
        if self.colors is not None:
            self.colors = np.asarray(self.colors, dtype=np.float64)
            if self.colors.shape != (n, 3):
                raise ValueError(f"colors must have shape ({n}, 3), got {self.colors.shape}")
        if self.eta is not None:
            self.eta = np.asarray(self.eta, dtype=np.float64)
            if self.eta.ndim != 2 or min(self.eta.shape) < 2:
                raise ValueError(f"eta must have shape (nx, ny) with nx, ny >= 2, got {self.eta.shape}")
            if not np.all(np.isfinite(self.eta)):
                raise ValueError("eta contains non-finite values")

    def box_colors(self) -> np.ndarray:
        """(B,3) colours in [0,1]: ``colors`` or the default palette."""
        if self.colors is not None:
            return np.clip(self.colors, 0.0, 1.0)
        return DEFAULT_PALETTE[np.arange(len(self.centers)) % len(DEFAULT_PALETTE)].astype(np.float64)


@dataclass
class Camera:
    """Pinhole camera at ``eye`` looking at ``target`` (world m), ``up`` giving the image's up direction."""

    eye: tuple = (0.0, -6.0, 3.0)
    target: tuple = (0.0, 0.0, 1.5)
    up: tuple = (0.0, 0.0, 1.0)

    @staticmethod
    def follow(target_point, mode: str = "side", distance: float = 3.5, t: float = 0.0) -> "Camera":
        """Camera ``distance`` m from ``target_point`` looking at it from 15 deg above the horizontal.

        mode "side": looking along +y; "front": looking along -x; "orbit": the viewing direction turns
        about z by 2 pi t / ORBIT_PERIOD (t in s; at t=0 it equals "side").
        """
        target = np.asarray(target_point, dtype=np.float64).reshape(3)
        if distance <= 0:
            raise ValueError(f"distance must be positive, got {distance}")
        if mode == "side":
            azimuth = 0.0
        elif mode == "front":
            azimuth = -0.5 * math.pi
        elif mode == "orbit":
            azimuth = 2.0 * math.pi * t / ORBIT_PERIOD
        else:
            raise ValueError(f"mode must be 'side', 'front' or 'orbit', got {mode!r}")
        horizontal = np.array([math.sin(azimuth), math.cos(azimuth), 0.0])  # side: +y, front: -x
        offset = -math.cos(CAMERA_ELEVATION) * horizontal + np.array([0.0, 0.0, math.sin(CAMERA_ELEVATION)])
        return Camera(tuple(target + distance * offset), tuple(target))

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit (forward, right, up) vectors in world frame."""
        eye, target = np.asarray(self.eye, float), np.asarray(self.target, float)
        forward = target - eye
        norm = np.linalg.norm(forward)
        if norm < 1e-9:
            raise ValueError("camera eye and target coincide")
        forward /= norm
        up = np.asarray(self.up, float)
        right = np.cross(forward, up)
        if np.linalg.norm(right) < 1e-6:  # looking along up: pick any perpendicular
            right = np.cross(forward, [0.0, 1.0, 0.0] if abs(forward[1]) < 0.9 else [1.0, 0.0, 0.0])
        right /= np.linalg.norm(right)
        return forward, right, np.cross(right, forward)


# ----------------------------------------------------------------------------------------- Taichi kernel
# Taichi 1.7 can read stale components of a local vector that is re-assigned inside a branch or a loop
# after one of its components was read (taichi-dev/taichi#8744), so below every local vector is assigned
# exactly once and state carried through branches and loops is kept in scalars.

_INF = 1e30
_EPS = 1e-4
_SIGMA_UNIT = 0.016               # 1/m; water attenuation per RGB channel is (20, 5, 3) times this
_WATER_RGB = (0.02, 0.20, 0.30)  # colour of deep water (in-scatter)
_IOR = 1.333                      # refractive index of water


@ti.func
def _rd(a: ti.template(), i):
    return ti.cast(a[i], float)


@ti.func
def _rd3(a: ti.template(), i):
    return ti.Vector([_rd(a, i), _rd(a, i + 1), _rd(a, i + 2)])


@ti.func
def _box3(boxes: ti.template(), b, k):
    return ti.Vector([ti.cast(boxes[b, k], float), ti.cast(boxes[b, k + 1], float),
                      ti.cast(boxes[b, k + 2], float)])


@ti.func
def _vec3(x, y, z):
    return ti.Vector([ti.cast(x, float), ti.cast(y, float), ti.cast(z, float)])


@ti.func
def _water_rgb():
    return _vec3(_WATER_RGB[0], _WATER_RGB[1], _WATER_RGB[2])


@ti.func
def _safe(x):
    """Non-zero divisor with the sign of x."""
    r = x
    if ti.abs(x) < 1e-12:
        r = 1e-12 if x >= 0.0 else -1e-12
    return r


@ti.func
def _box_slab(ax, oc, d, h):
    """Entry/exit ray parameters of one box slab and the sign of the entry normal along ``ax``."""
    ol = ax.dot(oc)
    dl = _safe(ax.dot(d))
    t1 = (-h - ol) / dl
    t2 = (h - ol) / dl
    return ti.min(t1, t2), ti.max(t1, t2), -1.0 if dl > 0.0 else 1.0


@ti.func
def _hit_boxes(o, d, t_max, params: ti.template(), boxes: ti.template()):
    """Nearest box hit before t_max: (t or t_max, outward unit normal, box index or -1)."""
    best = t_max
    idx = -1
    nx_, ny_, nz_ = 0.0, 0.0, 1.0
    nbox = ti.cast(params[_P_NBOX], ti.i32)
    t_in, t_out = _slab(o, d, _rd3(params, _P_BOUND_LO), _rd3(params, _P_BOUND_HI))
    if t_in > t_out or t_out < 0.0 or t_in > t_max:
        nbox = 0
    for b in range(nbox):
        oc = o - _box3(boxes, b, 0)
        h = _box3(boxes, b, 12)
        bq = oc.dot(d)
        disc = bq * bq - (oc.dot(oc) - h.dot(h))  # bounding-sphere reject
        if disc >= 0.0 and -bq + ti.sqrt(disc) > _EPS:
            tn, tf, cx, cy, cz = -_INF, _INF, 0.0, 0.0, 0.0
            for k in ti.static(range(3)):
                ax = _box3(boxes, b, 3 + 3 * k)
                lo, hi, s = _box_slab(ax, oc, d, h[k])
                if lo > tn:
                    tn, cx, cy, cz = lo, s * ax[0], s * ax[1], s * ax[2]
                tf = ti.min(tf, hi)
            if tn <= tf and tn > _EPS and tn < best:
                best, idx, nx_, ny_, nz_ = tn, b, cx, cy, cz
    return best, _vec3(nx_, ny_, nz_), idx


@ti.func
def _hit_bar(o, d, bar_z):
    """Ray parameter of the bar (cylinder along y through x=0, z=bar_z, |y| <= 4) or _INF."""
    t = _INF
    ox = o.x
    oz = o.z - bar_z
    a = d.x * d.x + d.z * d.z
    if a > 1e-12:
        bq = ox * d.x + oz * d.z
        disc = bq * bq - a * (ox * ox + oz * oz - BAR_RADIUS * BAR_RADIUS)
        if disc >= 0.0:
            t0 = (-bq - ti.sqrt(disc)) / a
            if t0 > _EPS and ti.abs(o.y + t0 * d.y) <= POOL_HALF:
                t = t0
    return t


@ti.func
def _hit_opaque(o, d, t_max, params: ti.template(), boxes: ti.template()):
    """Nearest opaque hit before t_max: (t or t_max, unit normal facing the ray, albedo)."""
    tb, nb, idx = _hit_boxes(o, d, t_max, params, boxes)
    best = tb
    kind = 0  # 0 none, 1 box, 2 floor, 3 wall, 4 deck, 5 bar
    nx_, ny_, nz_ = nb[0], nb[1], nb[2]
    if idx >= 0:
        kind = 1
    if d.z < -1e-9:
        t = -o.z / d.z
        if _EPS < t < best and ti.abs(o.x + t * d.x) <= POOL_HALF and ti.abs(o.y + t * d.y) <= POOL_HALF:
            best, kind, nx_, ny_, nz_ = t, 2, 0.0, 0.0, 1.0
        t = (WALL_TOP - o.z) / d.z
        if _EPS < t < best and ti.max(ti.abs(o.x + t * d.x), ti.abs(o.y + t * d.y)) > POOL_HALF:
            best, kind, nx_, ny_, nz_ = t, 4, 0.0, 0.0, 1.0
    for k in ti.static(range(2)):  # walls x = +-4 (k=0) and y = +-4 (k=1), seen from inside only
        dk = d[k]
        if ti.abs(dk) > 1e-9:
            side = 1.0 if dk > 0.0 else -1.0
            t = (side * POOL_HALF - o[k]) / dk
            z = o.z + t * d.z
            if _EPS < t < best and 0.0 <= z <= WALL_TOP and ti.abs(o[1 - k] + t * d[1 - k]) <= POOL_HALF:
                best, kind, nz_ = t, 3, 0.0
                nx_ = -side if ti.static(k == 0) else 0.0
                ny_ = -side if ti.static(k == 1) else 0.0
    if params[_P_HAS_BAR] > 0.5:
        bar_z = _rd(params, _P_BAR_Z)
        t = _hit_bar(o, d, bar_z)
        if t < best:
            best, kind = t, 5
            nx_, ny_, nz_ = (o.x + t * d.x) / BAR_RADIUS, 0.0, (o.z + t * d.z - bar_z) / BAR_RADIUS
    px, py, pz = o.x + best * d.x, o.y + best * d.y, o.z + best * d.z
    ar, ag, ab = 0.0, 0.0, 0.0
    if kind == 1:
        c = _box3(boxes, idx, 15)
        ar, ag, ab = c[0], c[1], c[2]
    elif kind == 2:
        dark = (ti.floor(px / TILE) + ti.floor(py / TILE)) % 2.0
        ar, ag, ab = 0.78 - 0.26 * dark, 0.88 - 0.14 * dark, 0.92 - 0.08 * dark
    elif kind == 3:
        band = 1.0 if pz > WALL_TOP - 0.15 else 0.0  # dark coping along the top of the walls
        ar, ag, ab = 0.72 - 0.47 * band, 0.86 - 0.41 * band, 0.93 - 0.23 * band
    elif kind == 4:
        ar, ag, ab = 0.72, 0.70, 0.66
    elif kind == 5:
        ar, ag, ab = 0.75, 0.75, 0.78
    flip = -1.0 if nx_ * d.x + ny_ * d.y + nz_ * d.z > 0.0 else 1.0
    return best, _vec3(flip * nx_, flip * ny_, flip * nz_), _vec3(ar, ag, ab)


@ti.func
def _sky(d, light):
    up = ti.min(ti.max(d.z, 0.0), 1.0)
    glow = ti.max(d.dot(light) - 0.99, 0.0) * 100.0  # sun disc, about 8 deg wide
    return (1.0 - up) * _vec3(0.86, 0.90, 0.95) + up * _vec3(0.35, 0.55, 0.88) + _vec3(1.0, 0.95, 0.8) * glow * glow


@ti.func
def _transmittance(dist):
    """RGB fraction of light left after ``dist`` m of water (one exp: the channel rates are multiples)."""
    e = ti.exp(-_SIGMA_UNIT * dist)
    e3 = e * e * e
    e5 = e3 * e * e
    e10 = e5 * e5
    return _vec3(e10 * e10, e5, e3)


@ti.func
def _attenuate(c, dist):
    """Colour ``c`` seen through ``dist`` m of water."""
    trans = _transmittance(dist)
    return c * trans + _water_rgb() * (1.0 - trans)


@ti.func
def _shade(p, n, albedo, params: ti.template(), boxes: ti.template()):
    """Lambert with a hard shadow from the boxes and the bar; sunlight dimmed below the still water level."""
    light = _rd3(params, _P_LIGHT)
    lam = ti.max(n.dot(light), 0.0)
    if lam > 0.0:
        q = p + n * 1e-3
        ts, ns, ids = _hit_boxes(q, light, _INF, params, boxes)
        if ids >= 0:
            lam = 0.0
        elif params[_P_HAS_BAR] > 0.5 and _hit_bar(q, light, _rd(params, _P_BAR_Z)) < _INF:
            lam = 0.0
    dr, dg, db = lam, lam, lam
    in_pool = ti.max(ti.abs(p.x), ti.abs(p.y)) <= POOL_HALF
    if lam > 0.0 and params[_P_HAS_WATER] > 0.5 and p.z < params[_P_LEVEL] and in_pool:
        dim = _transmittance(0.5 * (_rd(params, _P_LEVEL) - p.z) / light.z) * lam
        dr, dg, db = dim[0], dim[1], dim[2]
    return albedo * (0.375 + 0.075 * n.z + 0.6 * _vec3(dr, dg, db))


@ti.func
def _bilinear(x, y, params: ti.template(), eta: ti.template()):
    """Surface displacement eta (m) at (x, y) and its gradient, bilinear over cell centres, clamped."""
    su = _rd(params, _P_SU)
    sv = _rd(params, _P_SV)
    u = ti.min(ti.max((x + POOL_HALF) * su - 0.5, 0.0), _rd(params, _P_NX) - 1.0)
    v = ti.min(ti.max((y + POOL_HALF) * sv - 0.5, 0.0), _rd(params, _P_NY) - 1.0)
    i = ti.min(ti.cast(u, ti.i32), eta.shape[0] - 2)  # u >= 0: truncation is floor
    j = ti.min(ti.cast(v, ti.i32), eta.shape[1] - 2)
    fu = u - i
    fv = v - j
    e00 = ti.cast(eta[i, j], float)
    e10 = ti.cast(eta[i + 1, j], float)
    e01 = ti.cast(eta[i, j + 1], float)
    e11 = ti.cast(eta[i + 1, j + 1], float)
    value = (1.0 - fv) * ((1.0 - fu) * e00 + fu * e10) + fv * ((1.0 - fu) * e01 + fu * e11)
    gx = ((1.0 - fv) * (e10 - e00) + fv * (e11 - e01)) * su
    gy = ((1.0 - fu) * (e01 - e00) + fu * (e11 - e10)) * sv
    return value, gx, gy


@ti.func
def _gap(o, d, t, params: ti.template(), eta: ti.template()):
    """Height (m) of the ray point o + t d above the water surface (negative below)."""
    e, gx, gy = _bilinear(o.x + t * d.x, o.y + t * d.y, params, eta)
    return o.z + t * d.z - _rd(params, _P_LEVEL) - e


@ti.func
def _slab(o, d, lo, hi):
    """Ray parameter interval inside the axis-aligned box [lo, hi] (empty if t0 > t1)."""
    t0 = -_INF
    t1 = _INF
    for k in ti.static(range(3)):
        dk = _safe(d[k])
        a = (lo[k] - o[k]) / dk
        b = (hi[k] - o[k]) / dk
        t0 = ti.max(t0, ti.min(a, b))
        t1 = ti.min(t1, ti.max(a, b))
    return t0, t1


@ti.func
def _find_crossing(o, d, t0, t1, f0, params: ti.template(), eta: ti.template()):
    """First t in [t0, t1] where the ray crosses the water surface, or -1, and the surface gradient there.

    f0 is _gap at t0. Flat water: the plane. Waves: march in steps of one grid cell, then one regula-falsi
    refinement, whose sample gives the gradient.
    """
    t_hit, gx, gy = -1.0, 0.0, 0.0
    if params[_P_ZHI] <= params[_P_ZLO]:
        t = (_rd(params, _P_LEVEL) - o.z) / _safe(d.z)
        if t0 <= t <= t1:
            t_hit = t
    else:
        step = 2.0 * POOL_HALF / ti.max(_rd(params, _P_NX), _rd(params, _P_NY))
        n = ti.min(ti.max(ti.cast(ti.ceil((t1 - t0) / step), ti.i32), 1), 256)
        dt = (t1 - t0) / n
        fa = f0
        k = 0
        while k < n and t_hit < 0.0:
            a = t0 + k * dt
            b = a + dt
            fb = _gap(o, d, b, params, eta)
            if (fb < 0.0) != (fa < 0.0):
                m = a - fa * (b - a) / (fb - fa)
                e, gx_m, gy_m = _bilinear(o.x + m * d.x, o.y + m * d.y, params, eta)
                fm = o.z + m * d.z - _rd(params, _P_LEVEL) - e
                if (fm < 0.0) == (fa < 0.0):
                    a, fa = m, fm
                else:
                    b, fb = m, fm
                t_hit, gx, gy = a - fa * (b - a) / (fb - fa), gx_m, gy_m
            fa = fb
            k += 1
    return t_hit, gx, gy


@ti.func
def _schlick(cosi):
    x = 1.0 - cosi
    x2 = x * x
    return 0.02 + 0.98 * x2 * x2 * x


# Per-pixel record passed from the water kernel to the shading kernel (float32, _RAY_STRIDE values).
# The pixel colour is (1 - fres) * attenuate(colour c at the first solid hit t < t_max along origin + t dir,
# dist) + refl, with dist = min(t, dist_cap) - dist_off if dist_cap >= 0 else dist_off; t_max < 0: no trace.
_R_ORIGIN, _R_DIR, _R_TMAX, _R_FRES, _R_REFL, _R_CAP, _R_OFF = 0, 3, 6, 7, 8, 11, 12
_RAY_STRIDE = 13


@ti.func
def _store3(rays: ti.template(), i, j, k, v):
    for c in ti.static(range(3)):
        rays[i, j, k + c] = ti.cast(v[c], ti.f32)


@ti.func
def _water_ray(rays: ti.template(), i, j, o, d, params: ti.template(), boxes: ti.template(),
               eta: ti.template()):
    """Fill the record of pixel (i, j) for the camera ray o + t d.

    The first water-surface crossing is found first; unless a box or the bar comes before it, the ray to
    trace continues refracted, mixed (fresnel) with the sky reflection from above or the water colour from
    below; a ray that stays in the water is attenuated over its path in it.
    """
    t_w, ta, tb, gx, gy = -1.0, 0.0, 0.0, 0.0, 0.0
    under = False
    if params[_P_HAS_WATER] > 0.5:
        z_hi = _rd(params, _P_ZHI) + 1e-3
        ta, tb = _slab(o, d, _vec3(-POOL_HALF, -POOL_HALF, -1e-3), _vec3(POOL_HALF, POOL_HALF, z_hi))
        ta = ti.max(ta, 0.0)
        if ta < tb:
            f_ta = _gap(o, d, ta, params, eta)
            under = f_ta < 0.0
            sa, sb = ta, tb  # clip to the band of heights the surface can take
            if ti.abs(d.z) > 1e-9:
                t_lo = (_rd(params, _P_ZLO) - 1e-3 - o.z) / d.z
                t_hi = (z_hi - o.z) / d.z
                sa = ti.max(sa, ti.min(t_lo, t_hi))
                sb = ti.min(sb, ti.max(t_lo, t_hi))
            if sa < sb:
                f_sa = f_ta
                if sa > ta:
                    f_sa = _gap(o, d, sa, params, eta)
                t_w, gx, gy = _find_crossing(o, d, sa, sb, f_sa, params, eta)
    ox, oy, oz, dx, dy, dz = o[0], o[1], o[2], d[0], d[1], d[2]
    t_max, fres, mr, mg, mb = _INF, 0.0, 0.0, 0.0, 0.0
    dist_cap, dist_off = 0.0, 0.0
    if under:  # stays under water up to the solid (or out through a cut-away wall)
        dist_cap, dist_off = tb, ta
    if t_w >= 0.0:
        t_box, n_box, i_box = _hit_boxes(o, d, t_w, params, boxes)
        if i_box >= 0 or (params[_P_HAS_BAR] > 0.5 and _hit_bar(o, d, _rd(params, _P_BAR_Z)) < t_w):
            t_max = t_w  # a box or the bar hides the water surface
        else:
            pw = o + t_w * d
            nw = _vec3(-gx, -gy, 1.0).normalized()
            cosi = ti.min(ti.abs(d.dot(nw)), 1.0)
            ox, oy, oz = pw[0], pw[1], pw[2]
            if not under:  # from above: sky reflection + refracted view into the water
                r = d + 2.0 * cosi * nw
                refl = _sky(_vec3(r[0], r[1], ti.abs(r[2])), _rd3(params, _P_LIGHT))
                ratio = 1.0 / _IOR
                tdir = ratio * d + (ratio * cosi - ti.sqrt(1.0 - ratio * ratio * (1.0 - cosi * cosi))) * nw
                dx, dy, dz = tdir[0], tdir[1], tdir[2]
                fres, mr, mg, mb = _schlick(cosi), refl[0], refl[1], refl[2]
                dist_cap, dist_off = 100.0, 0.0
            else:  # from below: refracted view of the air, total internal reflection outside the cone
                k = 1.0 - _IOR * _IOR * (1.0 - cosi * cosi)
                fres, mr, mg, mb = 1.0, _WATER_RGB[0], _WATER_RGB[1], _WATER_RGB[2]
                t_max = -1.0
                if k > 0.0:
                    tdir = (_IOR * d - (_IOR * cosi - ti.sqrt(k)) * nw).normalized()
                    dx, dy, dz = tdir[0], tdir[1], tdir[2]
                    fres, t_max = _schlick(ti.sqrt(k)), _INF
                    dist_cap, dist_off = -1.0, t_w - ta
    _store3(rays, i, j, _R_ORIGIN, _vec3(ox, oy, oz))
    _store3(rays, i, j, _R_DIR, _vec3(dx, dy, dz))
    _store3(rays, i, j, _R_REFL, fres * _vec3(mr, mg, mb))
    rays[i, j, _R_TMAX] = ti.cast(t_max, ti.f32)
    rays[i, j, _R_FRES] = ti.cast(fres, ti.f32)
    rays[i, j, _R_CAP] = ti.cast(dist_cap, ti.f32)
    rays[i, j, _R_OFF] = ti.cast(dist_off, ti.f32)


@ti.kernel
def _water_kernel(rays: ti.types.ndarray(dtype=ti.f32, ndim=3), params: ti.types.ndarray(dtype=ti.f32, ndim=1),
                  boxes: ti.types.ndarray(dtype=ti.f32, ndim=2), eta: ti.types.ndarray(dtype=ti.f32, ndim=2)):
    """Camera rays of all pixels, resolved through the water surface into trace records."""
    h = rays.shape[0]
    w = rays.shape[1]
    eye = _rd3(params, _P_EYE)
    fwd = _rd3(params, _P_FWD)
    right = _rd3(params, _P_RIGHT)
    up = _rd3(params, _P_UP)
    tan_y = _rd(params, _P_TAN)
    tan_x = tan_y * _rd(params, _P_ASPECT)
    for i, j in ti.ndrange(h, w):
        sx = (2.0 * (j + 0.5) / w - 1.0) * tan_x
        sy = (1.0 - 2.0 * (i + 0.5) / h) * tan_y
        _water_ray(rays, i, j, eye, (fwd + sx * right + sy * up).normalized(), params, boxes, eta)


@ti.kernel
def _shade_kernel(img: ti.types.ndarray(dtype=ti.u8, ndim=3), rays: ti.types.ndarray(dtype=ti.f32, ndim=3),
                  params: ti.types.ndarray(dtype=ti.f32, ndim=1), boxes: ti.types.ndarray(dtype=ti.f32, ndim=2)):
    """Trace each record to the first solid, shade it and compose the final 8-bit colour."""
    for i, j in ti.ndrange(img.shape[0], img.shape[1]):
        o = _vec3(rays[i, j, 0], rays[i, j, 1], rays[i, j, 2])
        d = _vec3(rays[i, j, 3], rays[i, j, 4], rays[i, j, 5])
        t_max = ti.cast(rays[i, j, _R_TMAX], float)
        t_max = _INF if t_max >= 1e29 else t_max
        cr, cg, cb, t_o = 0.0, 0.0, 0.0, 0.0
        if t_max >= 0.0:
            t_hit, n, albedo = _hit_opaque(o, d, t_max, params, boxes)
            t_o = t_hit
            c = _sky(d, _rd3(params, _P_LIGHT))
            cr, cg, cb = c[0], c[1], c[2]
            if t_hit < t_max:
                cs = _shade(o + t_hit * d, n, albedo, params, boxes)
                cr, cg, cb = cs[0], cs[1], cs[2]
        cap = ti.cast(rays[i, j, _R_CAP], float)
        dist = ti.cast(rays[i, j, _R_OFF], float)
        if cap >= 0.0:
            dist = ti.min(t_o, cap) - dist
        refl = _vec3(rays[i, j, _R_REFL], rays[i, j, _R_REFL + 1], rays[i, j, _R_REFL + 2])
        col = (1.0 - ti.cast(rays[i, j, _R_FRES], float)) * _attenuate(_vec3(cr, cg, cb), ti.max(dist, 0.0)) + refl
        for c in ti.static(range(3)):
            img[i, j, c] = ti.cast(ti.min(ti.max(col[c], 0.0), 1.0) * 255.0 + 0.5, ti.u8)


class Renderer:
    """Ray-casting renderer: ``render(scene, camera)`` -> (height, width, 3) uint8 RGB image.

    fov_deg: vertical field of view in degrees. Taichi is initialised lazily on the first render. The scene
    is staged in float32 numpy buffers (allocated once per box capacity and height-field shape, reused)
    that the kernels read in place, as they write the image: no per-frame Taichi copy kernels. The
    per-pixel records between the two kernels live in a Taichi ndarray allocated once per resolution.
    """

    def __init__(self, width: int = 320, height: int = 240, fov_deg: float = 60.0):
        if int(width) < 1 or int(height) < 1:
            raise ValueError(f"width and height must be positive, got {width}x{height}")
        if not 0.0 < fov_deg < 180.0:
            raise ValueError(f"fov_deg must be in (0, 180), got {fov_deg}")
        self.width, self.height, self.fov_deg = int(width), int(height), float(fov_deg)
        self._params = np.zeros(_N_PARAMS, np.float32)
        self._boxes = np.zeros((16, _BOX_STRIDE), np.float32)
        self._eta = np.zeros((2, 2), np.float32)
        self._rays = None
        self._generation = -1

    def _stage(self, scene: Scene) -> None:
        """Copy ``scene`` into the float32 buffers, growing them when needed."""
        n = len(scene.centers)
        if len(self._boxes) < n:
            self._boxes = np.zeros((1 << (n - 1).bit_length(), _BOX_STRIDE), np.float32)
        boxes = self._boxes
        boxes[:n, 0:3] = scene.centers
        boxes[:n, 3:12] = np.transpose(scene.rotations, (0, 2, 1)).reshape(n, 9)  # rows = box axes
        boxes[:n, 12:15] = scene.half_extents
        boxes[:n, 15:18] = scene.box_colors()
        if scene.eta is None:
            self._eta[...] = 0.0
        else:
            if self._eta.shape != scene.eta.shape:
                self._eta = np.zeros(scene.eta.shape, np.float32)
            self._eta[...] = scene.eta
        p = self._params
        p[:] = 0.0
        if scene.water_level is not None:
            p[_P_HAS_WATER] = 1.0
            p[_P_LEVEL] = scene.water_level
            p[_P_ZLO] = scene.water_level + self._eta.min()
            p[_P_ZHI] = scene.water_level + self._eta.max()
        p[_P_NX], p[_P_NY] = self._eta.shape
        p[_P_SU], p[_P_SV] = np.array(self._eta.shape) / (2.0 * POOL_HALF)
        p[_P_NBOX] = n
        if n:
            reach = np.abs(scene.rotations) @ scene.half_extents[:, :, None]  # (B,3,1) half sizes of box AABBs
            p[_P_BOUND_LO:_P_BOUND_LO + 3] = (scene.centers - reach[:, :, 0]).min(axis=0) - 1e-3
            p[_P_BOUND_HI:_P_BOUND_HI + 3] = (scene.centers + reach[:, :, 0]).max(axis=0) + 1e-3
        if scene.bar_height is not None:
            p[_P_HAS_BAR] = 1.0
            p[_P_BAR_Z] = scene.bar_height
        light = np.asarray(LIGHT_DIR)
        p[_P_LIGHT:_P_LIGHT + 3] = light / np.linalg.norm(light)

    def render(self, scene: Scene, camera: Camera) -> np.ndarray:
        """Render ``scene`` seen by ``camera``: a new (height, width, 3) uint8 array."""
        runtime.ensure_init()
        self._stage(scene)
        forward, right, up = camera.basis()
        p = self._params
        p[_P_EYE:_P_EYE + 3] = camera.eye
        p[_P_FWD:_P_FWD + 3] = forward
        p[_P_RIGHT:_P_RIGHT + 3] = right
        p[_P_UP:_P_UP + 3] = up
        p[_P_TAN] = math.tan(math.radians(self.fov_deg) / 2.0)
        p[_P_ASPECT] = self.width / self.height
        if self._generation != runtime.generation():  # (re-)initialised Taichi: old ndarrays are gone
            self._rays = ti.ndarray(ti.f32, (self.height, self.width, _RAY_STRIDE))
            self._generation = runtime.generation()
        image = np.empty((self.height, self.width, 3), np.uint8)
        _water_kernel(self._rays, p, self._boxes, self._eta)
        _shade_kernel(image, self._rays, p, self._boxes)
        return image


def draw_overlay(frame: np.ndarray, lines: list[str], head_above_water: bool | None = None) -> np.ndarray:
    """Copy of ``frame`` (H,W,3 uint8) with ``lines`` of text at the top left (PIL's bitmap font, on a dark
    backing) and, unless ``head_above_water`` is None, a green (True) or red (False) square at the top right.
    """
    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"frame must be an (H, W, 3) uint8 array, got {frame.shape} {frame.dtype}")
    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image, "RGBA")
    font = ImageFont.load_default_imagefont()
    y = 2
    for line in lines:
        left, top, right, bottom = draw.textbbox((3, y), line, font=font)
        draw.rectangle((left - 2, top - 1, right + 1, bottom + 1), fill=(0, 0, 0, 140))
        draw.text((3, y), line, font=font, fill=(255, 255, 255))
        y = bottom + 3
    if head_above_water is not None:
        size = max(6, frame.shape[0] // 20)
        x1 = frame.shape[1] - 3
        draw.rectangle((x1 - size, 3, x1, 3 + size), fill=(40, 200, 60) if head_above_water else (220, 40, 40),
                       outline=(0, 0, 0))
    return np.asarray(image)
