"""Numba kernels of the photometric renderer (:mod:`openvins_py.sim.render`).

Scene layout (all contiguous arrays, built by ``render.Scene``):

- ``quads (Q, QUAD_COLS)`` float64, one planar rectangle per row: origin ``o`` (0:3), unit edge
  directions ``a`` (3:6) and ``b`` (6:9), unit normal ``n = a x b`` (9:12), extents along ``a``
  and ``b`` in metres (12, 13), texture id (14). A point ``o + s a + r b`` with
  ``0 <= s <= ext_a``, ``0 <= r <= ext_b`` is on the quad; its texture coordinate is
  ``(s / ext_a * W0, r / ext_b * H0)`` texels (column, row) of the texture's level 0 (W0 x H0).
- ``groups (G, GROUP_COLS)`` float64: an axis-aligned bounding box (0:6, min then max) and the
  quad range ``[first, first + count)`` (6, 7) it encloses and its kind (8, see
  :func:`cast_ray`); a ray misses every quad of a group whose box it misses (slab test).
- Textures: one flat float32 array ``texdata`` (albedo in [0, 1]) holding every mip level of
  every texture row-major; ``tex_levels (T, MAX_LEVELS, 3)`` int64 ``[offset, width, height]``
  per level, ``tex_nlev (T,)`` the number of levels. Level ``l + 1`` is the 2x2 box average of
  level ``l``.

Sampling: texel centres sit at ``i + 0.5`` (level-0 units scaled by the level's size);
bilinear within a level with clamp-to-edge, linear between the two levels around the level of
detail ``lod = log2(footprint / texel)`` (trilinear mip-mapping). The footprint of a pixel is
``t * angle / max(|cos|, COS_FLOOR)``: its angular size at hit distance ``t``, stretched by the
incidence angle (the major axis of the footprint ellipse, as GPU mip selection does).

Shading: ``albedo * (ambient + diffuse * max(0, n . l))`` with ``l`` the unit vector to one
point light and the normal turned towards the camera; times the camera's vignetting.
All kernels compile lazily on first call (``cache=True``).
"""
import math

import numpy as np
from numba import njit, prange

from ..cam.kernels import MODEL_EQUI, _equi_theta_d, undistort_point

QUAD_COLS = 15
GROUP_COLS = 9
# Group kinds (groups[:, 8]).
GROUP_QUADS = 0
GROUP_ROOM = 1
GROUP_SOLID = 2
MAX_LEVELS = 16
# Footprint stretch is capped at 1 / COS_FLOOR (grazing incidence).
COS_FLOOR = 0.2
# Rays start this far [m] in front of the optical centre.
T_MIN = 1e-6
# Equidistant rays beyond 90 degrees are solved up to this angle [rad] (else black).
EQUI_MAX_THETA = 0.65 * math.pi


# ------------------------------------------------------------------------------ geometry
@njit(cache=True)
def ray_aabb(cx, cy, cz, dx, dy, dz, box, t_max):
    """True when the ray ``c + t d`` (``t`` in ``[0, t_max]``) meets the box ``[min(3), max(3)]``."""
    t0 = 0.0
    t1 = t_max
    for ax in range(3):
        c = cx if ax == 0 else (cy if ax == 1 else cz)
        d = dx if ax == 0 else (dy if ax == 1 else dz)
        lo = box[ax]
        hi = box[3 + ax]
        if not (math.isfinite(lo) and math.isfinite(hi)):
            continue
        if d == 0.0:
            if c < lo or c > hi:
                return False
            continue
        inv = 1.0 / d
        ta = (lo - c) * inv
        tb = (hi - c) * inv
        if ta > tb:
            ta, tb = tb, ta
        if ta > t0:
            t0 = ta
        if tb < t1:
            t1 = tb
        if t0 > t1:
            return False
    return True


