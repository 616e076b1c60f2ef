"""Numba kernels of the simulator: SE(3) cubic B-spline evaluation, pose resampling, and the
projection of the feature map into a camera.

All kernels compile lazily on first call (no signatures) and are cached on disk.

B-spline (seed, "Visual-Inertial Simulator"): for ``t`` in ``[t_i, t_{i+1})`` with
``u = (t - t_i) / dt`` and the four control poses ``T_{i-1}, T_i, T_{i+1}, T_{i+2}``,

    T(u) = T_{i-1} A_0 A_1 A_2,   A_j = exp(B_j(u) Omega_j),   Omega_j = log(T_{i-1+j}^-1 T_{i+j})

with the cumulative basis ``B_0 = (5 + 3u - 3u^2 + u^3)/6``, ``B_1 = (1 + 3u + 3u^2 - 2u^3)/6``,
``B_2 = u^3/6``. Since ``exp(B Omega^)`` commutes with ``Omega^``,
``dA/dt = A Omega^ dB/dt`` and ``d2A/dt2 = A (Omega^ d2B/dt2 + Omega^2 (dB/dt)^2)``.
"""
import math

import numpy as np
from numba import njit

from ..utils.quat_ops import exp_so3, log_se3, log_so3
from ..cam.kernels import distort_point


@njit(cache=True)
def _hat_se3(xi):
    """4x4 twist matrix of ``[w, u]`` (``exp`` of it is :func:`exp_se3`)."""
    H = np.zeros((4, 4))
    H[0, 1] = -xi[2]
    H[0, 2] = xi[1]
    H[1, 0] = xi[2]
    H[1, 2] = -xi[0]
    H[2, 0] = -xi[1]
    H[2, 1] = xi[0]
    H[0, 3] = xi[3]
    H[1, 3] = xi[4]
    H[2, 3] = xi[5]
    return H


@njit(cache=True)
def _inv_se3(T):
    out = np.eye(4)
    Rt = T[0:3, 0:3].T.copy()
    out[0:3, 0:3] = Rt
    out[0:3, 3] = -(Rt @ T[0:3, 3].copy())
    return out


@njit(cache=True)
def bspline_segment_twists(ctrl_T):
    """``Omega_k = log(T_k^-1 T_{k+1})`` for consecutive control poses: ``(N,4,4) -> (N-1,6)``."""
    n = ctrl_T.shape[0]
    out = np.empty((n - 1, 6))
    for k in range(n - 1):
        rel = _inv_se3(ctrl_T[k]) @ ctrl_T[k + 1]
        out[k] = log_se3(rel)
    return out


@njit(cache=True)
def resample_poses(traj_t, traj_R, traj_p, ctrl_t):
    """Poses of a trajectory at the times ``ctrl_t`` (inside ``[traj_t[0], traj_t[-1]]``).

    Between two bounding samples the rotation follows the geodesic
    ``R_k exp(lambda log(R_k^T R_{k+1}))`` and the position is linear. Returns ``(M,4,4)``
    body-in-global poses ``[R_ItoG | p_IinG]``.
    """
    m = ctrl_t.shape[0]
    n = traj_t.shape[0]
    out = np.zeros((m, 4, 4))
    k = 0
    for j in range(m):
        t = ctrl_t[j]
        while k < n - 2 and traj_t[k + 1] < t:
            k += 1
        lam = (t - traj_t[k]) / (traj_t[k + 1] - traj_t[k])
        if lam < 0.0:
            lam = 0.0
        elif lam > 1.0:
            lam = 1.0
        R0 = traj_R[k]
        R1 = traj_R[k + 1]
        dR = log_so3(R0.T @ R1)
        out[j, 0:3, 0:3] = R0 @ exp_so3(lam * dR)
        out[j, 0:3, 3] = (1.0 - lam) * traj_p[k] + lam * traj_p[k + 1]
        out[j, 3, 3] = 1.0
    return out


