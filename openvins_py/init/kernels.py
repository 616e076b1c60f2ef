"""Numba kernels of the initializers: IMU segments, preintegration, the linear system of the
initialization report (Eq. 30) and the MLE factors (inertial, camera) with analytic Jacobians.

Conventions (see ``openvins_py/utils/quat_ops.py``):
- ``R_GtoI`` maps global vectors into the IMU frame; an IMU orientation error is left
  multiplicative in the IMU frame: ``R_GtoI = exp_so3(-dtheta) R_GtoI_hat``.
- IMU model: ``w_m = w + b_g + n_g``, ``a_m = R_GtoI (a_G + g) + b_a + n_a`` with
  ``g = [0, 0, gravity_mag]`` in the global frame, so ``v_dot = R_GtoI^T (a_m - b_a) - g``.
- An IMU array has rows ``[t, wx, wy, wz, ax, ay, az]`` sorted by time.

Preintegration over ``[t_s, t_e]`` (report Eqs. 6-7, 58-59) returns
``dR = R_{I_s -> I_e}`` (the report's Delta R), ``alpha``, ``beta`` in the ``I_s`` frame, their
bias Jacobians and the 15x15 covariance of the preintegration error in the order
``[theta, beta, alpha, b_g, b_a]`` (``theta`` in the ``I_e`` frame, the bias parts are the bias
random walk over the interval). With a bias change ``dbg`` from the linearization point:
``dR(bg + dbg) ~ exp_so3(-dR_dbg @ dbg) dR``, ``beta(bg + dbg, ba + dba) ~ beta + dB_bg dbg +
dB_ba dba`` (same for alpha).

All kernels compile lazily on first call (no signatures) and are cached on disk.
"""
import numpy as np
from numba import njit, prange

from ..cam.kernels import distort_point, jacobians_point
from ..utils.quat_ops import Jr_so3, exp_so3, log_so3, skew_x

# Interval of time below which two IMU readings are treated as the same instant.
_DT_EPS = 1e-12
# Readings this close to a segment end are merged into the interpolated end reading [s].
_T_MERGE = 1e-9


# --------------------------------------------------------------------------------------------
# IMU segments
# --------------------------------------------------------------------------------------------
@njit(cache=True)
def interpolate_imu(imu, t):
    """IMU reading ``(7,)`` at time ``t`` by linear interpolation (``t`` inside the data)."""
    ts = imu[:, 0]
    j = np.searchsorted(ts, t, side='right') - 1
    if j < 0:
        j = 0
    if j >= imu.shape[0] - 1:
        j = imu.shape[0] - 2
    t0 = ts[j]
    t1 = ts[j + 1]
    out = np.empty(7)
    if t1 - t0 <= _DT_EPS:
        out[:] = imu[j]
    else:
        lam = (t - t0) / (t1 - t0)
        out[:] = (1.0 - lam) * imu[j] + lam * imu[j + 1]
    out[0] = t
    return out


@njit(cache=True)
def imu_segment(imu, t_start, t_end):
    """Readings that cover ``[t_start, t_end]``: interpolated readings at both ends and every
    reading strictly inside (readings within 1 ns of an end are replaced by the end). The
    caller checks that the IMU data spans the interval."""
    ts = imu[:, 0]
    i0 = np.searchsorted(ts, t_start + _T_MERGE, side='right')
    i1 = np.searchsorted(ts, t_end - _T_MERGE, side='left')
    n_in = i1 - i0
    if n_in < 0:
        n_in = 0
    out = np.empty((n_in + 2, 7))
    out[0] = interpolate_imu(imu, t_start)
    for i in range(n_in):
        out[1 + i] = imu[i0 + i]
    out[n_in + 1] = interpolate_imu(imu, t_end)
    return out