@njit(cache=True)
def intersect_quad(quad, cx, cy, cz, dx, dy, dz):
    """``(t, s, r)`` of the ray ``c + t d`` on the quad's plane, ``t = (o - c).n / (d.n)``;
    ``t = inf`` when parallel, behind or outside the rectangle."""
    nx, ny, nz = quad[9], quad[10], quad[11]
    den = dx * nx + dy * ny + dz * nz
    if den == 0.0:
        return np.inf, 0.0, 0.0
    ox, oy, oz = quad[0] - cx, quad[1] - cy, quad[2] - cz
    t = (ox * nx + oy * ny + oz * nz) / den
    if not (t > T_MIN):
        return np.inf, 0.0, 0.0
    px = cx + t * dx - quad[0]
    py = cy + t * dy - quad[1]
    pz = cz + t * dz - quad[2]
    s = px * quad[3] + py * quad[4] + pz * quad[5]
    r = px * quad[6] + py * quad[7] + pz * quad[8]
    if s < 0.0 or s > quad[12] or r < 0.0 or r > quad[13]:
        return np.inf, 0.0, 0.0
    return t, s, r


@njit(cache=True)
def _quad_sr(quad, cx, cy, cz, dx, dy, dz, t):
    px = cx + t * dx - quad[0]
    py = cy + t * dy - quad[1]
    pz = cz + t * dz - quad[2]
    s = px * quad[3] + py * quad[4] + pz * quad[5]
    r = px * quad[6] + py * quad[7] + pz * quad[8]
    s = min(max(s, 0.0), quad[12])
    r = min(max(r, 0.0), quad[13])
    return s, r


@njit(cache=True)
def cast_ray(quads, groups, cx, cy, cz, dx, dy, dz):
    """Nearest hit ``(t, quad index, s, r)`` of the ray (``-1`` and ``inf`` for no hit).

    Group kinds (column 8): ``GROUP_QUADS`` tests its quads when the ray meets its box;
    ``GROUP_ROOM`` is the inside of its box (quads ``y-, y+, x-, x+, floor, ceiling``): the
    exit face of the slab test; ``GROUP_SOLID`` a solid box (quads ``y-, y+, x-, x+[, top]``):
    the entry face of the slab test.
    """
    best_t = np.inf
    best_q = -1
    best_s = 0.0
    best_r = 0.0
    big = 1e300
    ix = 1.0 / dx if dx != 0.0 else (big if dx >= 0.0 else -big)
    iy = 1.0 / dy if dy != 0.0 else (big if dy >= 0.0 else -big)
    iz = 1.0 / dz if dz != 0.0 else (big if dz >= 0.0 else -big)
    for g in range(groups.shape[0]):
        kind = int(groups[g, 8])
        first = int(groups[g, 6])
        if kind == GROUP_ROOM:
            tx = ((groups[g, 3] - cx) if dx > 0.0 else (groups[g, 0] - cx)) * ix
            ty = ((groups[g, 4] - cy) if dy > 0.0 else (groups[g, 1] - cy)) * iy
            tz = ((groups[g, 5] - cz) if dz > 0.0 else (groups[g, 2] - cz)) * iz
            if tx <= ty and tx <= tz:
                t = tx
                q = first + (3 if dx > 0.0 else 2)
            elif ty <= tz:
                t = ty
                q = first + (1 if dy > 0.0 else 0)
            else:
                t = tz
                q = first + (5 if dz > 0.0 else 4)
            if t > T_MIN and t < best_t:
                best_t = t
                best_q = q
                best_s, best_r = _quad_sr(quads[q], cx, cy, cz, dx, dy, dz, t)
        elif kind == GROUP_SOLID:
            ta = (groups[g, 0] - cx) * ix
            tb = (groups[g, 3] - cx) * ix
            t0 = min(ta, tb)
            t1 = max(ta, tb)
            ax = 0
            ta = (groups[g, 1] - cy) * iy
            tb = (groups[g, 4] - cy) * iy
            if min(ta, tb) > t0:
                t0 = min(ta, tb)
                ax = 1
            t1 = min(t1, max(ta, tb))
            ta = (groups[g, 2] - cz) * iz
            tb = (groups[g, 5] - cz) * iz
            if min(ta, tb) > t0:
                t0 = min(ta, tb)
                ax = 2
            t1 = min(t1, max(ta, tb))
            if t0 > t1 or not (t0 > T_MIN) or t0 >= best_t:
                continue
            if ax == 0:
                q = first + (2 if dx > 0.0 else 3)
            elif ax == 1:
                q = first + (0 if dy > 0.0 else 1)
            else:
                if dz > 0.0 or int(groups[g, 7]) < 5:
                    continue          # from below / open top: not part of the scene
                q = first + 4
            best_t = t0
            best_q = q
            best_s, best_r = _quad_sr(quads[q], cx, cy, cz, dx, dy, dz, t0)
        else:
            if not ray_aabb(cx, cy, cz, dx, dy, dz, groups[g, 0:6], best_t):
                continue
            for q in range(first, first + int(groups[g, 7])):
                t, s, r = intersect_quad(quads[q], cx, cy, cz, dx, dy, dz)
                if t < best_t:
                    best_t = t
                    best_q = q
                    best_s = s
                    best_r = r
    return best_t, best_q, best_s, best_r


