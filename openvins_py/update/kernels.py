"""Numerical kernels of the updaters: nullspace projection, compression, chi2, ZUPT Jacobian.

- :func:`nullspace_project_inplace`: Givens rotations zero ``H_f`` column by column from the
  bottom (the package's one Givens QR, ``utils.kernels.givens_qr_inplace``); the same rotations
  are applied to ``H_x`` and ``res``; rows ``n_f:`` are then ``Q2^T H_x`` and ``Q2^T res`` (seed: "MSCKF Nullspace
  Projection").
- :func:`measurement_compress_inplace`: the same Givens QR on ``H_x`` itself when it is tall
  (seed: "Measurement Compression"); keeps ``H^T H`` and ``H^T r``.
- :func:`measurement_compress_householder_inplace`: the same compression by Householder
  reflections (rows in staircase order), faster on the stacked MSCKF system.
- :func:`msckf_features_stack`: Jacobian, nullspace projection and chi2 gate of many
  features in one call; stacks the accepted rows.
- :func:`slam_landmarks_stack`: the same for SLAM landmarks in the state (Jacobians at
  FEJ, single-depth bearing projection, chi2 gate, columns ``[window | landmarks]``).
- :func:`chi2_distance`: the Mahalanobis distance ``r^T (H P H^T + sigma^2 I)^-1 r`` of the
  chi2 gate (compared with ``mult * chi2_threshold(dof)``).
- :func:`zupt_jacobian_kernel`: the synthetic zero-acceleration / zero-angular-velocity
  measurement (seed: "Zero Velocity Update"), optionally with velocity rows.

All kernels compile lazily on first call and are cached on disk.
"""
import math

import numpy as np
from numba import njit

from ..utils.kernels import givens_qr_inplace, mat_mat
from .jacobians import feature_jacobian_kernel
from .representations import (anchor_point_from_global, global_from_lambda, lambda_from_global,
                              rep_size, representation_jacobians)

# Per-feature outcome of :func:`msckf_features_stack`.
FEATURE_USED = 0
FEATURE_CHI2_REJECTED = 1
FEATURE_SKIPPED = 2  # fewer than two observations, a point behind a camera, or no rows left
FEATURE_REPROJ_REJECTED = 3  # msckf_features_gate: the track does not fit its triangulated point


@njit(cache=True)
def nullspace_project_inplace(H_f, H_x, res):
    """Project ``res = H_x dx + H_f df + n`` onto the left nullspace of ``H_f`` (in place).

    ``H_f (m, n_f)``, ``H_x (m, n_x)``, ``res (m,)`` (C-contiguous float64, modified).
    Returns ``(H_x[n_f:], res[n_f:])`` (views): ``Q2^T H_x`` and ``Q2^T res`` with
    ``m - n_f`` rows; afterwards ``H_f[n_f:]`` is zero (to rounding) and ``H_f[:n_f]`` is R1.
    The rotations are the Givens QR of ``H_f`` (``utils.kernels.givens_qr_inplace``).
    """
    m = H_f.shape[0]
    n_f = H_f.shape[1]
    if m < n_f:
        raise ValueError("update.kernels.nullspace_project_inplace: H_f has fewer rows than "
                         "columns (not enough observations for this feature)")
    givens_qr_inplace(H_f, H_x, res)
    return H_x[n_f:], res[n_f:]


@njit(cache=True)
def measurement_compress_inplace(H_x, res):
    """Compress a tall system with a Givens QR of ``H_x`` (in place).

    ``H_x (m, n)``, ``res (m,)``. If ``m > n`` returns ``(H_x[:n], res[:n])`` (views; ``H_x[:n]``
    is upper triangular R1 and ``res[:n] = Q1^T res``), which keep ``H^T H`` and ``H^T res``.
    If ``m <= n`` the inputs are returned unchanged.
    """
    m = H_x.shape[0]
    n = H_x.shape[1]
    if m <= n:
        return H_x[:m], res[:m]
    givens_qr_inplace(H_x, np.empty((m, 0)), res)
    return H_x[:n], res[:n]


