"""Camera distortion kernels (Numba): radtan (OpenCV plumb_bob) and equidistant (OpenCV fisheye).

Every function takes ``calib``, a float64 array of 8 values ``[fx, fy, cx, cy, d0, d1, d2, d3]``:
``d = [k1, k2, p1, p2]`` for radtan and ``d = [k1, k2, k3, k4]`` for equidistant. This is also
the order of the intrinsic error state ``zeta`` used by ``dz/dzeta``.

Naming: ``uvn`` / ``uv_norm`` are undistorted normalized coordinates (z = 1 plane), ``uv`` raw
distorted pixels.

- ``*_point`` functions work on one point (a length-2 array) and are meant to be called from
  other Numba kernels; ``*_jacobians_point`` returns ``(H_dz_dzn (2,2), H_dz_dzeta (2,8))``.
- Batched functions take ``(N,2)`` arrays; batched Jacobians return ``(N,2,2)`` and ``(N,2,8)``.
- ``distort_point / undistort_point / jacobians_point`` dispatch on ``MODEL_RADTAN`` /
  ``MODEL_EQUI``.

Undistortion returns NaN for a pixel that has no valid preimage: the radtan Newton solve did not
converge, or the equidistant ray lies at or beyond 90 degrees from the optical axis (not
representable on the z = 1 plane, e.g. the black corners of a 190-degree fisheye image).

All kernels compile lazily on first call (no signatures) and are cached on disk.
"""
import math

import numpy as np
from numba import njit

MODEL_RADTAN = 0
MODEL_EQUI = 1

# Newton iteration limits for undistortion.
_MAX_ITER = 100
# Residual accepted after the Newton loop (normalized units); Newton normally reaches ~1e-16.
_RADTAN_ACCEPT_RES = 1e-11
_EQUI_ACCEPT_RES = 1e-11
# Below this normalized radius the fisheye Jacobian uses a Taylor series (avoids 0/0).
_EQUI_SMALL_R = 1e-6
_HALF_PI = 0.5 * math.pi


# --------------------------------------------------------------------------------------------
# radtan (k1, k2, p1, p2)
# --------------------------------------------------------------------------------------------
@njit(cache=True)
def _radtan_norm(xn, yn, k1, k2, p1, p2):
    """Distorted normalized coordinates (before the K matrix)."""
    r2 = xn * xn + yn * yn
    radial = 1.0 + k1 * r2 + k2 * r2 * r2
    x = xn * radial + 2.0 * p1 * xn * yn + p2 * (r2 + 2.0 * xn * xn)
    y = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn
    return x, y


@njit(cache=True)
def _radtan_norm_jac(xn, yn, k1, k2, p1, p2):
    """d(x, y)/d(xn, yn) of the distorted normalized coordinates."""
    r2 = xn * xn + yn * yn
    radial = 1.0 + k1 * r2 + k2 * r2 * r2
    dradial = 2.0 * k1 + 4.0 * k2 * r2  # d radial / d xn = dradial * xn
    j00 = radial + dradial * xn * xn + 2.0 * p1 * yn + 6.0 * p2 * xn
    j01 = dradial * xn * yn + 2.0 * p1 * xn + 2.0 * p2 * yn
    j10 = j01
    j11 = radial + dradial * yn * yn + 6.0 * p1 * yn + 2.0 * p2 * xn
    return j00, j01, j10, j11