@njit(cache=True)
def _exp_se3_precise(xi):
    """SE(3) exponential of ``[w, u]`` with coefficients free of cancellation at small angles.

    ``(1 - cos t)/t^2`` is formed as ``2 sin^2(t/2)/t^2`` and ``(t - sin t)/t^3`` by its series
    below 0.05 rad: the spline's second time derivative by finite differences needs positions
    accurate to ~1e-15 relative, which the plain forms lose for the tiny fractional twists
    ``B_2(u) Omega`` near the start of a segment.
    """
    w0, w1, w2 = xi[0], xi[1], xi[2]
    t2 = w0 * w0 + w1 * w1 + w2 * w2
    t = math.sqrt(t2)
    if t < 1e-8:
        a = 1.0 - t2 / 6.0
        b = 0.5 - t2 / 24.0
        c = 1.0 / 6.0 - t2 / 120.0
    else:
        a = math.sin(t) / t
        h = math.sin(0.5 * t) / t
        b = 2.0 * h * h
        if t < 0.05:
            c = 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0 - t2 * t2 * t2 / 362880.0
        else:
            c = (t - math.sin(t)) / (t2 * t)
    W = np.zeros((3, 3))
    W[0, 1] = -w2
    W[0, 2] = w1
    W[1, 0] = w2
    W[1, 2] = -w0
    W[2, 0] = -w1
    W[2, 1] = w0
    W2 = W @ W
    T = np.eye(4)
    for r in range(3):
        for q in range(3):
            eye = 1.0 if r == q else 0.0
            T[r, q] = eye + a * W[r, q] + b * W2[r, q]
    for r in range(3):
        acc = 0.0
        for q in range(3):
            eye = 1.0 if r == q else 0.0
            acc += (eye + b * W[r, q] + c * W2[r, q]) * xi[3 + q]
        T[r, 3] = acc
    return T


@njit(cache=True)
def _mm4(A, B, out):
    """``out = A @ B`` for 4x4 matrices (small explicit loop: no BLAS call overhead)."""
    for r in range(4):
        a0 = A[r, 0]
        a1 = A[r, 1]
        a2 = A[r, 2]
        a3 = A[r, 3]
        for c in range(4):
            out[r, c] = a0 * B[0, c] + a1 * B[1, c] + a2 * B[2, c] + a3 * B[3, c]


@njit(cache=True)
def _triple(A, B, C, tmp, out):
    """``out = A @ B @ C`` (4x4)."""
    _mm4(A, B, tmp)
    _mm4(tmp, C, out)