@njit(cache=True)
def cast_rays(quads, groups, origins, dirs, t_out, q_out):
    """Batched :func:`cast_ray`: ``origins``/``dirs`` ``(N,3)`` -> ``t_out (N,)``, ``q_out (N,)``."""
    for i in range(origins.shape[0]):
        t, q, _s, _r = cast_ray(quads, groups, origins[i, 0], origins[i, 1], origins[i, 2],
                                dirs[i, 0], dirs[i, 1], dirs[i, 2])
        t_out[i] = t
        q_out[i] = q


# ------------------------------------------------------------------------------ textures
@njit(cache=True)
def _bilinear(texdata, offset, w, h, x, y):
    """Bilinear sample at continuous texel position ``(x, y)`` (centres at ``i + 0.5``)."""
    xs = x - 0.5
    ys = y - 0.5
    x0f = math.floor(xs)
    y0f = math.floor(ys)
    fx = xs - x0f
    fy = ys - y0f
    x0 = int(x0f)
    y0 = int(y0f)
    x1 = x0 + 1
    y1 = y0 + 1
    x0 = min(max(x0, 0), w - 1)
    x1 = min(max(x1, 0), w - 1)
    y0 = min(max(y0, 0), h - 1)
    y1 = min(max(y1, 0), h - 1)
    r0 = offset + y0 * w
    r1 = offset + y1 * w
    top = (1.0 - fx) * texdata[r0 + x0] + fx * texdata[r0 + x1]
    bot = (1.0 - fx) * texdata[r1 + x0] + fx * texdata[r1 + x1]
    return (1.0 - fy) * top + fy * bot


@njit(cache=True)
def sample_texture(texdata, tex_levels, tex_nlev, tex, u, v, lod):
    """Trilinear sample of texture ``tex`` at level-0 texel coordinates ``(u, v)`` with level
    of detail ``lod`` (clamped to the pyramid)."""
    nlev = tex_nlev[tex]
    w0 = tex_levels[tex, 0, 1]
    h0 = tex_levels[tex, 0, 2]
    if lod <= 0.0:
        return _bilinear(texdata, tex_levels[tex, 0, 0], w0, h0, u, v)
    top = float(nlev - 1)
    if lod >= top:
        lv = nlev - 1
        w = tex_levels[tex, lv, 1]
        h = tex_levels[tex, lv, 2]
        return _bilinear(texdata, tex_levels[tex, lv, 0], w, h, u * w / w0, v * h / h0)
    l0 = int(math.floor(lod))
    f = lod - l0
    w_a = tex_levels[tex, l0, 1]
    h_a = tex_levels[tex, l0, 2]
    w_b = tex_levels[tex, l0 + 1, 1]
    h_b = tex_levels[tex, l0 + 1, 2]
    va = _bilinear(texdata, tex_levels[tex, l0, 0], w_a, h_a, u * w_a / w0, v * h_a / h0)
    vb = _bilinear(texdata, tex_levels[tex, l0 + 1, 0], w_b, h_b, u * w_b / w0, v * h_b / h0)
    return (1.0 - f) * va + f * vb