@njit(cache=True)
def measurement_compress_householder_inplace(H_x, res):
    """Compress a tall system with a Householder QR of ``H_x`` (in place), same contract as
    :func:`measurement_compress_inplace`: if ``m > n`` returns ``(H_x[:n], res[:n])`` with
    ``H_x[:n]`` upper triangular R1 (non-negative diagonal, as the Givens kernel) and
    ``res[:n] = Q1^T res``; else the inputs unchanged. Keeps ``H^T H`` and ``H^T res``.

    The rows are first put in staircase order (by first non-zero column, stable; a row
    permutation is orthogonal), so reflector ``j`` only spans the rows that reach column
    ``j``: the stacked MSCKF system has one block per feature, non-zero from its oldest
    clone on. Works on the transposed copy ``[H | res]^T`` so every reflector touches
    contiguous memory, four columns at a time.
    """
    m = H_x.shape[0]
    n = H_x.shape[1]
    if m <= n:
        return H_x[:m], res[:m]
    first = np.full(m, n, dtype=np.int64)
    for i in range(m):
        for j in range(n):
            if H_x[i, j] != 0.0:
                first[i] = j
                break
    order = np.argsort(first, kind="mergesort")
    A = np.empty((n + 1, m))
    for ii in range(m):
        i = order[ii]
        for j in range(n):
            A[j, ii] = H_x[i, j]
        A[n, ii] = res[i]
    # reach[j]: number of (sorted) rows whose first non-zero column is <= j
    reach = np.empty(n, dtype=np.int64)
    c = 0
    for j in range(n):
        while c < m and first[order[c]] <= j:
            c += 1
        reach[j] = c
    for j in range(n):
        hi = max(reach[j], j + 1)
        x0 = A[j, j]
        ss = 0.0
        for i in range(j + 1, hi):
            ss += A[j, i] * A[j, i]
        if ss == 0.0:
            continue
        norm = math.sqrt(x0 * x0 + ss)
        alpha = -norm if x0 >= 0.0 else norm
        v0 = x0 - alpha
        A[j, j] = v0
        scale = 1.0 / (alpha * v0)  # -2 / (v^T v)
        k = j + 1
        while k + 3 <= n:
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            s3 = 0.0
            for i in range(j, hi):
                vi = A[j, i]
                s0 += vi * A[k, i]
                s1 += vi * A[k + 1, i]
                s2 += vi * A[k + 2, i]
                s3 += vi * A[k + 3, i]
            s0 *= scale
            s1 *= scale
            s2 *= scale
            s3 *= scale
            for i in range(j, hi):
                vi = A[j, i]
                A[k, i] += s0 * vi
                A[k + 1, i] += s1 * vi
                A[k + 2, i] += s2 * vi
                A[k + 3, i] += s3 * vi
            k += 4
        while k <= n:
            s = 0.0
            for i in range(j, hi):
                s += A[j, i] * A[k, i]
            s *= scale
            for i in range(j, hi):
                A[k, i] += s * A[j, i]
            k += 1
        A[j, j] = alpha
    for j in range(n):
        sg = -1.0 if A[j, j] < 0.0 else 1.0
        for k in range(j):
            H_x[j, k] = 0.0
        for k in range(j, n):
            H_x[j, k] = sg * A[k, j]
        res[j] = sg * A[n, j]
    return H_x[:n], res[:n]


@njit(cache=True)
def _mahalanobis_inplace(S, res):
    """``res^T S^-1 res`` for a symmetric ``S`` (overwritten by its Cholesky factor in the lower
    triangle, then a forward solve); inf if ``S`` is not positive definite."""
    m = S.shape[0]
    for j in range(m):
        d = S[j, j]
        for l in range(j):
            d -= S[j, l] * S[j, l]
        if not (d > 0.0):
            return np.inf
        d = math.sqrt(d)
        S[j, j] = d
        for i in range(j + 1, m):
            s = S[i, j]
            for l in range(j):
                s -= S[i, l] * S[j, l]
            S[i, j] = s / d
    chi2 = 0.0
    y = np.empty(m)
    for i in range(m):
        s = res[i]
        for l in range(i):
            s -= S[i, l] * y[l]
        y[i] = s / S[i, i]
        chi2 += y[i] * y[i]
    return chi2


@njit(cache=True)
def chi2_distance(res, H_x, P_marg, sigma_px_sq):
    """``res^T (H_x P_marg H_x^T + sigma_px_sq I)^-1 res`` by Cholesky (inf if not PD).

    ``res (m,)``, ``H_x (m, n)``, ``P_marg (n, n)`` the marginal covariance of the columns.
    """
    m = H_x.shape[0]
    n = H_x.shape[1]
    HP = np.zeros((m, n))
    for i in range(m):
        for l in range(n):
            h = H_x[i, l]
            if h != 0.0:
                for j in range(n):
                    HP[i, j] += h * P_marg[l, j]
    S = np.empty((m, m))
    for i in range(m):
        for j in range(i + 1):
            s = 0.0
            for l in range(n):
                s += HP[i, l] * H_x[j, l]
            S[i, j] = s
            S[j, i] = s
        S[i, i] += sigma_px_sq
    return _mahalanobis_inplace(S, res)


