"""Numba kernels of feature triangulation and inverse-depth refinement.

Inputs are per-feature stacks of the ``M`` observations, all relative to the anchor camera
frame ``{A}`` (seed "3D Feature Triangulation"):

- ``R_AtoCi`` (M,3,3): rotation anchor -> observing camera ``C_i``;
- ``p_AinCi`` (M,3): anchor origin in ``C_i`` (so ``p_FinCi = R_AtoCi p_FinA + p_AinCi``);
- ``uv_norm`` (M,2): undistorted normalized measurements.

Kernels:

- :func:`relative_poses` turns global camera poses ``(R_GtoC, p_CinG)`` into the stacks above;
- :func:`linear_triangulation`: 3-dof linear system ``sum (I - b b^T) p_FinA = sum (I - b b^T)
  p_CiinA`` with the condition number of its 3x3 matrix;
- :func:`linear_triangulation_1d`: depth along the anchor bearing only;
- :func:`inverse_depth_residual_jacobian`, :func:`inverse_depth_cost`: the measurement model
  ``h = R_AtoCi ([alpha, beta, 1] + rho p_AinCi)``, ``z = h[:2] / h[2]`` (``rho = 1 / z_A``);
- :func:`gauss_newton_refine`: Levenberg-Marquardt on ``[alpha, beta, rho]`` (OpenVINS rules);
- :func:`refined_feature_valid`: in front of all cameras, distance limits, baseline ratio;
- :func:`triangulate_batch`: all of the above for many features in one call.

All kernels compile lazily on first call (no signatures) and are cached on disk.
"""
import math

import numpy as np
from numba import njit

# Triangulation modes of triangulate_batch.
MODE_3D = 0
MODE_1D = 1


@njit(cache=True)
def relative_poses(R_GtoC, p_CinG, pose_idx, anchor_pose):
    """Stacks ``(R_AtoCi (M,3,3), p_AinCi (M,3))`` of the poses ``pose_idx`` (M,) relative to
    pose ``anchor_pose``; ``R_GtoC`` (K,3,3) and ``p_CinG`` (K,3) are global camera poses."""
    M = pose_idx.shape[0]
    R_AtoCi = np.empty((M, 3, 3))
    p_AinCi = np.empty((M, 3))
    R_GtoA = R_GtoC[anchor_pose]
    p_AinG = p_CinG[anchor_pose]
    for i in range(M):
        k = pose_idx[i]
        d0 = p_AinG[0] - p_CinG[k, 0]
        d1 = p_AinG[1] - p_CinG[k, 1]
        d2 = p_AinG[2] - p_CinG[k, 2]
        for r in range(3):
            for c in range(3):
                # R_AtoCi = R_GtoCi R_GtoA^T
                R_AtoCi[i, r, c] = (R_GtoC[k, r, 0] * R_GtoA[c, 0] + R_GtoC[k, r, 1] * R_GtoA[c, 1]
                                    + R_GtoC[k, r, 2] * R_GtoA[c, 2])
            # p_AinCi = R_GtoCi (p_AinG - p_CiinG)
            p_AinCi[i, r] = R_GtoC[k, r, 0] * d0 + R_GtoC[k, r, 1] * d1 + R_GtoC[k, r, 2] * d2
    return R_AtoCi, p_AinCi


@njit(cache=True)
def _bearing_in_anchor(R, u, v):
    """Unit bearing ``R^T [u, v, 1] / |.|`` (camera ray expressed in the anchor frame)."""
    b = np.empty(3)
    for r in range(3):
        b[r] = R[0, r] * u + R[1, r] * v + R[2, r]
    n = math.sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2])
    b /= n
    return b


@njit(cache=True)
def _cam_in_anchor(R, p_AinCi):
    """``p_CiinA = -R_AtoCi^T p_AinCi``."""
    out = np.empty(3)
    for r in range(3):
        out[r] = -(R[0, r] * p_AinCi[0] + R[1, r] * p_AinCi[1] + R[2, r] * p_AinCi[2])
    return out