@njit(cache=True)
def bspline_eval(ctrl_T, twists, t0, dt, times, R_out, p_out, w_out, v_out, alpha_out, a_out):
    """Evaluate the spline at ``times`` (absolute; control pose ``k`` is at ``t0 + k dt``).

    Fills ``R_out (M,3,3)`` = R_ItoG, ``p_out`` = p_IinG, ``w_out`` = body angular velocity
    (IMU frame), ``v_out`` = velocity in G, ``alpha_out`` = body angular acceleration, ``a_out``
    = acceleration in G. The caller guarantees ``t0 + dt <= t <= t0 + (N-2) dt``.
    """
    n = ctrl_T.shape[0]
    inv_dt = 1.0 / dt
    B = np.empty(3)
    dB = np.empty(3)
    ddB = np.empty(3)
    A = np.empty((3, 4, 4))
    dA = np.empty((3, 4, 4))
    ddA = np.empty((3, 4, 4))
    H = np.empty((4, 4))
    HH = np.empty((4, 4))
    tmp = np.empty((4, 4))
    tmp2 = np.empty((4, 4))
    S = np.empty((4, 4))
    dS = np.empty((4, 4))
    ddS = np.empty((4, 4))
    T = np.empty((4, 4))
    dT = np.empty((4, 4))
    ddT = np.empty((4, 4))
    xi = np.empty(6)
    for m in range(times.shape[0]):
        s = (times[m] - t0) * inv_dt
        i = int(math.floor(s))
        if i < 1:
            i = 1
        if i > n - 3:
            i = n - 3
        u = s - i
        u2 = u * u
        u3 = u2 * u
        B[0] = (5.0 + 3.0 * u - 3.0 * u2 + u3) / 6.0
        B[1] = (1.0 + 3.0 * u + 3.0 * u2 - 2.0 * u3) / 6.0
        B[2] = u3 / 6.0
        dB[0] = (3.0 - 6.0 * u + 3.0 * u2) / 6.0 * inv_dt
        dB[1] = (3.0 + 6.0 * u - 6.0 * u2) / 6.0 * inv_dt
        dB[2] = 0.5 * u2 * inv_dt
        ddB[0] = (u - 1.0) * inv_dt * inv_dt
        ddB[1] = (1.0 - 2.0 * u) * inv_dt * inv_dt
        ddB[2] = u * inv_dt * inv_dt
        for j in range(3):
            for c in range(6):
                xi[c] = twists[i - 1 + j, c]
            H[:, :] = _hat_se3(xi)
            _mm4(H, H, HH)
            A[j] = _exp_se3_precise(B[j] * xi)
            _mm4(A[j], H, tmp)
            for r in range(4):
                for c in range(4):
                    dA[j, r, c] = tmp[r, c] * dB[j]
                    tmp2[r, c] = H[r, c] * ddB[j] + HH[r, c] * (dB[j] * dB[j])
            _mm4(A[j], tmp2, ddA[j])
        # S = A0 A1 A2 and its first two time derivatives (product rule).
        _triple(A[0], A[1], A[2], tmp, S)
        _triple(dA[0], A[1], A[2], tmp, dS)
        _triple(A[0], dA[1], A[2], tmp, tmp2)
        dS += tmp2
        _triple(A[0], A[1], dA[2], tmp, tmp2)
        dS += tmp2
        _triple(ddA[0], A[1], A[2], tmp, ddS)
        _triple(A[0], ddA[1], A[2], tmp, tmp2)
        ddS += tmp2
        _triple(A[0], A[1], ddA[2], tmp, tmp2)
        ddS += tmp2
        _triple(dA[0], dA[1], A[2], tmp, tmp2)
        ddS += 2.0 * tmp2
        _triple(dA[0], A[1], dA[2], tmp, tmp2)
        ddS += 2.0 * tmp2
        _triple(A[0], dA[1], dA[2], tmp, tmp2)
        ddS += 2.0 * tmp2
        T0 = ctrl_T[i - 1]
        _mm4(T0, S, T)
        _mm4(T0, dS, dT)
        _mm4(T0, ddS, ddT)
        for r in range(3):
            p_out[m, r] = T[r, 3]
            v_out[m, r] = dT[r, 3]
            a_out[m, r] = ddT[r, 3]
            for c in range(3):
                R_out[m, r, c] = T[r, c]
        # w = vee(R^T dR); alpha = vee(R^T ddR) (d/dt(R^T dR) = dR^T dR + R^T ddR, the first
        # term is symmetric and vee drops it).
        for r in range(3):
            for c in range(3):
                acc1 = 0.0
                acc2 = 0.0
                for q in range(3):
                    acc1 += T[q, r] * dT[q, c]
                    acc2 += T[q, r] * ddT[q, c]
                tmp[r, c] = acc1
                tmp2[r, c] = acc2
        w_out[m, 0] = 0.5 * (tmp[2, 1] - tmp[1, 2])
        w_out[m, 1] = 0.5 * (tmp[0, 2] - tmp[2, 0])
        w_out[m, 2] = 0.5 * (tmp[1, 0] - tmp[0, 1])
        alpha_out[m, 0] = 0.5 * (tmp2[2, 1] - tmp2[1, 2])
        alpha_out[m, 1] = 0.5 * (tmp2[0, 2] - tmp2[2, 0])
        alpha_out[m, 2] = 0.5 * (tmp2[1, 0] - tmp2[0, 1])