@njit(cache=True)
def _chi2_gathered(Hc, P, cols, res, sigma_px_sq):
    """``res^T (Hc P[cols, cols] Hc^T + sigma_px_sq I)^-1 res`` for the columns ``cols`` of
    ``P`` that the gathered Jacobian ``Hc`` touches."""
    c = cols.shape[0]
    Pc = np.empty((c, c))
    for a in range(c):
        for b in range(c):
            Pc[a, b] = P[cols[a], cols[b]]
    S = np.dot(np.dot(Hc, Pc), Hc.T)
    for i in range(Hc.shape[0]):
        S[i, i] += sigma_px_sq
    return _mahalanobis_inplace(S, res)


@njit(cache=True)
def _chi2_on_touched_columns(res, H_x, P, sigma_px_sq):
    """``res^T (H_x P H_x^T + sigma_px_sq I)^-1 res`` using only the non-zero columns of
    ``H_x`` (BLAS products on the gathered blocks, then a Cholesky); inf if not PD."""
    m = H_x.shape[0]
    n = H_x.shape[1]
    cols = np.empty(n, dtype=np.int64)
    c = 0
    for j in range(n):
        for i in range(m):
            if H_x[i, j] != 0.0:
                cols[c] = j
                c += 1
                break
    Hc = np.empty((m, c))
    for i in range(m):
        for a in range(c):
            Hc[i, a] = H_x[i, cols[a]]
    return _chi2_gathered(Hc, P, cols[:c], res, sigma_px_sq)


@njit(cache=True)
def msckf_features_stack(rep, lam_all, bearing_all, anchor_clone, anchor_cam,
                         R_GtoI, p_IinG, R_GtoI_lin, p_IinG_lin, zeros_K3,
                         obs_offsets, obs_clone, obs_cam, uv,
                         R_ItoC, p_IinC, calib8, model_codes, calib_extrinsics, calib_intrinsics,
                         P_win, sigma_px_sq, chi2_mult, chi2_thresholds):
    """MSCKF rows of ``F`` features in one call.

    Feature ``f`` has the observations ``obs_offsets[f]:obs_offsets[f+1]`` of ``obs_clone``,
    ``obs_cam`` (window indices) and ``uv`` (raw pixels), the parameters ``lam_all[f]``,
    ``bearing_all[f]``, ``anchor_clone[f]``, ``anchor_cam[f]`` of representation ``rep``; the
    window arrays are those of ``jacobians.feature_jacobian_kernel``. Per feature: Jacobian,
    nullspace projection (:func:`nullspace_project_inplace`), then the gate ``chi2 >
    chi2_mult * chi2_thresholds[dof]`` rejects it (``P_win`` is the covariance of the ``H_x``
    columns, ``chi2_thresholds`` must cover the largest ``dof``). Returns
    ``(H (rows, n_x), res (rows,), status (F,))`` with the accepted rows stacked in feature
    order and ``status`` one of ``FEATURE_USED``, ``FEATURE_CHI2_REJECTED``, ``FEATURE_SKIPPED``.
    (:func:`msckf_features_gate` with the reprojection check off.)
    """
    H, r, status, _, _, _ = msckf_features_gate(
        rep, lam_all, bearing_all, anchor_clone, anchor_cam, R_GtoI, p_IinG, R_GtoI_lin,
        p_IinG_lin, zeros_K3, obs_offsets, obs_clone, obs_cam, uv, R_ItoC, p_IinC, calib8,
        model_codes, calib_extrinsics, calib_intrinsics, P_win, sigma_px_sq, chi2_mult,
        chi2_thresholds, np.inf, np.ones(obs_offsets.shape[0] - 1, dtype=np.bool_))
    return H, r, status