@njit(cache=True)
def linear_triangulation(R_AtoCi, p_AinCi, uv_norm):
    """Linear 3D triangulation in the anchor frame.

    Each observation constrains ``p_FinA`` to its ray ``p_CiinA + z b_i``; projecting with
    ``[b_i]x^T [b_i]x = I - b_i b_i^T`` removes the depth ``z``. Returns ``(p_FinA (3,),
    cond)`` with ``cond`` the condition number of the 3x3 normal matrix (``inf`` and NaN point
    when it is singular).
    """
    A = np.zeros((3, 3))
    rhs = np.zeros(3)
    M = uv_norm.shape[0]
    for i in range(M):
        b = _bearing_in_anchor(R_AtoCi[i], uv_norm[i, 0], uv_norm[i, 1])
        pc = _cam_in_anchor(R_AtoCi[i], p_AinCi[i])
        bp = b[0] * pc[0] + b[1] * pc[1] + b[2] * pc[2]
        for r in range(3):
            for c in range(3):
                A[r, c] -= b[r] * b[c]
            A[r, r] += 1.0
            rhs[r] += pc[r] - b[r] * bp
    w, V = np.linalg.eigh(A)
    p = np.full(3, np.nan)
    w_min = abs(w[0])
    w_max = abs(w[0])
    for k in range(1, 3):
        w_min = min(w_min, abs(w[k]))
        w_max = max(w_max, abs(w[k]))
    if not (w_min > 0.0) or not np.isfinite(w_max):
        return p, np.inf
    cond = w_max / w_min
    # A is symmetric: p = V diag(1/w) V^T rhs
    p[:] = 0.0
    for k in range(3):
        coef = (V[0, k] * rhs[0] + V[1, k] * rhs[1] + V[2, k] * rhs[2]) / w[k]
        for r in range(3):
            p[r] += coef * V[r, k]
    return p, cond


@njit(cache=True)
def linear_triangulation_1d(R_AtoCi, p_AinCi, uv_norm, anchor_idx):
    """Depth-only triangulation along the bearing of observation ``anchor_idx``.

    With ``p_FinA = d b_A``, every other ray gives ``[b_i]x b_A d = [b_i]x p_CiinA``; the scalar
    least squares is ``d = sum a_i.(b_i x p_CiinA) / sum a_i.a_i`` with ``a_i = b_i x b_A``.
    Returns ``(p_FinA (3,), A)`` where ``A = sum |a_i|^2`` (zero when no parallax).
    """
    bA = _bearing_in_anchor(R_AtoCi[anchor_idx], uv_norm[anchor_idx, 0], uv_norm[anchor_idx, 1])
    A = 0.0
    rhs = 0.0
    M = uv_norm.shape[0]
    for i in range(M):
        if i == anchor_idx:
            continue
        b = _bearing_in_anchor(R_AtoCi[i], uv_norm[i, 0], uv_norm[i, 1])
        pc = _cam_in_anchor(R_AtoCi[i], p_AinCi[i])
        a0 = b[1] * bA[2] - b[2] * bA[1]
        a1 = b[2] * bA[0] - b[0] * bA[2]
        a2 = b[0] * bA[1] - b[1] * bA[0]
        c0 = b[1] * pc[2] - b[2] * pc[1]
        c1 = b[2] * pc[0] - b[0] * pc[2]
        c2 = b[0] * pc[1] - b[1] * pc[0]
        A += a0 * a0 + a1 * a1 + a2 * a2
        rhs += a0 * c0 + a1 * c1 + a2 * c2
    p = np.full(3, np.nan)
    if A > 0.0:
        depth = rhs / A
        for r in range(3):
            p[r] = depth * bA[r]
    return p, A