@njit(cache=True)
def project_map(R_GtoI, p_IinG, R_ItoC, p_IinC, points, model_code, calib, width, height,
                min_depth, max_depth, max_norm_radius, uv_out):
    """Project the map points ``(K,3)`` (global frame) into one camera.

    A point is kept if it is in front (``min_depth <= z <= max_depth``), inside the field of view
    (normalized radius ``<= max_norm_radius``, which also rejects rays where a radtan polynomial
    folds back into the image) and its raw pixel is in ``[0, width) x [0, height)``.
    Fills ``uv_out (K,2)`` for kept points and returns the boolean mask.
    """
    k = points.shape[0]
    mask = np.zeros(k, dtype=np.bool_)
    R_GtoC = R_ItoC @ R_GtoI
    uvn = np.empty(2)
    for j in range(k):
        dx = points[j, 0] - p_IinG[0]
        dy = points[j, 1] - p_IinG[1]
        dz = points[j, 2] - p_IinG[2]
        zc = R_GtoC[2, 0] * dx + R_GtoC[2, 1] * dy + R_GtoC[2, 2] * dz + p_IinC[2]
        if zc < min_depth or zc > max_depth:
            continue
        xc = R_GtoC[0, 0] * dx + R_GtoC[0, 1] * dy + R_GtoC[0, 2] * dz + p_IinC[0]
        yc = R_GtoC[1, 0] * dx + R_GtoC[1, 1] * dy + R_GtoC[1, 2] * dz + p_IinC[1]
        uvn[0] = xc / zc
        uvn[1] = yc / zc
        if uvn[0] * uvn[0] + uvn[1] * uvn[1] > max_norm_radius * max_norm_radius:
            continue
        uv = distort_point(model_code, uvn, calib)
        if not (uv[0] >= 0.0 and uv[0] < width and uv[1] >= 0.0 and uv[1] < height):
            continue
        uv_out[j, 0] = uv[0]
        uv_out[j, 1] = uv[1]
        mask[j] = True
    return mask


@njit(cache=True)
def count_visible(R_GtoI, p_IinG, R_ItoC, p_IinC, points, model_code, calib, width, height,
                  min_depth, max_depth, max_norm_radius):
    """Number of map points :func:`project_map` would keep (no output arrays)."""
    uv_tmp = np.empty((points.shape[0], 2))
    mask = project_map(R_GtoI, p_IinG, R_ItoC, p_IinC, points, model_code, calib, width, height,
                       min_depth, max_depth, max_norm_radius, uv_tmp)
    return int(mask.sum())


@njit(cache=True)
def bspline_knot_poses(ctrl_T):
    """Spline pose at the control times ``t_1 .. t_{N-2}``: ``(N,4,4) -> (N-2,4,4)``.

    At ``u = 0`` the basis is ``(1, 5/6, 1/6, 0)``, so ``S(t_i) = C_{i-1} exp(5/6 Omega_{i-1})
    exp(1/6 Omega_i)`` (the last knot ``t_{N-2}``, reached with ``u = 1`` of the last segment,
    gives the same expression).
    """
    n = ctrl_T.shape[0]
    twists = bspline_segment_twists(ctrl_T)
    out = np.empty((n - 2, 4, 4))
    tmp = np.empty((4, 4))
    for i in range(1, n - 1):
        A0 = _exp_se3_precise((5.0 / 6.0) * twists[i - 1])
        A1 = _exp_se3_precise((1.0 / 6.0) * twists[i])
        _triple(ctrl_T[i - 1], A0, A1, tmp, out[i - 1])
    return out