@njit(cache=True)
def msckf_features_gate(rep, lam_all, bearing_all, anchor_clone, anchor_cam,
                        R_GtoI, p_IinG, R_GtoI_lin, p_IinG_lin, zeros_K3,
                        obs_offsets, obs_clone, obs_cam, uv,
                        R_ItoC, p_IinC, calib8, model_codes, calib_extrinsics, calib_intrinsics,
                        P_win, sigma_px_sq, chi2_mult, chi2_thresholds, max_reproj_px, stack):
    """:func:`msckf_features_stack` with the feature-level residual check and the gate's
    figures: a feature whose largest reprojection residual through its triangulated point
    (raw pixels, before the nullspace projection) exceeds ``max_reproj_px`` is
    ``FEATURE_REPROJ_REJECTED`` (its track does not fit one point, whatever the state
    covariance); only features with ``stack[f]`` have their rows stacked (the others get their
    figures and status only). Returns ``(H, res, status, chi2 (F,), dof (F,), reproj (F,))``:
    the Mahalanobis distance and its degrees of freedom (0 where not computed) and the largest
    absolute reprojection residual [px] (NaN where not computed)."""
    F = obs_offsets.shape[0] - 1
    n_f = rep_size(rep)
    n_x = P_win.shape[0]
    max_rows = 0
    for f in range(F):
        m2 = 2 * (obs_offsets[f + 1] - obs_offsets[f])
        if m2 > n_f and stack[f]:
            max_rows += m2 - n_f
    H_all = np.empty((max_rows, n_x))
    r_all = np.empty(max_rows)
    status = np.empty(F, dtype=np.int64)
    chi2_all = np.zeros(F)
    dof_all = np.zeros(F, dtype=np.int64)
    reproj = np.full(F, np.nan)
    row = 0
    for f in range(F):
        a = obs_offsets[f]
        b = obs_offsets[f + 1]
        status[f] = FEATURE_SKIPPED
        if b - a < 2:
            continue
        r, H_f, H_x, ok = feature_jacobian_kernel(
            rep, lam_all[f], bearing_all[f], anchor_clone[f], anchor_cam[f],
            R_GtoI, p_IinG, R_GtoI_lin, p_IinG_lin, zeros_K3, zeros_K3,
            obs_clone[a:b], obs_cam[a:b], uv[a:b], R_ItoC, p_IinC, calib8, model_codes,
            calib_extrinsics, calib_intrinsics, False)
        if not ok:
            continue
        worst = 0.0
        for i in range(r.shape[0]):
            worst = max(worst, abs(r[i]))
        reproj[f] = worst
        Hp, rp = nullspace_project_inplace(H_f, H_x, r)
        m = rp.shape[0]
        if m == 0:
            continue
        if m >= chi2_thresholds.shape[0]:
            raise ValueError("update.kernels.msckf_features_stack: chi2_thresholds too short")
        chi2 = _chi2_on_touched_columns(rp, Hp, P_win, sigma_px_sq)
        chi2_all[f] = chi2
        dof_all[f] = m
        if worst > max_reproj_px:
            status[f] = FEATURE_REPROJ_REJECTED
            continue
        if chi2 > chi2_mult * chi2_thresholds[m]:
            status[f] = FEATURE_CHI2_REJECTED
            continue
        status[f] = FEATURE_USED
        if not stack[f]:
            continue
        for i in range(m):
            for j in range(n_x):
                H_all[row + i, j] = Hp[i, j]
            r_all[row + i] = rp[i]
        row += m
    return H_all[:row], r_all[:row], status, chi2_all, dof_all, reproj