@njit(cache=True)
def _project_inverse_depth(R, p, alpha, beta, rho, J):
    """``h = R [alpha, beta, 1] + rho p``; fills ``J`` (2,3) = d(h[:2]/h[2])/d[alpha,beta,rho]
    and returns ``(h1, h2, h3)``."""
    h1 = R[0, 0] * alpha + R[0, 1] * beta + R[0, 2] + rho * p[0]
    h2 = R[1, 0] * alpha + R[1, 1] * beta + R[1, 2] + rho * p[1]
    h3 = R[2, 0] * alpha + R[2, 1] * beta + R[2, 2] + rho * p[2]
    inv3 = 1.0 / h3
    inv33 = inv3 * inv3
    J[0, 0] = (R[0, 0] * h3 - h1 * R[2, 0]) * inv33
    J[0, 1] = (R[0, 1] * h3 - h1 * R[2, 1]) * inv33
    J[0, 2] = (p[0] * h3 - h1 * p[2]) * inv33
    J[1, 0] = (R[1, 0] * h3 - h2 * R[2, 0]) * inv33
    J[1, 1] = (R[1, 1] * h3 - h2 * R[2, 1]) * inv33
    J[1, 2] = (p[1] * h3 - h2 * p[2]) * inv33
    return h1, h2, h3


@njit(cache=True)
def inverse_depth_residual_jacobian(R_AtoCi, p_AinCi, uv_norm, x):
    """Residuals ``z - h(x)`` (2M,) and Jacobian ``dh/dx`` (2M,3) at ``x = [alpha, beta, rho]``."""
    M = uv_norm.shape[0]
    res = np.empty(2 * M)
    H = np.empty((2 * M, 3))
    J = np.empty((2, 3))
    for i in range(M):
        h1, h2, h3 = _project_inverse_depth(R_AtoCi[i], p_AinCi[i], x[0], x[1], x[2], J)
        res[2 * i] = uv_norm[i, 0] - h1 / h3
        res[2 * i + 1] = uv_norm[i, 1] - h2 / h3
        for c in range(3):
            H[2 * i, c] = J[0, c]
            H[2 * i + 1, c] = J[1, c]
    return res, H


@njit(cache=True)
def inverse_depth_cost(R_AtoCi, p_AinCi, uv_norm, alpha, beta, rho):
    """Sum of squared normalized-coordinate residuals at ``[alpha, beta, rho]``."""
    cost = 0.0
    M = uv_norm.shape[0]
    for i in range(M):
        R = R_AtoCi[i]
        p = p_AinCi[i]
        h1 = R[0, 0] * alpha + R[0, 1] * beta + R[0, 2] + rho * p[0]
        h2 = R[1, 0] * alpha + R[1, 1] * beta + R[1, 2] + rho * p[1]
        h3 = R[2, 0] * alpha + R[2, 1] * beta + R[2, 2] + rho * p[2]
        r1 = uv_norm[i, 0] - h1 / h3
        r2 = uv_norm[i, 1] - h2 / h3
        cost += r1 * r1 + r2 * r2
    return cost


@njit(cache=True)
def _normal_equations(R_AtoCi, p_AinCi, uv_norm, alpha, beta, rho, Hess, grad):
    """Fills ``Hess = H^T H`` and ``grad = H^T (z - h)``."""
    J = np.empty((2, 3))
    Hess[:, :] = 0.0
    grad[:] = 0.0
    M = uv_norm.shape[0]
    for i in range(M):
        h1, h2, h3 = _project_inverse_depth(R_AtoCi[i], p_AinCi[i], alpha, beta, rho, J)
        r1 = uv_norm[i, 0] - h1 / h3
        r2 = uv_norm[i, 1] - h2 / h3
        for a in range(3):
            grad[a] += J[0, a] * r1 + J[1, a] * r2
            for c in range(3):
                Hess[a, c] += J[0, a] * J[0, c] + J[1, a] * J[1, c]