@njit(cache=True)
def bspline_fit_interpolating(sample_T, max_iter, tol_rot, tol_pos):
    """Control poses whose spline passes through ``sample_T[1:-1]`` at the control times.

    ``sample_T (N,4,4)`` are the uniformly resampled trajectory poses. The end control poses
    stay ``C_0 = T_0``, ``C_{N-1} = T_{N-1}`` (the spline is not evaluated before ``t_1`` or
    after ``t_{N-2}``); the interior ones solve ``S(t_i) = T_i``, ``i = 1..N-2``.

    Quasi-Newton on SE(3): residual ``r_i = [log(R_S^T R_T), p_T - p_S]`` and a step from the
    Euclidean spline's knot equation ``(d_{i-1} + 4 d_i + d_{i+1}) / 6 = r_i`` (tridiagonal,
    Thomas algorithm), applied as ``R_C <- R_C exp(d_rot)``, ``p_C <- p_C + d_pos``. The step is
    exact for a linear spline, so the error contracts by a factor of order the per-period
    rotation each iteration.

    Returns ``(ctrl_T, iterations, max_rot_residual [rad], max_pos_residual [m])``; the caller
    checks the residuals against the tolerances (``iterations == max_iter`` if not reached, the
    residuals are then those of the last iterate, possibly non-finite if it diverged).
    """
    n = sample_T.shape[0]
    ctrl = sample_T.copy()
    m = n - 2
    # Thomas factors of tridiag(1, 4, 1) (constant matrix: computed once).
    cp = np.empty(m)
    denom = np.empty(m)
    denom[0] = 4.0
    cp[0] = 1.0 / 4.0
    for j in range(1, m):
        denom[j] = 4.0 - cp[j - 1]
        cp[j] = 1.0 / denom[j]
    res = np.empty((m, 6))
    step = np.empty((m, 6))
    dR = np.empty((3, 3))
    err_rot = np.inf
    err_pos = np.inf
    it = 0
    while True:
        S = bspline_knot_poses(ctrl)
        err_rot = 0.0
        err_pos = 0.0
        for j in range(m):
            T = sample_T[j + 1]
            for r in range(3):
                for c in range(3):
                    dR[r, c] = S[j, 0, r] * T[0, c] + S[j, 1, r] * T[1, c] + S[j, 2, r] * T[2, c]
            e = log_so3(dR)
            for c in range(3):
                res[j, c] = e[c]
                res[j, 3 + c] = T[c, 3] - S[j, c, 3]
            er = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
            ep = math.sqrt(res[j, 3] ** 2 + res[j, 4] ** 2 + res[j, 5] ** 2)
            # "not <=" so that NaN counts as failure.
            if not er <= err_rot:
                err_rot = er
            if not ep <= err_pos:
                err_pos = ep
        if (err_rot <= tol_rot and err_pos <= tol_pos) or it >= max_iter:
            break
        if not (err_rot < 1e3 and err_pos < 1e12):
            break  # diverged
        it += 1
        # Solve tridiag(1,4,1) step = 6 res.
        for c in range(6):
            step[0, c] = 6.0 * res[0, c] / denom[0]
        for j in range(1, m):
            for c in range(6):
                step[j, c] = (6.0 * res[j, c] - step[j - 1, c]) / denom[j]
        for j in range(m - 2, -1, -1):
            for c in range(6):
                step[j, c] -= cp[j] * step[j + 1, c]
        for j in range(m):
            E = exp_so3(step[j, 0:3].copy())
            for r in range(3):
                c0 = ctrl[j + 1, r, 0]
                c1 = ctrl[j + 1, r, 1]
                c2 = ctrl[j + 1, r, 2]
                for c in range(3):
                    ctrl[j + 1, r, c] = c0 * E[0, c] + c1 * E[1, c] + c2 * E[2, c]
                ctrl[j + 1, r, 3] += step[j, 3 + r]
    return ctrl, it, err_rot, err_pos