# --------------------------------------------------------------------------------------------
# preintegration
# --------------------------------------------------------------------------------------------
@njit(cache=True)
def preintegrate(seg, bg, ba, sigma_w, sigma_a, sigma_wb, sigma_ab, compute_cov):
    """Preintegrate an IMU segment (from :func:`imu_segment`) at biases ``bg, ba``.

    Integration: trapezoidal angular rate per step for the rotation and an exact double
    integral of the linearly interpolated (start-frame) acceleration for alpha and beta.

    Returns ``(dR, alpha, beta, dR_dbg, dB_bg, dB_ba, dA_bg, dA_ba, cov)`` (see module doc);
    ``cov`` is zero unless ``compute_cov``. The noise densities are continuous-time
    (``sigma_w`` rad/s/sqrt(Hz), ``sigma_a`` m/s^2/sqrt(Hz), random walks per sqrt(s)).
    """
    J = np.eye(3)            # R_{I_u -> I_s}
    Phi = np.zeros((3, 3))   # J(bg + d) ~ J exp(Phi d)
    alpha = np.zeros(3)
    beta = np.zeros(3)
    dB_bg = np.zeros((3, 3))
    dB_ba = np.zeros((3, 3))
    dA_bg = np.zeros((3, 3))
    dA_ba = np.zeros((3, 3))
    cov = np.zeros((15, 15))
    F = np.eye(15)
    GQG = np.zeros((15, 15))
    n = seg.shape[0]
    for i in range(n - 1):
        dt = seg[i + 1, 0] - seg[i, 0]
        if dt <= _DT_EPS:
            continue
        w_bar = 0.5 * (seg[i, 1:4] + seg[i + 1, 1:4]) - bg
        acc0 = seg[i, 4:7] - ba
        acc1 = seg[i + 1, 4:7] - ba
        R_step = exp_so3(w_bar * dt)
        Jr_step = Jr_so3(w_bar * dt)
        J1 = J @ R_step
        Phi1 = R_step.T @ Phi - Jr_step * dt
        a0 = J @ acc0
        a1 = J1 @ acc1
        da0_bg = -J @ skew_x(acc0) @ Phi
        da1_bg = -J1 @ skew_x(acc1) @ Phi1
        # alpha uses beta at the start of the step
        alpha += beta * dt + dt * dt * (a0 / 3.0 + a1 / 6.0)
        dA_bg += dB_bg * dt + dt * dt * (da0_bg / 3.0 + da1_bg / 6.0)
        dA_ba += dB_ba * dt - dt * dt * (J / 3.0 + J1 / 6.0)
        beta += 0.5 * dt * (a0 + a1)
        dB_bg += 0.5 * dt * (da0_bg + da1_bg)
        dB_ba += -0.5 * dt * (J + J1)
        if compute_cov:
            # first-order error propagation, error [theta, beta, alpha, bg, ba]
            F[:, :] = 0.0
            for k in range(15):
                F[k, k] = 1.0
            F[0:3, 0:3] = R_step.T
            F[0:3, 9:12] = -Jr_step * dt
            Ja = -J @ skew_x(acc0)
            F[3:6, 0:3] = Ja * dt
            F[3:6, 12:15] = -J * dt
            F[6:9, 0:3] = 0.5 * dt * dt * Ja
            F[6:9, 3:6] = np.eye(3) * dt
            F[6:9, 12:15] = -0.5 * dt * dt * J
            # G Qd G^T with Qd = diag(sw^2/dt, sa^2/dt, swb^2 dt, sab^2 dt)
            GQG[:, :] = 0.0
            Gg = -Jr_step * dt
            GQG[0:3, 0:3] = (sigma_w * sigma_w / dt) * (Gg @ Gg.T)
            Gb = -J * dt
            Gp = -0.5 * dt * dt * J
            qa = sigma_a * sigma_a / dt
            GQG[3:6, 3:6] = qa * (Gb @ Gb.T)
            GQG[3:6, 6:9] = qa * (Gb @ Gp.T)
            GQG[6:9, 3:6] = qa * (Gp @ Gb.T)
            GQG[6:9, 6:9] = qa * (Gp @ Gp.T)
            for k in range(3):
                GQG[9 + k, 9 + k] = sigma_wb * sigma_wb * dt
                GQG[12 + k, 12 + k] = sigma_ab * sigma_ab * dt
            cov = F @ cov @ F.T + GQG
        J = J1
        Phi = Phi1
    if compute_cov:
        cov = 0.5 * (cov + cov.T)
    return J.T.copy(), alpha, beta, Phi, dB_bg, dB_ba, dA_bg, dA_ba, cov