# ---------------------------------------------------------------------------------------------
# zero-velocity update
# ---------------------------------------------------------------------------------------------
@njit(cache=True)
def zupt_jacobian_kernel(R_GtoI, R_GtoI_lin, v_IinG, b_g, b_a, gravity, timestamps, w_m, a_m,
                         sigma_w, sigma_a, with_velocity, replace_accel_with_velocity):
    """Whitened ZUPT residual and Jacobian from the IMU readings of the window.

    For each interval ``i`` (reading ``i``, ``dt = t[i+1] - t[i]``), with ``w = w_m - b_g`` and
    ``a = a_m - b_a`` the synthetic measurements "true w = 0" and "true a = 0" have::

        h_w = w_m - b_g                 dh_w/db_g = -I
        h_a = a_m - b_a - R_GtoI g      dh_a/dtheta = -[R_GtoI g]x, dh_a/db_a = -I

    and, with ``with_velocity``, the integrated constraint "v at t[i+1] = 0"::

        h_v = v_IinG - g dt + R_GtoI^T a dt
        dh_v/dtheta = -R_GtoI^T [a]x dt, dh_v/db_a = -R_GtoI^T dt, dh_v/dv = I

    Residual ``res = 0 - h``. Rows are whitened (OpenVINS): gyro rows by ``sqrt(dt)/sigma_w``,
    accel rows by ``sqrt(dt)/sigma_a``, velocity rows by ``1/(sqrt(dt) sigma_a)``, so the
    measurement noise is ``I`` (times the ZUPT noise multiplier).
    Rows per interval: ``[w (3), a (3)]``; with velocity ``[w, a, v]`` (9), or ``[w, v]`` (6,
    OpenVINS's ``integrated_accel_constraint``) if ``replace_accel_with_velocity``.
    Columns: ``[dtheta (3), b_g (3), b_a (3)]`` plus ``v_IinG (3)`` with velocity.
    ``R_GtoI_lin`` is the linearization (FEJ) rotation for the Jacobians.
    Returns ``(res (m,), H (m, 9 or 12))``.
    """
    n = timestamps.shape[0]
    if n < 2:
        raise ValueError("update.kernels.zupt_jacobian_kernel: need at least two IMU readings")
    use_accel = not (with_velocity and replace_accel_with_velocity)
    rows_per = 3 + (3 if use_accel else 0) + (3 if with_velocity else 0)
    n_cols = 12 if with_velocity else 9
    m = rows_per * (n - 1)
    res = np.zeros(m)
    H = np.zeros((m, n_cols))
    Rg = np.empty(3)
    Rg_lin = np.empty(3)
    for a in range(3):
        Rg[a] = R_GtoI[a, 0] * gravity[0] + R_GtoI[a, 1] * gravity[1] + R_GtoI[a, 2] * gravity[2]
        Rg_lin[a] = (R_GtoI_lin[a, 0] * gravity[0] + R_GtoI_lin[a, 1] * gravity[1]
                     + R_GtoI_lin[a, 2] * gravity[2])
    w_hat = np.empty(3)
    a_hat = np.empty(3)
    for i in range(n - 1):
        dt = timestamps[i + 1] - timestamps[i]
        if not (dt > 0.0):
            raise ValueError("update.kernels.zupt_jacobian_kernel: timestamps must increase")
        for a in range(3):
            w_hat[a] = w_m[i, a] - b_g[a]
            a_hat[a] = a_m[i, a] - b_a[a]
        row = rows_per * i
        wt_w = math.sqrt(dt) / sigma_w
        for a in range(3):
            res[row + a] = -wt_w * w_hat[a]
            H[row + a, 3 + a] = -wt_w
        row += 3
        if use_accel:
            wt_a = math.sqrt(dt) / sigma_a
            for a in range(3):
                res[row + a] = -wt_a * (a_hat[a] - Rg[a])
                H[row + a, 6 + a] = -wt_a
            # -[Rg]x
            H[row + 0, 1] = wt_a * Rg_lin[2]
            H[row + 0, 2] = -wt_a * Rg_lin[1]
            H[row + 1, 0] = -wt_a * Rg_lin[2]
            H[row + 1, 2] = wt_a * Rg_lin[0]
            H[row + 2, 0] = wt_a * Rg_lin[1]
            H[row + 2, 1] = -wt_a * Rg_lin[0]
            row += 3
        if with_velocity:
            wt_v = 1.0 / (math.sqrt(dt) * sigma_a)
            for a in range(3):
                ra = R_GtoI[0, a] * a_hat[0] + R_GtoI[1, a] * a_hat[1] + R_GtoI[2, a] * a_hat[2]
                res[row + a] = -wt_v * (v_IinG[a] - gravity[a] * dt + ra * dt)
                H[row + a, 9 + a] = wt_v
            # -R^T [a]x dt and -R^T dt (R = R_GtoI_lin)
            S0 = (0.0, -a_hat[2], a_hat[1])
            S1 = (a_hat[2], 0.0, -a_hat[0])
            S2 = (-a_hat[1], a_hat[0], 0.0)
            for a in range(3):
                for j in range(3):
                    rs = (R_GtoI_lin[0, a] * S0[j] + R_GtoI_lin[1, a] * S1[j]
                          + R_GtoI_lin[2, a] * S2[j])
                    H[row + a, j] = -wt_v * rs * dt
                    H[row + a, 6 + j] = -wt_v * R_GtoI_lin[j, a] * dt
    return res, H