@njit(cache=True)
def _radtan_undistort_norm(xd, yd, k1, k2, p1, p2):
    """Solve distort(xn, yn) = (xd, yd) by damped Newton, starting at (xd, yd)."""
    xn = xd
    yn = yd
    x, y = _radtan_norm(xn, yn, k1, k2, p1, p2)
    ex = x - xd
    ey = y - yd
    res = math.sqrt(ex * ex + ey * ey)
    for _ in range(_MAX_ITER):
        if res < 1e-15 * (1.0 + math.sqrt(xn * xn + yn * yn)):
            break
        j00, j01, j10, j11 = _radtan_norm_jac(xn, yn, k1, k2, p1, p2)
        det = j00 * j11 - j01 * j10
        if det == 0.0 or not math.isfinite(det):
            break
        dx = (j11 * ex - j01 * ey) / det
        dy = (-j10 * ex + j00 * ey) / det
        # Backtracking keeps the iteration stable where the map bends strongly (image corners).
        step = 1.0
        improved = False
        for _ls in range(30):
            xt = xn - step * dx
            yt = yn - step * dy
            x, y = _radtan_norm(xt, yt, k1, k2, p1, p2)
            ext = x - xd
            eyt = y - yd
            rest = math.sqrt(ext * ext + eyt * eyt)
            if rest < res or rest == 0.0:
                improved = True
                break
            step *= 0.5
        if not improved:
            break
        xn = xt
        yn = yt
        ex = ext
        ey = eyt
        res = rest
    if not (res <= _RADTAN_ACCEPT_RES * (1.0 + math.sqrt(xd * xd + yd * yd))):
        return np.nan, np.nan
    return xn, yn


@njit(cache=True)
def radtan_distort_point(uvn, calib):
    """Pixel ``(2,)`` of normalized point ``uvn`` under the radtan model."""
    x, y = _radtan_norm(uvn[0], uvn[1], calib[4], calib[5], calib[6], calib[7])
    out = np.empty(2)
    out[0] = calib[0] * x + calib[2]
    out[1] = calib[1] * y + calib[3]
    return out


@njit(cache=True)
def radtan_undistort_point(uv, calib):
    """Normalized undistorted point ``(2,)`` of pixel ``uv`` (NaN if not invertible)."""
    xd = (uv[0] - calib[2]) / calib[0]
    yd = (uv[1] - calib[3]) / calib[1]
    xn, yn = _radtan_undistort_norm(xd, yd, calib[4], calib[5], calib[6], calib[7])
    out = np.empty(2)
    out[0] = xn
    out[1] = yn
    return out


@njit(cache=True)
def _radtan_jac_fill(xn, yn, calib, H_dzn, H_dzeta):
    fx = calib[0]
    fy = calib[1]
    k1 = calib[4]
    k2 = calib[5]
    p1 = calib[6]
    p2 = calib[7]
    j00, j01, j10, j11 = _radtan_norm_jac(xn, yn, k1, k2, p1, p2)
    H_dzn[0, 0] = fx * j00
    H_dzn[0, 1] = fx * j01
    H_dzn[1, 0] = fy * j10
    H_dzn[1, 1] = fy * j11
    x, y = _radtan_norm(xn, yn, k1, k2, p1, p2)
    r2 = xn * xn + yn * yn
    r4 = r2 * r2
    H_dzeta[0, 0] = x
    H_dzeta[0, 1] = 0.0
    H_dzeta[0, 2] = 1.0
    H_dzeta[0, 3] = 0.0
    H_dzeta[0, 4] = fx * xn * r2
    H_dzeta[0, 5] = fx * xn * r4
    H_dzeta[0, 6] = fx * 2.0 * xn * yn
    H_dzeta[0, 7] = fx * (r2 + 2.0 * xn * xn)
    H_dzeta[1, 0] = 0.0
    H_dzeta[1, 1] = y
    H_dzeta[1, 2] = 0.0
    H_dzeta[1, 3] = 1.0
    H_dzeta[1, 4] = fy * yn * r2
    H_dzeta[1, 5] = fy * yn * r4
    H_dzeta[1, 6] = fy * (r2 + 2.0 * yn * yn)
    H_dzeta[1, 7] = fy * 2.0 * xn * yn


@njit(cache=True)
def radtan_jacobians_point(uvn, calib):
    """``(dz/dz_n (2,2), dz/dzeta (2,8))`` of the radtan model at normalized point ``uvn``."""
    H_dzn = np.empty((2, 2))
    H_dzeta = np.empty((2, 8))
    _radtan_jac_fill(uvn[0], uvn[1], calib, H_dzn, H_dzeta)
    return H_dzn, H_dzeta