@njit(cache=True)
def _solve_spd3(A, b, x):
    """Cholesky solve of a 3x3 symmetric positive definite system; False if not SPD."""
    l00 = A[0, 0]
    if not (l00 > 0.0):
        return False
    l00 = math.sqrt(l00)
    l10 = A[1, 0] / l00
    l20 = A[2, 0] / l00
    d11 = A[1, 1] - l10 * l10
    if not (d11 > 0.0):
        return False
    l11 = math.sqrt(d11)
    l21 = (A[2, 1] - l20 * l10) / l11
    d22 = A[2, 2] - l20 * l20 - l21 * l21
    if not (d22 > 0.0):
        return False
    l22 = math.sqrt(d22)
    y0 = b[0] / l00
    y1 = (b[1] - l10 * y0) / l11
    y2 = (b[2] - l20 * y0 - l21 * y1) / l22
    x[2] = y2 / l22
    x[1] = (y1 - l21 * x[2]) / l11
    x[0] = (y0 - l10 * x[1] - l20 * x[2]) / l00
    return np.isfinite(x[0]) and np.isfinite(x[1]) and np.isfinite(x[2])


@njit(cache=True)
def gauss_newton_refine(R_AtoCi, p_AinCi, uv_norm, p_FinA0, init_lamda, max_lamda, lam_mult,
                        min_dx, min_dcost, max_runs):
    """Levenberg-Marquardt refinement of ``p_FinA`` in inverse depth ``[alpha, beta, rho]``.

    Damping multiplies the Hessian diagonal by ``1 + lambda``; a step is accepted when the cost
    does not increase (then ``lambda /= lam_mult``), otherwise ``lambda *= lam_mult``. Stops
    after ``max_runs`` accepted steps, when ``lambda >= max_lamda``, when ``|dx| <= min_dx`` or
    when the relative cost decrease of an accepted step is below ``min_dcost``.
    Returns ``(p_FinA (3,), cost, accepted_steps)``.
    """
    alpha = p_FinA0[0] / p_FinA0[2]
    beta = p_FinA0[1] / p_FinA0[2]
    rho = 1.0 / p_FinA0[2]
    lam = init_lamda
    eps = 1e4
    runs = 0
    recompute = True
    Hess = np.zeros((3, 3))
    grad = np.zeros(3)
    Hl = np.empty((3, 3))
    dx = np.zeros(3)
    cost_old = inverse_depth_cost(R_AtoCi, p_AinCi, uv_norm, alpha, beta, rho)
    while runs < max_runs and lam < max_lamda and eps > min_dx:
        if recompute:
            _normal_equations(R_AtoCi, p_AinCi, uv_norm, alpha, beta, rho, Hess, grad)
        for r in range(3):
            for c in range(3):
                Hl[r, c] = Hess[r, c]
            Hl[r, r] *= 1.0 + lam
        if not _solve_spd3(Hl, grad, dx):
            recompute = False
            lam *= lam_mult
            continue
        cost = inverse_depth_cost(R_AtoCi, p_AinCi, uv_norm, alpha + dx[0], beta + dx[1],
                                  rho + dx[2])
        # Converged: small relative decrease (written without division so cost_old = 0 works).
        if cost <= cost_old and (cost_old - cost) <= min_dcost * cost_old:
            alpha += dx[0]
            beta += dx[1]
            rho += dx[2]
            cost_old = cost
            break
        if cost <= cost_old:
            recompute = True
            cost_old = cost
            alpha += dx[0]
            beta += dx[1]
            rho += dx[2]
            runs += 1
            lam = lam / lam_mult
            eps = math.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2])
        else:
            recompute = False
            lam = lam * lam_mult
    p = np.empty(3)
    p[0] = alpha / rho
    p[1] = beta / rho
    p[2] = 1.0 / rho
    return p, cost_old, runs


