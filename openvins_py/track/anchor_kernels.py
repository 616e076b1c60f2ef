"""Numba kernels of the KLT anchor refinement (``track_anchor_px``): each track's patch of its
first frame (the anchor template) is aligned to the current image by an affine-photometric
Lucas-Kanade (forward additive Gauss-Newton), so a track's position is measured against its
first appearance instead of accumulating the frame-to-frame steps' errors.

Warp of a template offset ``x = (dx, dy)`` (pixels from the track's point):
``W(x) = c + A x`` with the current centre ``c`` and ``A = I + [[a0, a1], [a2, a3]]``;
photometric model ``g I(W(x)) + b = T(x)``. Unknowns ``p = (cx, cy, a0, a1, a2, a3, g, b)``.
Residual ``r = g I(W(x)) + b - T(x)``; ``dr/dc = g grad I``, ``dr/dA = g grad I x^T``,
``dr/dg = I``, ``dr/db = 1``; normal equations solved each iteration (8 x 8, Cholesky-free
Gaussian elimination with partial pivoting). All kernels compile lazily (``cache=True``).
"""
import numba
import numpy as np


@numba.njit(cache=True)
def _bilinear(img, u, v):
    """Bilinear sample of ``img`` (float32 or uint8, row-major) at ``(u, v)``; NaN outside."""
    h, w = img.shape
    if not (u >= 0.0 and v >= 0.0 and u <= w - 1.0 and v <= h - 1.0):
        return np.nan
    x0 = int(u)
    y0 = int(v)
    if x0 >= w - 1:
        x0 = w - 2
    if y0 >= h - 1:
        y0 = h - 2
    fx = u - x0
    fy = v - y0
    a = img[y0, x0] * (1.0 - fx) + img[y0, x0 + 1] * fx
    b = img[y0 + 1, x0] * (1.0 - fx) + img[y0 + 1, x0 + 1] * fx
    return a * (1.0 - fy) + b * fy


@numba.njit(cache=True)
def extract_templates(img, uv, half):
    """Templates ``(N, (2 half + 1)^2)`` float64: ``img`` bilinearly sampled on the pixel grid
    around each ``uv`` (row-major offsets ``dy, dx`` in ``[-half, half]``); a point whose patch
    leaves the image gets a NaN row."""
    n = uv.shape[0]
    s = 2 * half + 1
    out = np.empty((n, s * s))
    for i in range(n):
        k = 0
        for dy in range(-half, half + 1):
            for dx in range(-half, half + 1):
                out[i, k] = _bilinear(img, uv[i, 0] + dx, uv[i, 1] + dy)
                k += 1
    return out


@numba.njit(cache=True)
def _solve(Hm, g, n):
    """Solve ``Hm x = g`` (n x n) by Gaussian elimination with partial pivoting; NaN if
    singular. ``Hm``, ``g`` are overwritten."""
    x = np.empty(n)
    for c in range(n):
        p = c
        best = abs(Hm[c, c])
        for r in range(c + 1, n):
            if abs(Hm[r, c]) > best:
                best = abs(Hm[r, c])
                p = r
        if best < 1e-12:
            x[:] = np.nan
            return x
        if p != c:
            for k in range(n):
                tmp = Hm[c, k]
                Hm[c, k] = Hm[p, k]
                Hm[p, k] = tmp
            tmp = g[c]
            g[c] = g[p]
            g[p] = tmp
        for r in range(c + 1, n):
            f = Hm[r, c] / Hm[c, c]
            for k in range(c, n):
                Hm[r, k] -= f * Hm[c, k]
            g[r] -= f * g[c]
    for c in range(n - 1, -1, -1):
        acc = g[c]
        for k in range(c + 1, n):
            acc -= Hm[c, k] * x[k]
        x[c] = acc / Hm[c, c]
    return x


@numba.njit(cache=True)
def align_affine(img, gx, gy, templates, half, uv, affine, max_iter, eps):
    """Align each template to ``img`` starting at centre ``uv[i]`` and affine ``affine[i]``
    (``(N, 4)``: ``a0..a3`` of ``A - I``). ``gx``, ``gy``: image gradients (d/du, d/dv, same
    shape as ``img``). Returns ``(uv_out (N,2), affine_out (N,4), residual (N,), status (N,))``:
    ``residual`` the mean absolute photometric residual of the last warp (grey levels); ``status``
    0 converged (the step fell below ``eps`` px), 1 the warped patch left the image, 2 singular
    system, 3 not converged within ``max_iter`` iterations, 4 no template (NaN row)."""
    n = uv.shape[0]
    s = 2 * half + 1
    uv_out = uv.copy()
    aff_out = affine.copy()
    res = np.full(n, np.nan)
    status = np.full(n, 4, dtype=np.int64)
    Hm = np.empty((8, 8))
    gv = np.empty(8)
    J = np.empty(8)
    for i in range(n):
        if not np.isfinite(templates[i, 0]):
            continue
        status[i] = 3
        cx = uv[i, 0]
        cy = uv[i, 1]
        a0 = affine[i, 0]
        a1 = affine[i, 1]
        a2 = affine[i, 2]
        a3 = affine[i, 3]
        gain = 1.0
        bias = 0.0
        good = True
        conv = False
        for it in range(max_iter):
            Hm[:, :] = 0.0
            gv[:] = 0.0
            sr = 0.0
            k = 0
            for dy in range(-half, half + 1):
                for dx in range(-half, half + 1):
                    u = cx + (1.0 + a0) * dx + a1 * dy
                    v = cy + a2 * dx + (1.0 + a3) * dy
                    iv = _bilinear(img, u, v)
                    if not np.isfinite(iv):
                        good = False
                        status[i] = 1
                        break
                    ix = gain * _bilinear(gx, u, v)
                    iy = gain * _bilinear(gy, u, v)
                    r = gain * iv + bias - templates[i, k]
                    sr += abs(r)
                    J[0] = ix
                    J[1] = iy
                    J[2] = ix * dx
                    J[3] = ix * dy
                    J[4] = iy * dx
                    J[5] = iy * dy
                    J[6] = iv
                    J[7] = 1.0
                    for a in range(8):
                        gv[a] -= J[a] * r
                        for b in range(a, 8):
                            Hm[a, b] += J[a] * J[b]
                    k += 1
                if not good:
                    break
            if not good:
                break
            res[i] = sr / (s * s)
            for a in range(8):
                for b in range(a):
                    Hm[a, b] = Hm[b, a]
            d = _solve(Hm, gv, 8)
            if not np.isfinite(d[0]):
                good = False
                status[i] = 2
                break
            cx += d[0]
            cy += d[1]
            a0 += d[2]
            a1 += d[3]
            a2 += d[4]
            a3 += d[5]
            gain += d[6]
            bias += d[7]
            if d[0] * d[0] + d[1] * d[1] < eps * eps:
                conv = True
                break
        if good and conv:
            uv_out[i, 0] = cx
            uv_out[i, 1] = cy
            aff_out[i, 0] = a0
            aff_out[i, 1] = a1
            aff_out[i, 2] = a2
            aff_out[i, 3] = a3
            status[i] = 0
    return uv_out, aff_out, res, status