# --------------------------------------------------------------------------------------------
# linear system (report Eq. 30)
# --------------------------------------------------------------------------------------------
@njit(cache=True)
def build_linear_system(obs_feat, obs_frame, obs_cam, uv_norm, dR_0k, alpha_0k, dt_0k,
                        R_ItoC, p_IinC, num_feat):
    """Stack Eq. (29) for every observation into ``A x = b``.

    Unknowns ``x = [v_I0inI0 (3), p_F0inI0 (3), ..., p_F(N-1)inI0 (3), g_inI0 (3)]``.
    Observation ``o`` of feature ``obs_feat[o]`` in frame ``obs_frame[o]`` by camera
    ``obs_cam[o]`` at normalized coordinates ``uv_norm[o]``. ``dR_0k[k] = R_{I0 -> Ik}``,
    ``alpha_0k[k]``, ``dt_0k[k] = t_k - t_0``. The rows of an observation:
    ``Ups (p_F - v0 dt + 0.5 g dt^2) = Ups alpha_k - Gamma p_IinC`` with
    ``Gamma = [[1, 0, -u], [0, 1, -v]]`` and ``Ups = Gamma R_ItoC R_{I0->Ik}``.
    """
    n_obs = obs_feat.shape[0]
    n_x = 3 + 3 * num_feat + 3
    A = np.zeros((2 * n_obs, n_x))
    b = np.zeros(2 * n_obs)
    Gam = np.zeros((2, 3))
    for o in range(n_obs):
        k = obs_frame[o]
        c = obs_cam[o]
        f = obs_feat[o]
        dt = dt_0k[k]
        Gam[0, 0] = 1.0
        Gam[0, 1] = 0.0
        Gam[0, 2] = -uv_norm[o, 0]
        Gam[1, 0] = 0.0
        Gam[1, 1] = 1.0
        Gam[1, 2] = -uv_norm[o, 1]
        Ups = Gam @ (R_ItoC[c] @ dR_0k[k])
        r = 2 * o
        A[r:r + 2, 0:3] = -dt * Ups
        A[r:r + 2, 3 + 3 * f:6 + 3 * f] = Ups
        A[r:r + 2, n_x - 3:n_x] = 0.5 * dt * dt * Ups
        b[r:r + 2] = Ups @ alpha_0k[k] - Gam @ p_IinC[c]
    return A, b


# --------------------------------------------------------------------------------------------
# MLE factors
# --------------------------------------------------------------------------------------------
@njit(cache=True)
def inertial_factor(R0, p0, v0, bg0, ba0, R1, p1, v1, bg1, ba1, gravity, dT,
                    dR_meas, alpha, beta, dR_dbg, dB_bg, dB_ba, dA_bg, dA_ba, bg_lin, ba_lin):
    """Residual and Jacobians of the combined preintegration factor between clones 0 and 1.

    Residual order ``[theta, beta, alpha, b_g, b_a]`` (the preintegration covariance order);
    Jacobians ``(15,15)`` w.r.t. each clone's error ``[dtheta, p, v, b_g, b_a]``:

    - ``r_theta = log(exp(-dR_dbg dbg) dR_meas R0 R1^T)`` with ``dbg = bg0 - bg_lin``;
    - ``r_beta = R0 (v1 - v0 + g dT) - beta - dB_bg dbg - dB_ba dba``;
    - ``r_alpha = R0 (p1 - p0 - v0 dT + 0.5 g dT^2) - alpha - dA_bg dbg - dA_ba dba``;
    - ``r_bg = bg1 - bg0``, ``r_ba = ba1 - ba0``.
    """
    dbg = bg0 - bg_lin
    dba = ba0 - ba_lin
    r = np.zeros(15)
    J0 = np.zeros((15, 15))
    J1 = np.zeros((15, 15))
    a_corr = -dR_dbg @ dbg
    E_corr = exp_so3(a_corr)
    X = dR_meas @ R0 @ R1.T
    E = E_corr @ X
    r_th = log_so3(E)
    Jr_inv = np.linalg.inv(Jr_so3(r_th))
    r[0:3] = r_th
    J1[0:3, 0:3] = Jr_inv
    J0[0:3, 0:3] = -Jr_inv @ R1 @ R0.T
    J0[0:3, 9:12] = -Jr_inv @ X.T @ Jr_so3(a_corr) @ dR_dbg
    w_b = R0 @ (v1 - v0 + gravity * dT)
    r[3:6] = w_b - beta - dB_bg @ dbg - dB_ba @ dba
    J0[3:6, 0:3] = skew_x(w_b)
    J0[3:6, 6:9] = -R0
    J1[3:6, 6:9] = R0
    J0[3:6, 9:12] = -dB_bg
    J0[3:6, 12:15] = -dB_ba
    w_a = R0 @ (p1 - p0 - v0 * dT + 0.5 * dT * dT * gravity)
    r[6:9] = w_a - alpha - dA_bg @ dbg - dA_ba @ dba
    J0[6:9, 0:3] = skew_x(w_a)
    J0[6:9, 3:6] = -R0
    J1[6:9, 3:6] = R0
    J0[6:9, 6:9] = -dT * R0
    J0[6:9, 9:12] = -dA_bg
    J0[6:9, 12:15] = -dA_ba
    r[9:12] = bg1 - bg0
    r[12:15] = ba1 - ba0
    for k in range(3):
        J0[9 + k, 9 + k] = -1.0
        J1[9 + k, 9 + k] = 1.0
        J0[12 + k, 12 + k] = -1.0
        J1[12 + k, 12 + k] = 1.0
    return r, J0, J1