@njit(cache=True)
def refined_feature_valid(R_AtoCi, p_AinCi, p_FinA, min_dist, max_dist, max_baseline):
    """Validity of a refined feature: finite, anchor depth in ``[min_dist, max_dist]``, positive
    depth in every observing camera, and ``|p_FinA| / baseline_max <= max_baseline`` where the
    baseline of a camera is its distance from the anchor-feature ray (tangent-plane part)."""
    if not (np.isfinite(p_FinA[0]) and np.isfinite(p_FinA[1]) and np.isfinite(p_FinA[2])):
        return False
    if p_FinA[2] < min_dist or p_FinA[2] > max_dist:
        return False
    n = math.sqrt(p_FinA[0] * p_FinA[0] + p_FinA[1] * p_FinA[1] + p_FinA[2] * p_FinA[2])
    f0 = p_FinA[0] / n
    f1 = p_FinA[1] / n
    f2 = p_FinA[2] / n
    base_max = 0.0
    M = p_AinCi.shape[0]
    for i in range(M):
        R = R_AtoCi[i]
        depth = R[2, 0] * p_FinA[0] + R[2, 1] * p_FinA[1] + R[2, 2] * p_FinA[2] + p_AinCi[i, 2]
        if not (depth > 0.0):
            return False
        pc = _cam_in_anchor(R, p_AinCi[i])
        along = f0 * pc[0] + f1 * pc[1] + f2 * pc[2]
        t0 = pc[0] - along * f0
        t1 = pc[1] - along * f1
        t2 = pc[2] - along * f2
        base = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        if base > base_max:
            base_max = base
    if not (base_max > 0.0):
        return False
    return n / base_max <= max_baseline


@njit(cache=True)
def triangulate_batch(R_GtoC, p_CinG, pose_idx, uv_norm, offsets, anchor_meas, mode, refine,
                      max_cond_number, min_dist, max_dist, max_baseline, init_lamda, max_lamda,
                      lam_mult, min_dx, min_dcost, max_runs):
    """Triangulates (and optionally refines) ``F`` features in one call.

    ``R_GtoC`` (K,3,3), ``p_CinG`` (K,3): clone camera poses; measurement ``j`` of the stack is
    seen from pose ``pose_idx[j]`` at ``uv_norm[j]``; feature ``f`` owns measurements
    ``offsets[f]:offsets[f+1]`` and is anchored at measurement ``anchor_meas[f]`` (global index).
    ``mode`` is :data:`MODE_3D` or :data:`MODE_1D`. Returns ``(p_FinA (F,3), p_FinG (F,3),
    success (F,))``; failed rows are NaN.
    """
    F = offsets.shape[0] - 1
    out_A = np.full((F, 3), np.nan)
    out_G = np.full((F, 3), np.nan)
    success = np.zeros(F, dtype=np.bool_)
    for f in range(F):
        s = offsets[f]
        e = offsets[f + 1]
        if e - s < 2:
            continue
        a = pose_idx[anchor_meas[f]]
        R_AtoCi, p_AinCi = relative_poses(R_GtoC, p_CinG, pose_idx[s:e], a)
        uvn = uv_norm[s:e]
        if mode == MODE_1D:
            p, A1 = linear_triangulation_1d(R_AtoCi, p_AinCi, uvn, anchor_meas[f] - s)
            ok = A1 > 0.0
        else:
            p, cond = linear_triangulation(R_AtoCi, p_AinCi, uvn)
            ok = abs(cond) <= max_cond_number
        ok = ok and np.isfinite(p[0]) and np.isfinite(p[1]) and np.isfinite(p[2])
        ok = ok and p[2] >= min_dist and p[2] <= max_dist
        if not ok:
            continue
        if refine:
            p, _cost, _runs = gauss_newton_refine(R_AtoCi, p_AinCi, uvn, p, init_lamda,
                                                  max_lamda, lam_mult, min_dx, min_dcost,
                                                  max_runs)
            if not refined_feature_valid(R_AtoCi, p_AinCi, p, min_dist, max_dist, max_baseline):
                continue
        for r in range(3):
            out_A[f, r] = p[r]
            # p_FinG = R_GtoA^T p_FinA + p_AinG
            out_G[f, r] = (R_GtoC[a, 0, r] * p[0] + R_GtoC[a, 1, r] * p[1]
                           + R_GtoC[a, 2, r] * p[2] + p_CinG[a, r])
        success[f] = True
    return out_A, out_G, success