@njit(cache=True)
def radtan_distort(uv_norm, calib):
    """Batched radtan distortion: ``(N,2)`` normalized -> ``(N,2)`` pixels."""
    n = uv_norm.shape[0]
    out = np.empty((n, 2))
    k1 = calib[4]
    k2 = calib[5]
    p1 = calib[6]
    p2 = calib[7]
    for i in range(n):
        x, y = _radtan_norm(uv_norm[i, 0], uv_norm[i, 1], k1, k2, p1, p2)
        out[i, 0] = calib[0] * x + calib[2]
        out[i, 1] = calib[1] * y + calib[3]
    return out


@njit(cache=True)
def radtan_undistort(uv, calib):
    """Batched radtan undistortion: ``(N,2)`` pixels -> ``(N,2)`` normalized (NaN rows if none)."""
    n = uv.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        xd = (uv[i, 0] - calib[2]) / calib[0]
        yd = (uv[i, 1] - calib[3]) / calib[1]
        xn, yn = _radtan_undistort_norm(xd, yd, calib[4], calib[5], calib[6], calib[7])
        out[i, 0] = xn
        out[i, 1] = yn
    return out


@njit(cache=True)
def radtan_jacobians(uv_norm, calib):
    """Batched radtan Jacobians: ``(N,2,2)`` dz/dz_n and ``(N,2,8)`` dz/dzeta."""
    n = uv_norm.shape[0]
    H_dzn = np.empty((n, 2, 2))
    H_dzeta = np.empty((n, 2, 8))
    for i in range(n):
        _radtan_jac_fill(uv_norm[i, 0], uv_norm[i, 1], calib, H_dzn[i], H_dzeta[i])
    return H_dzn, H_dzeta


# --------------------------------------------------------------------------------------------
# equidistant / fisheye (k1..k4 on theta)
# --------------------------------------------------------------------------------------------
@njit(cache=True)
def _equi_theta_d(theta, k1, k2, k3, k4):
    t2 = theta * theta
    return theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))


@njit(cache=True)
def _equi_dtheta_d(theta, k1, k2, k3, k4):
    t2 = theta * theta
    return 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))


@njit(cache=True)
def _equi_norm(xn, yn, k1, k2, k3, k4):
    """Distorted normalized coordinates ``(xn, yn) * theta_d / r`` (ratio -> 1 at r = 0)."""
    r = math.sqrt(xn * xn + yn * yn)
    if r == 0.0:
        return xn, yn
    theta = math.atan(r)
    scale = _equi_theta_d(theta, k1, k2, k3, k4) / r
    return xn * scale, yn * scale


@njit(cache=True)
def _equi_undistort_norm(xd, yd, k1, k2, k3, k4):
    """Solve theta_d(theta) = |(xd, yd)| for theta in [0, pi/2) by bracketed Newton."""
    theta_d = math.sqrt(xd * xd + yd * yd)
    if theta_d == 0.0:
        return xd, yd
    if not math.isfinite(theta_d):
        return np.nan, np.nan
    lo = 0.0
    hi = _HALF_PI
    if _equi_theta_d(hi, k1, k2, k3, k4) - theta_d <= 0.0:
        return np.nan, np.nan  # ray at or beyond 90 degrees
    theta = min(theta_d, 0.99 * _HALF_PI)
    res = _equi_theta_d(theta, k1, k2, k3, k4) - theta_d
    for _ in range(_MAX_ITER):
        if res < 0.0:
            lo = theta
        else:
            hi = theta
        if abs(res) <= 1e-16 * theta_d:
            break
        deriv = _equi_dtheta_d(theta, k1, k2, k3, k4)
        new_theta = theta - res / deriv if deriv > 0.0 else -1.0
        if not (new_theta > lo and new_theta < hi):
            new_theta = 0.5 * (lo + hi)  # Newton left the bracket: bisect
        if new_theta == theta:
            break
        theta = new_theta
        res = _equi_theta_d(theta, k1, k2, k3, k4) - theta_d
    if not (abs(res) <= _EQUI_ACCEPT_RES * (1.0 + theta_d)) or theta >= _HALF_PI:
        return np.nan, np.nan
    scale = math.tan(theta) / theta_d
    return xd * scale, yd * scale