@njit(cache=True)
def camera_factors(obs_clone, obs_feat, obs_cam, uv_raw, R_GtoI, p_IinG, p_FinG,
                   R_ItoC, p_IinC, model_codes, calibs, inv_sigma,
                   clone_col, feat_col, row0, Jac, res):
    """Raw-pixel reprojection residuals ``(h(x) - z) / sigma`` and Jacobians written into the
    dense ``Jac`` / ``res`` from row ``row0`` (two rows per observation).

    ``clone_col[k]`` is the first column of clone ``k``'s ``[dtheta, p, ...]`` block and
    ``feat_col[j]`` that of feature ``j``. Returns the number of observations whose point is
    not in front of the camera (their rows are left zero).
    """
    n_bad = 0
    for o in range(obs_clone.shape[0]):
        if _camera_factor_one(o, obs_clone, obs_feat, obs_cam, uv_raw, R_GtoI, p_IinG, p_FinG,
                              R_ItoC, p_IinC, model_codes, calibs, inv_sigma, clone_col,
                              feat_col, row0, Jac, res):
            n_bad += 1
    return n_bad


@njit(cache=True, parallel=True)
def camera_factors_parallel(obs_clone, obs_feat, obs_cam, uv_raw, R_GtoI, p_IinG, p_FinG,
                            R_ItoC, p_IinC, model_codes, calibs, inv_sigma,
                            clone_col, feat_col, row0, Jac, res):
    """:func:`camera_factors` with the observations shared among Numba's threads
    (``numba.set_num_threads``): each writes only its own two rows (the count of points behind
    a camera is an integer reduction), so the result is the same as the serial kernel's for
    any thread count."""
    n_bad = 0
    for o in prange(obs_clone.shape[0]):
        if _camera_factor_one(o, obs_clone, obs_feat, obs_cam, uv_raw, R_GtoI, p_IinG, p_FinG,
                              R_ItoC, p_IinC, model_codes, calibs, inv_sigma, clone_col,
                              feat_col, row0, Jac, res):
            n_bad += 1
    return n_bad


@njit(cache=True)
def _whitened_projection(p_C, model_code, calib, R_ItoC, inv_sigma, uv, r, res):
    """Pixel residual rows ``r, r+1`` of a point ``p_C`` in front of the camera (written to
    ``res``, whitened by ``inv_sigma``) and the whitened Jacobians: ``H_pc`` with respect to
    ``p_C``, ``H_pc R_ItoC`` (with respect to the point in the IMU frame) and, unwhitened,
    ``H_dzeta`` with respect to the intrinsics."""
    iz = 1.0 / p_C[2]
    uvn = np.empty(2)
    uvn[0] = p_C[0] * iz
    uvn[1] = p_C[1] * iz
    z = distort_point(model_code, uvn, calib)
    H_dzn, H_dzeta = jacobians_point(model_code, uvn, calib)
    H_proj = np.zeros((2, 3))
    H_proj[0, 0] = iz
    H_proj[0, 2] = -p_C[0] * iz * iz
    H_proj[1, 1] = iz
    H_proj[1, 2] = -p_C[1] * iz * iz
    H_pc = inv_sigma * (H_dzn @ H_proj)
    res[r] = inv_sigma * (z[0] - uv[0])
    res[r + 1] = inv_sigma * (z[1] - uv[1])
    return H_pc, H_pc @ R_ItoC, H_dzeta