# ---------------------------------------------------------------------------------------------
# SLAM landmark update
# ---------------------------------------------------------------------------------------------
@njit(cache=True)
def _chi2_window_landmark(res, H_x, H_f, P_big, lm_col, sigma_px_sq):
    """``res^T (H P H^T + sigma_px_sq I)^-1 res`` for ``H = [H_x | H_f]`` whose columns are
    the window (``P_big[:n_x, :n_x]``) and the landmark (``P_big[lm_col:lm_col + n_f]``);
    only the non-zero window columns enter the products. inf if not PD."""
    m = H_x.shape[0]
    n_x = H_x.shape[1]
    n_f = H_f.shape[1]
    cols = np.empty(n_x + n_f, dtype=np.int64)
    c = 0
    for j in range(n_x):
        for i in range(m):
            if H_x[i, j] != 0.0:
                cols[c] = j
                c += 1
                break
    n_w = c
    for j in range(n_f):
        cols[c] = lm_col + j
        c += 1
    Hc = np.empty((m, c))
    for i in range(m):
        for a in range(n_w):
            Hc[i, a] = H_x[i, cols[a]]
        for j in range(n_f):
            Hc[i, n_w + j] = H_f[i, j]
    return _chi2_gathered(Hc, P_big, cols[:c], res, sigma_px_sq)