@njit(cache=True)
def sample_textures(texdata, tex_levels, tex_nlev, tex, uv, lod, out):
    """Batched :func:`sample_texture` over ``uv (N,2)`` and ``lod (N,)``."""
    for i in range(uv.shape[0]):
        out[i] = sample_texture(texdata, tex_levels, tex_nlev, tex, uv[i, 0], uv[i, 1], lod[i])


# ------------------------------------------------------------------------------ shading
@njit(cache=True)
def _shade(quads, groups, texdata, tex_levels, tex_nlev, light, ambient, diffuse,
           cx, cy, cz, dx, dy, dz, ang):
    t, q, s, r = cast_ray(quads, groups, cx, cy, cz, dx, dy, dz)
    if q < 0:
        return 0.0
    quad = quads[q]
    tex = int(quad[14])
    w0 = tex_levels[tex, 0, 1]
    h0 = tex_levels[tex, 0, 2]
    nx, ny, nz = quad[9], quad[10], quad[11]
    cosi = dx * nx + dy * ny + dz * nz          # d is unit: cosine of the incidence
    if cosi > 0.0:                              # turn the normal towards the camera
        nx, ny, nz = -nx, -ny, -nz
        cosi = -cosi
    texel = max(quad[12] / w0, quad[13] / h0)
    foot = t * ang / max(-cosi, COS_FLOOR)
    lod = math.log2(foot / texel) if foot > texel else 0.0
    albedo = sample_texture(texdata, tex_levels, tex_nlev, tex, s / quad[12] * w0,
                            r / quad[13] * h0, lod)
    px = cx + t * dx
    py = cy + t * dy
    pz = cz + t * dz
    lx, ly, lz = light[0] - px, light[1] - py, light[2] - pz
    ln = math.sqrt(lx * lx + ly * ly + lz * lz)
    lam = 0.0
    if ln > 0.0:
        lam = (lx * nx + ly * ny + lz * nz) / ln
        if lam < 0.0:
            lam = 0.0
    return albedo * (ambient + diffuse * lam)


@njit(cache=True, parallel=True)
def render_radiance(rays, ang, vig, R_CtoG, p_CinG, quads, groups, texdata, tex_levels, tex_nlev,
                    light, ambient, diffuse, out):
    """Radiance image ``out (H, W)`` float32 of one camera.

    ``rays (H, W, 3)``: unit ray of every pixel in the camera frame (NaN: no ray, black);
    ``ang (H, W)``: angular size of the pixel [rad]; ``vig (H, W)``: vignetting factor.
    ``R_CtoG (K, 3, 3)``, ``p_CinG (K, 3)``: the camera poses of ``K`` sub-exposures (motion
    blur: the average of the ``K`` renderings; ``K = 1`` for a sharp image).
    """
    H = rays.shape[0]
    W = rays.shape[1]
    K = R_CtoG.shape[0]
    for row in prange(H):
        for col in range(W):
            rx = rays[row, col, 0]
            if not math.isfinite(rx):
                out[row, col] = 0.0
                continue
            ry = rays[row, col, 1]
            rz = rays[row, col, 2]
            acc = 0.0
            for k in range(K):
                R = R_CtoG[k]
                dx = R[0, 0] * rx + R[0, 1] * ry + R[0, 2] * rz
                dy = R[1, 0] * rx + R[1, 1] * ry + R[1, 2] * rz
                dz = R[2, 0] * rx + R[2, 1] * ry + R[2, 2] * rz
                acc += _shade(quads, groups, texdata, tex_levels, tex_nlev, light, ambient, diffuse,
                              p_CinG[k, 0], p_CinG[k, 1], p_CinG[k, 2], dx, dy, dz, ang[row, col])
            out[row, col] = acc / K * vig[row, col]