@njit(cache=True)
def _camera_factor_one(o, obs_clone, obs_feat, obs_cam, uv_raw, R_GtoI, p_IinG, p_FinG,
                       R_ItoC, p_IinC, model_codes, calibs, inv_sigma, clone_col, feat_col,
                       row0, Jac, res):
    """Rows of observation ``o`` of :func:`camera_factors`; True if it is behind the camera."""
    k = obs_clone[o]
    j = obs_feat[o]
    c = obs_cam[o]
    R = R_GtoI[k]
    p_I = R @ (p_FinG[j] - p_IinG[k])
    p_C = R_ItoC[c] @ p_I + p_IinC[c]
    r = row0 + 2 * o
    if p_C[2] < 1e-6:
        return True
    H_pc, H_pc_RC, H_dzeta = _whitened_projection(p_C, model_codes[c], calibs[c], R_ItoC[c],
                                                  inv_sigma, uv_raw[o], r, res)
    cc = clone_col[k]
    Jac[r:r + 2, cc:cc + 3] = H_pc_RC @ skew_x(p_I)
    H_pf = H_pc_RC @ R
    Jac[r:r + 2, cc + 3:cc + 6] = -H_pf
    fc = feat_col[j]
    Jac[r:r + 2, fc:fc + 3] = H_pf
    return False


@njit(cache=True)
def camera_factors_calib(obs_clone, obs_feat, obs_cam, uv_raw, R_GtoI, p_IinG, v_IinG, w_I,
                         p_FinG, R_ItoC, p_IinC, model_codes, calibs, dtd, inv_sigma,
                         clone_col, feat_col, ext_col, intr_col, td_col, row0, Jac, res):
    """:func:`camera_factors` with the camera calibration as variables (MLE with
    ``init_dyn_mle_opt_calib``).

    Measurement model of observation ``o`` (clone ``k``, feature ``j``, camera ``c``): the image
    was taken ``dtd = t_d - t_d,prior`` after the clone's IMU time (the clones sit at
    ``t_cam + t_d,prior``), at the pose moved to first order with the clone's angular rate
    ``w_I[k]`` (measured, minus the prior gyro bias: a constant) and its velocity:
    ``R' = exp(-w dtd) R_GtoI``, ``q = p_FinG - p_IinG - v dtd``, ``p_I = R' q``,
    ``p_C = R_ItoC p_I + p_IinC``, ``z = h_d(p_C[:2] / p_C[2], zeta_c)``. With ``td_col < 0``
    the time offset is fixed and the shift left out (``R' = R_GtoI``, ``q = p_FinG - p_IinG``).

    Error states (as the filter's): clone ``[dtheta, p, v]`` at ``clone_col[k]``
    (``R = exp(-dtheta) R_hat``), feature at ``feat_col[j]``, extrinsics ``[dtheta_ItoC,
    p_IinC]`` at ``ext_col[c]`` (``R_ItoC = exp(-dtheta) R_hat``), intrinsics ``[fx fy cx cy
    d0..d3]`` at ``intr_col[c]``, time offset at ``td_col``; a negative column: held fixed.
    Jacobians (``H = dz/dp_C``):
    ``dp_I/ddtheta = exp(-w dtd) [R_GtoI q]x``, ``dp_I/dp = -R'``, ``dp_I/dv = -dtd R'``,
    ``dp_I/dp_F = R'``, ``dp_I/dt_d = -w x p_I - R' v``, ``dp_C/ddtheta_ItoC = [R_ItoC p_I]x``,
    ``dp_C/dp_IinC = I``, ``dz/dzeta`` from the camera model. Returns the number of
    observations behind a camera (rows left zero).
    """
    n_bad = 0
    for o in range(obs_clone.shape[0]):
        if _camera_factor_calib_one(o, obs_clone, obs_feat, obs_cam, uv_raw, R_GtoI, p_IinG,
                                    v_IinG, w_I, p_FinG, R_ItoC, p_IinC, model_codes, calibs,
                                    dtd, inv_sigma, clone_col, feat_col, ext_col, intr_col,
                                    td_col, row0, Jac, res):
            n_bad += 1
    return n_bad