@njit(cache=True)
def slam_landmarks_stack(reps, lam_all, lam_lin_all, bearing_all, anchor_clone, anchor_cam,
                         R_GtoI, p_IinG, R_GtoI_lin, p_IinG_lin, relinearize, zeros_K3,
                         obs_offsets, obs_clone, obs_cam, uv,
                         R_ItoC, p_IinC, calib8, model_codes, calib_extrinsics, calib_intrinsics,
                         P_big, lm_cols, sigma_px_sq, chi2_mult, chi2_thresholds):
    """EKF rows of ``L`` SLAM landmarks (already in the state) in one call.

    Landmark ``l`` has the state representation ``reps[l]`` with ``lam_all[l, :rep_size]``
    (value) and ``lam_lin_all[l]`` (linearization value), observations
    ``obs_offsets[l]:obs_offsets[l+1]`` and anchor ``anchor_clone[l]`` / ``anchor_cam[l]``.
    A single depth (``ANCHORED_INVERSE_DEPTH_SINGLE``) is passed as its MSCKF inverse depth
    (3 values) with the fixed unit ``bearing_all[l]``; its bearing columns are projected out
    (``2M - 2`` rows, only ``rho`` in the state). The residual is at the current window, the
    Jacobians at ``R_GtoI_lin`` / ``p_IinG_lin`` and ``lam_lin_all`` if ``relinearize``.
    The gate uses ``P_big`` (covariance of ``[window columns | landmark columns]``, landmark
    ``l`` at ``lm_cols[l]``) and rejects ``not chi2 < chi2_mult[l] * chi2_thresholds[dof]``.

    With ``relinearize``, an anchored landmark's linearization value is computed here, from
    its value (``lam_lin_all`` is ignored for it): the estimate's global point expressed in the
    first-estimate anchor (:func:`~openvins_py.update.updater_slam.anchored_linearization_lambda`).

    Returns ``(H, res, R_diag, status)``: the accepted rows stacked in landmark order, columns
    ``[window | accepted landmarks in order]``, ``R_diag`` the per-row ``sigma_px_sq[l]``,
    ``status[l]`` one of ``FEATURE_USED``, ``FEATURE_CHI2_REJECTED``, ``FEATURE_SKIPPED``
    (too few observations, a point behind a camera or no rows).
    """
    L = obs_offsets.shape[0] - 1
    n_x = R_GtoI.shape[0] * 6
    per_cam = (6 if calib_extrinsics else 0) + (8 if calib_intrinsics else 0)
    n_x += R_ItoC.shape[0] * per_cam
    krep_msckf = 4  # ANCHORED_MSCKF_INVERSE_DEPTH
    single = 5      # ANCHORED_INVERSE_DEPTH_SINGLE
    max_rows = 2 * obs_clone.shape[0]
    Hx_all = np.empty((max_rows, n_x))
    Hf_all = np.zeros((max_rows, 3))
    r_all = np.empty(max_rows)
    row_start = np.zeros(L, dtype=np.int64)
    row_count = np.zeros(L, dtype=np.int64)
    status = np.empty(L, dtype=np.int64)
    row = 0
    for l in range(L):
        a = obs_offsets[l]
        b = obs_offsets[l + 1]
        status[l] = FEATURE_SKIPPED
        rep = reps[l]
        is_single = rep == single
        need = 2 if is_single else 1
        if b - a < need:
            continue
        krep = krep_msckf if is_single else rep
        n_k = rep_size(krep)
        r, H_f, H_x, ok = feature_jacobian_kernel(
            krep, lam_all[l, :n_k], zeros_K3[0], anchor_clone[l], anchor_cam[l],
            R_GtoI, p_IinG, R_GtoI_lin, p_IinG_lin, zeros_K3, zeros_K3,
            obs_clone[a:b], obs_cam[a:b], uv[a:b], R_ItoC, p_IinC, calib8, model_codes,
            calib_extrinsics, calib_intrinsics, False)
        if not ok:
            continue
        if relinearize:
            lam_lin = lam_lin_all[l, :n_k]
            if rep >= 2:  # anchored: the estimate's global point seen from the FEJ anchor
                ac = anchor_clone[l]
                cc = anchor_cam[l]
                p_G = global_from_lambda(krep, lam_all[l, :n_k], R_GtoI[ac], p_IinG[ac],
                                         R_ItoC[cc], p_IinC[cc], bearing_all[l])
                lam_lin = lambda_from_global(krep, p_G, R_GtoI_lin[ac], p_IinG_lin[ac],
                                             R_ItoC[cc], p_IinC[cc], bearing_all[l])
            _, H_f, H_x, ok = feature_jacobian_kernel(
                krep, lam_lin, zeros_K3[0], anchor_clone[l], anchor_cam[l],
                R_GtoI_lin, p_IinG_lin, R_GtoI_lin, p_IinG_lin, zeros_K3, zeros_K3,
                obs_clone[a:b], obs_cam[a:b], uv[a:b], R_ItoC, p_IinC, calib8, model_codes,
                calib_extrinsics, calib_intrinsics, False)
            if not ok:
                continue
        if is_single:
            m2 = r.shape[0]
            H_xf = np.empty((m2, n_x + 1))
            H_b = np.empty((m2, 2))
            bz = bearing_all[l, 2]
            for i in range(m2):
                for j in range(n_x):
                    H_xf[i, j] = H_x[i, j]
                H_xf[i, n_x] = H_f[i, 2] / bz
                H_b[i, 0] = H_f[i, 0]
                H_b[i, 1] = H_f[i, 1]
            Hp, rp = nullspace_project_inplace(H_b, H_xf, r)
            rp = rp.copy()
            H_x = np.ascontiguousarray(Hp[:, :n_x])
            H_f = np.ascontiguousarray(Hp[:, n_x:])
            r = rp
        m = r.shape[0]
        if m == 0:
            continue
        if m >= chi2_thresholds.shape[0]:
            raise ValueError("update.kernels.slam_landmarks_stack: chi2_thresholds too short")
        chi2 = _chi2_window_landmark(r.copy(), H_x, H_f, P_big, lm_cols[l], sigma_px_sq[l])
        if not (chi2 < chi2_mult[l] * chi2_thresholds[m]):
            status[l] = FEATURE_CHI2_REJECTED
            continue
        status[l] = FEATURE_USED
        n_f = H_f.shape[1]
        for i in range(m):
            for j in range(n_x):
                Hx_all[row + i, j] = H_x[i, j]
            for j in range(n_f):
                Hf_all[row + i, j] = H_f[i, j]
            r_all[row + i] = r[i]
        row_start[l] = row
        row_count[l] = m
        row += m
    n_cols = n_x
    for l in range(L):
        if status[l] == FEATURE_USED:
            n_cols += 1 if reps[l] == single else rep_size(reps[l])
    H = np.zeros((row, n_cols))
    R_diag = np.empty(row)
    col = n_x
    for l in range(L):
        if status[l] != FEATURE_USED:
            continue
        n_f = 1 if reps[l] == single else rep_size(reps[l])
        for i in range(row_start[l], row_start[l] + row_count[l]):
            for j in range(n_x):
                H[i, j] = Hx_all[i, j]
            for j in range(n_f):
                H[i, col + j] = Hf_all[i, j]
            R_diag[i] = sigma_px_sq[l]
        col += n_f
    return H, r_all[:row].copy(), R_diag, status


# ---------------------------------------------------------------------------------------------
# anchor changes of SLAM landmarks (updater_slam.anchor_change_jacobian, change_anchors)
# ---------------------------------------------------------------------------------------------
@njit(cache=True)
def _reanchor(rep, lam, bearing, R_o, p_o, Re_o, pe_o, R_n, p_n, Re_n, pe_n):
    """``(p_FinG, lambda_new, bearing_new)``: the point of ``lam`` (anchor ``R_o, p_o``,
    camera ``Re_o, pe_o``) expressed in the new anchor and camera, with its unit bearing
    there (for the single depth)."""
    p_FinG = global_from_lambda(rep, lam, R_o, p_o, Re_o, pe_o, bearing)
    lam_new, b_new = _lambda_in_anchor(rep, p_FinG, R_n, p_n, Re_n, pe_n)
    return p_FinG, lam_new, b_new