@njit(cache=True)
def equi_distort_point(uvn, calib):
    """Pixel ``(2,)`` of normalized point ``uvn`` under the equidistant (fisheye) model."""
    x, y = _equi_norm(uvn[0], uvn[1], calib[4], calib[5], calib[6], calib[7])
    out = np.empty(2)
    out[0] = calib[0] * x + calib[2]
    out[1] = calib[1] * y + calib[3]
    return out


@njit(cache=True)
def equi_undistort_point(uv, calib):
    """Normalized undistorted point ``(2,)`` of pixel ``uv`` (NaN beyond 90 degrees)."""
    xd = (uv[0] - calib[2]) / calib[0]
    yd = (uv[1] - calib[3]) / calib[1]
    xn, yn = _equi_undistort_norm(xd, yd, calib[4], calib[5], calib[6], calib[7])
    out = np.empty(2)
    out[0] = xn
    out[1] = yn
    return out


@njit(cache=True)
def _equi_jac_fill(xn, yn, calib, H_dzn, H_dzeta):
    fx = calib[0]
    fy = calib[1]
    k1 = calib[4]
    k2 = calib[5]
    k3 = calib[6]
    k4 = calib[7]
    r2 = xn * xn + yn * yn
    r = math.sqrt(r2)
    if r < _EQUI_SMALL_R:
        # Series at r -> 0: s = theta_d / r = 1 + c r^2 + O(r^4), (ds/dr) / r = 2c + O(r^2).
        c = k1 - 1.0 / 3.0
        s = 1.0 + c * r2
        ds_dr_over_r = 2.0 * c
        theta_over_r = 1.0 - r2 / 3.0
        theta = r * theta_over_r
    else:
        theta = math.atan(r)
        theta_d = _equi_theta_d(theta, k1, k2, k3, k4)
        s = theta_d / r
        dtheta_d_dr = _equi_dtheta_d(theta, k1, k2, k3, k4) / (1.0 + r2)
        ds_dr_over_r = (dtheta_d_dr - s) / r2
        theta_over_r = theta / r
    # x = xn * s(r): dx/dxn = s + xn * ds/dr * xn / r
    H_dzn[0, 0] = fx * (s + ds_dr_over_r * xn * xn)
    H_dzn[0, 1] = fx * (ds_dr_over_r * xn * yn)
    H_dzn[1, 0] = fy * (ds_dr_over_r * xn * yn)
    H_dzn[1, 1] = fy * (s + ds_dr_over_r * yn * yn)
    t2 = theta * theta
    # xn / r * theta^(2j+1) = xn * (theta / r) * theta^(2j)
    ax = xn * theta_over_r * t2
    ay = yn * theta_over_r * t2
    H_dzeta[0, 0] = xn * s
    H_dzeta[0, 1] = 0.0
    H_dzeta[0, 2] = 1.0
    H_dzeta[0, 3] = 0.0
    H_dzeta[0, 4] = fx * ax
    H_dzeta[0, 5] = fx * ax * t2
    H_dzeta[0, 6] = fx * ax * t2 * t2
    H_dzeta[0, 7] = fx * ax * t2 * t2 * t2
    H_dzeta[1, 0] = 0.0
    H_dzeta[1, 1] = yn * s
    H_dzeta[1, 2] = 0.0
    H_dzeta[1, 3] = 1.0
    H_dzeta[1, 4] = fy * ay
    H_dzeta[1, 5] = fy * ay * t2
    H_dzeta[1, 6] = fy * ay * t2 * t2
    H_dzeta[1, 7] = fy * ay * t2 * t2 * t2