@njit(cache=True, parallel=True)
def camera_factors_calib_parallel(obs_clone, obs_feat, obs_cam, uv_raw, R_GtoI, p_IinG, v_IinG,
                                  w_I, p_FinG, R_ItoC, p_IinC, model_codes, calibs, dtd,
                                  inv_sigma, clone_col, feat_col, ext_col, intr_col, td_col,
                                  row0, Jac, res):
    """:func:`camera_factors_calib` over Numba's threads (as :func:`camera_factors_parallel`:
    the same result for any thread count)."""
    n_bad = 0
    for o in prange(obs_clone.shape[0]):
        if _camera_factor_calib_one(o, obs_clone, obs_feat, obs_cam, uv_raw, R_GtoI, p_IinG,
                                    v_IinG, w_I, p_FinG, R_ItoC, p_IinC, model_codes, calibs,
                                    dtd, inv_sigma, clone_col, feat_col, ext_col, intr_col,
                                    td_col, row0, Jac, res):
            n_bad += 1
    return n_bad


@njit(cache=True)
def _camera_factor_calib_one(o, obs_clone, obs_feat, obs_cam, uv_raw, R_GtoI, p_IinG, v_IinG,
                             w_I, p_FinG, R_ItoC, p_IinC, model_codes, calibs, dtd, inv_sigma,
                             clone_col, feat_col, ext_col, intr_col, td_col, row0, Jac, res):
    """Rows of observation ``o`` of :func:`camera_factors_calib`; True if behind the camera."""
    use_td = td_col >= 0
    k = obs_clone[o]
    j = obs_feat[o]
    c = obs_cam[o]
    q = p_FinG[j] - p_IinG[k]
    if use_td:
        E = exp_so3(-dtd * w_I[k])
        q = q - dtd * v_IinG[k]
    else:
        E = np.eye(3)
    Rq = R_GtoI[k] @ q
    R = E @ R_GtoI[k]
    p_I = E @ Rq
    p_C = R_ItoC[c] @ p_I + p_IinC[c]
    r = row0 + 2 * o
    if p_C[2] < 1e-6:
        return True
    H_pc, H_pc_RC, H_dzeta = _whitened_projection(p_C, model_codes[c], calibs[c], R_ItoC[c],
                                                  inv_sigma, uv_raw[o], r, res)
    cc = clone_col[k]
    Jac[r:r + 2, cc:cc + 3] = H_pc_RC @ (E @ skew_x(Rq))
    H_pf = H_pc_RC @ R
    Jac[r:r + 2, cc + 3:cc + 6] = -H_pf
    fc = feat_col[j]
    Jac[r:r + 2, fc:fc + 3] = H_pf
    if use_td:
        Jac[r:r + 2, cc + 6:cc + 9] = -dtd * H_pf
        d_td = skew_x(p_I) @ w_I[k] - R @ v_IinG[k]  # -w x p_I - R' v
        Jac[r:r + 2, td_col] = H_pc_RC @ d_td
    ec = ext_col[c]
    if ec >= 0:
        Jac[r:r + 2, ec:ec + 3] = H_pc @ skew_x(R_ItoC[c] @ p_I)
        Jac[r:r + 2, ec + 3:ec + 6] = H_pc
    ic = intr_col[c]
    if ic >= 0:
        Jac[r:r + 2, ic:ic + 8] = inv_sigma * H_dzeta
    return False


@njit(cache=True)
def camera_depths(obs_clone, obs_feat, obs_cam, R_GtoI, p_IinG, p_FinG, R_ItoC, p_IinC):
    """Depth (camera z) of every observation."""
    n = obs_clone.shape[0]
    out = np.empty(n)
    for o in range(n):
        k = obs_clone[o]
        p_C = R_ItoC[obs_cam[o]] @ (R_GtoI[k] @ (p_FinG[obs_feat[o]] - p_IinG[k])) \
            + p_IinC[obs_cam[o]]
        out[o] = p_C[2]
    return out