@njit(cache=True)
def _lambda_in_anchor(rep, p_FinG, R_n, p_n, Re_n, pe_n):
    """``(lambda, bearing)`` of the global point ``p_FinG`` in the anchor ``R_n, p_n`` seen
    through the camera ``Re_n, pe_n`` (the unit bearing there, for the single depth)."""
    p_Cn = anchor_point_from_global(p_FinG, R_n, p_n, Re_n, pe_n)
    b_new = p_Cn / math.sqrt(p_Cn[0] * p_Cn[0] + p_Cn[1] * p_Cn[1] + p_Cn[2] * p_Cn[2])
    return lambda_from_global(rep, p_FinG, R_n, p_n, Re_n, pe_n, b_new), b_new


@njit(cache=True)
def anchor_change_kernel(rep, lam_old, bearing_old, R_o, p_o, Re_o, pe_o, R_n, p_n, Re_n, pe_n):
    """:func:`~openvins_py.update.updater_slam.anchor_change_jacobian` (its derivation there):
    ``(lam_new, bearing_new, J_lam, J_anchor_old, J_anchor_new, J_ext_old, J_ext_new)``."""
    p_FinG, F_old, A_old, E_old = representation_jacobians(rep, lam_old, R_o, p_o, Re_o, pe_o,
                                                           bearing_old)
    lam_new, b_new = _lambda_in_anchor(rep, p_FinG, R_n, p_n, Re_n, pe_n)
    _, F_new, A_new, E_new = representation_jacobians(rep, lam_new, R_n, p_n, Re_n, pe_n, b_new)
    n = F_new.shape[1]
    F_inv = np.empty((n, 3))
    if n == 1:   # single depth: least-squares inverse of the 3x1 column
        s = F_new[0, 0] * F_new[0, 0] + F_new[1, 0] * F_new[1, 0] + F_new[2, 0] * F_new[2, 0]
        for j in range(3):
            F_inv[0, j] = F_new[j, 0] / s
    else:
        F_inv[:, :] = np.linalg.inv(F_new)
    return (lam_new, b_new, mat_mat(F_inv, F_old), mat_mat(F_inv, A_old),
            -mat_mat(F_inv, A_new), mat_mat(F_inv, E_old), -mat_mat(F_inv, E_new))


@njit(cache=True)
def anchor_change_terms_kernel(rep, lam, lam_fej, bearing, R_o, p_o, R_n, p_n, R_of, p_of,
                               R_nf, p_nf, Re_o, pe_o, Re_n, pe_n, fej):
    """Everything a landmark's anchor change needs (``UpdaterSLAM._anchor_change_terms``):
    ``(lam_new, bearing_new, J_lam, J_ao, J_an, J_eo, J_en, lam_fej_new, bearing_fej_new)``.

    The new value is the estimate's point in the new anchor. With ``fej`` the Jacobians are
    taken at the first-estimate anchors ``(R_of, p_of)``, ``(R_nf, p_nf)`` at the estimate's
    global point (OpenVINS), else at the current anchors. The new first estimate is the first
    estimate's point re-expressed between the first-estimate anchors."""
    p_best, lam_new, b_new = _reanchor(rep, lam, bearing, R_o, p_o, Re_o, pe_o, R_n, p_n,
                                       Re_n, pe_n)
    if fej:
        lam_lin = lambda_from_global(rep, p_best, R_of, p_of, Re_o, pe_o, bearing)
        _, _, J_lam, J_ao, J_an, J_eo, J_en = anchor_change_kernel(
            rep, lam_lin, bearing, R_of, p_of, Re_o, pe_o, R_nf, p_nf, Re_n, pe_n)
    else:   # the value from the Jacobians' own evaluation of the point
        lam_new, b_new, J_lam, J_ao, J_an, J_eo, J_en = anchor_change_kernel(
            rep, lam, bearing, R_o, p_o, Re_o, pe_o, R_n, p_n, Re_n, pe_n)
    _, lam_fej_new, b_fej_new = _reanchor(rep, lam_fej, bearing, R_of, p_of, Re_o, pe_o, R_nf,
                                          p_nf, Re_n, pe_n)
    return lam_new, b_new, J_lam, J_ao, J_an, J_eo, J_en, lam_fej_new, b_fej_new