@njit(cache=True)
def equi_jacobians_point(uvn, calib):
    """``(dz/dz_n (2,2), dz/dzeta (2,8))`` of the equidistant model at normalized ``uvn``."""
    H_dzn = np.empty((2, 2))
    H_dzeta = np.empty((2, 8))
    _equi_jac_fill(uvn[0], uvn[1], calib, H_dzn, H_dzeta)
    return H_dzn, H_dzeta


@njit(cache=True)
def equi_distort(uv_norm, calib):
    """Batched equidistant distortion: ``(N,2)`` normalized -> ``(N,2)`` pixels."""
    n = uv_norm.shape[0]
    out = np.empty((n, 2))
    k1 = calib[4]
    k2 = calib[5]
    k3 = calib[6]
    k4 = calib[7]
    for i in range(n):
        x, y = _equi_norm(uv_norm[i, 0], uv_norm[i, 1], k1, k2, k3, k4)
        out[i, 0] = calib[0] * x + calib[2]
        out[i, 1] = calib[1] * y + calib[3]
    return out


@njit(cache=True)
def equi_undistort(uv, calib):
    """Batched equidistant undistortion: ``(N,2)`` pixels -> ``(N,2)`` normalized (NaN if none)."""
    n = uv.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        xd = (uv[i, 0] - calib[2]) / calib[0]
        yd = (uv[i, 1] - calib[3]) / calib[1]
        xn, yn = _equi_undistort_norm(xd, yd, calib[4], calib[5], calib[6], calib[7])
        out[i, 0] = xn
        out[i, 1] = yn
    return out


@njit(cache=True)
def equi_jacobians(uv_norm, calib):
    """Batched equidistant Jacobians: ``(N,2,2)`` dz/dz_n and ``(N,2,8)`` dz/dzeta."""
    n = uv_norm.shape[0]
    H_dzn = np.empty((n, 2, 2))
    H_dzeta = np.empty((n, 2, 8))
    for i in range(n):
        _equi_jac_fill(uv_norm[i, 0], uv_norm[i, 1], calib, H_dzn[i], H_dzeta[i])
    return H_dzn, H_dzeta


# --------------------------------------------------------------------------------------------
# model-code dispatch (for kernels that serve both models)
# --------------------------------------------------------------------------------------------
@njit(cache=True)
def distort_point(model_code, uvn, calib):
    """Pixel ``(2,)`` of ``uvn`` for ``model_code`` in {MODEL_RADTAN, MODEL_EQUI}."""
    if model_code == MODEL_RADTAN:
        return radtan_distort_point(uvn, calib)
    elif model_code == MODEL_EQUI:
        return equi_distort_point(uvn, calib)
    raise ValueError("cam.kernels.distort_point: unknown model_code (0=radtan, 1=equidistant)")


@njit(cache=True)
def undistort_point(model_code, uv, calib):
    """Normalized point ``(2,)`` of pixel ``uv`` for ``model_code``."""
    if model_code == MODEL_RADTAN:
        return radtan_undistort_point(uv, calib)
    elif model_code == MODEL_EQUI:
        return equi_undistort_point(uv, calib)
    raise ValueError("cam.kernels.undistort_point: unknown model_code (0=radtan, 1=equidistant)")


@njit(cache=True)
def jacobians_point(model_code, uvn, calib):
    """``(dz/dz_n (2,2), dz/dzeta (2,8))`` at ``uvn`` for ``model_code``."""
    if model_code == MODEL_RADTAN:
        return radtan_jacobians_point(uvn, calib)
    elif model_code == MODEL_EQUI:
        return equi_jacobians_point(uvn, calib)
    raise ValueError("cam.kernels.jacobians_point: unknown model_code (0=radtan, 1=equidistant)")