@njit(cache=True, parallel=True)
def finish_image(radiance, gain, noise_shot, noise_read, shot_gain, read_sigma, out):
    """8-bit image from radiance: ``s = 255 gain L``, plus shot noise (variance ``shot_gain s``
    in DN^2, Gaussian approximation of Poisson) and read noise (``read_sigma`` DN), rounded and
    clipped to ``[0, 255]``. ``noise_*`` are standard normal fields ``(H, W)`` from a seeded
    generator."""
    H = radiance.shape[0]
    W = radiance.shape[1]
    for row in prange(H):
        for col in range(W):
            s = 255.0 * gain * radiance[row, col]
            if s < 0.0:
                s = 0.0
            v = s + math.sqrt(shot_gain * s) * noise_shot[row, col] + read_sigma * noise_read[row, col]
            v = math.floor(v + 0.5)
            if v < 0.0:
                v = 0.0
            elif v > 255.0:
                v = 255.0
            out[row, col] = np.uint8(v)


# ------------------------------------------------------------------------------ cameras
@njit(cache=True)
def _equi_wide_theta(theta_d, k1, k2, k3, k4):
    """theta in ``[pi/2, EQUI_MAX_THETA]`` with ``theta_d(theta) = theta_d`` (bisection;
    NaN when the polynomial does not reach ``theta_d`` monotonically there)."""
    lo = 0.5 * math.pi
    hi = EQUI_MAX_THETA
    f_lo = _equi_theta_d(lo, k1, k2, k3, k4) - theta_d
    f_hi = _equi_theta_d(hi, k1, k2, k3, k4) - theta_d
    if f_lo > 0.0 or f_hi < 0.0:
        return np.nan
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if _equi_theta_d(mid, k1, k2, k3, k4) - theta_d < 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@njit(cache=True)
def pixel_rays(model_code, calib, width, height, rays):
    """Unit ray ``rays (H, W, 3)`` of every pixel centre ``(col, row)`` through the camera
    model's undistortion (NaN where none); equidistant rays beyond 90 degrees are solved here
    (the z = 1 plane cannot hold them)."""
    uv = np.empty(2)
    for row in range(height):
        for col in range(width):
            uv[0] = col
            uv[1] = row
            n = undistort_point(model_code, uv, calib)
            if math.isfinite(n[0]) and math.isfinite(n[1]):
                inv = 1.0 / math.sqrt(n[0] * n[0] + n[1] * n[1] + 1.0)
                rays[row, col, 0] = n[0] * inv
                rays[row, col, 1] = n[1] * inv
                rays[row, col, 2] = inv
                continue
            rays[row, col, 0] = np.nan
            rays[row, col, 1] = np.nan
            rays[row, col, 2] = np.nan
            if model_code == MODEL_EQUI:
                xd = (col - calib[2]) / calib[0]
                yd = (row - calib[3]) / calib[1]
                td = math.sqrt(xd * xd + yd * yd)
                th = _equi_wide_theta(td, calib[4], calib[5], calib[6], calib[7])
                if math.isfinite(th) and td > 0.0:
                    st = math.sin(th) / td
                    rays[row, col, 0] = xd * st
                    rays[row, col, 1] = yd * st
                    rays[row, col, 2] = math.cos(th)


@njit(cache=True)
def pixel_angles(rays, ang):
    """Angular size [rad] of every pixel: the larger angle to its right / lower neighbour
    (the previous one at the last column / row); ``inf`` where a ray is missing."""
    H = rays.shape[0]
    W = rays.shape[1]
    for row in range(H):
        for col in range(W):
            c2 = col + 1 if col + 1 < W else col - 1
            r2 = row + 1 if row + 1 < H else row - 1
            best = 0.0
            for k in range(2):
                rr = row if k == 0 else r2
                cc = c2 if k == 0 else col
                dot = (rays[row, col, 0] * rays[rr, cc, 0] + rays[row, col, 1] * rays[rr, cc, 1]
                       + rays[row, col, 2] * rays[rr, cc, 2])
                if not math.isfinite(dot):
                    continue
                a = math.acos(min(1.0, max(-1.0, dot)))
                if a > best:
                    best = a
            ang[row, col] = best if best > 0.0 else np.inf
