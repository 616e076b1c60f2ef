"""Numba kernels of the filter state: IMU integration with error-state transition and noise,
in-place covariance propagation, the stacked quaternion correction of an EKF update and
covariance health checks.

IMU vector layout ``x = [q_GtoI (4), p_IinG (3), v_IinG (3), b_g (3), b_a (3)]`` and error
order ``[dtheta, dp, dv, dbg, dba]`` (left quaternion error, ``R = (I - [dtheta]x) R_hat``).
Integration method codes: 0 discrete (zero-order hold), 1 RK4 (readings linear in time),
2 analytical (zero-order hold, closed-form integrals with Jl / Xi).
"""
import numpy as np
from numba import njit

from ..utils.kernels import mat3T_vec, mat3_vec, mat_mat
from ..utils.sensor_calib import IMU_MODEL_CODES, TRI_INDEX

from ..utils.quat_ops import Jl_so3, Jr_so3, exp_so3, quat_2_rot, quat_from_small_angle, \
    quat_multiply, quat_normalize, rotvec_2_quat, skew_x

METHOD_DISCRETE = 0
METHOD_RK4 = 1
METHOD_ANALYTICAL = 2
METHOD_CODES = {"discrete": METHOD_DISCRETE, "rk4": METHOD_RK4, "analytical": METHOD_ANALYTICAL}


@njit(cache=True)
def _omega_dq(w, q):
    """``0.5 * Omega(w) q`` (JPL)."""
    out = np.empty(4)
    out[0] = 0.5 * (-(w[1] * q[2] - w[2] * q[1]) + w[0] * q[3])
    out[1] = 0.5 * (-(w[2] * q[0] - w[0] * q[2]) + w[1] * q[3])
    out[2] = 0.5 * (-(w[0] * q[1] - w[1] * q[0]) + w[2] * q[3])
    out[3] = 0.5 * (-(w[0] * q[0] + w[1] * q[1] + w[2] * q[2]))
    return out


@njit(cache=True)
def xi2_so3(w, dt):
    """``Xi2 = int_0^dt (dt - tau) exp([w tau]x) dtau`` in closed form."""
    phi = w * dt
    theta = np.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    W = skew_x(phi)
    if theta < 1e-4:
        t2 = theta * theta
        b = 1.0 / 6.0 - t2 / 120.0
        c = 1.0 / 24.0 - t2 / 720.0
    else:
        b = (theta - np.sin(theta)) / theta ** 3
        c = (0.5 * theta * theta - 1.0 + np.cos(theta)) / theta ** 4
    return dt * dt * (0.5 * np.eye(3) + b * W + c * (W @ W))


# ---------------------------------------------------------------- mean integration
@njit(cache=True)
def imu_mean_discrete(q, p, v, w, a, dt, g):
    """Zero-order hold (seed "Discrete-time IMU Propagation")."""
    RT_a = mat3T_vec(quat_2_rot(q), a)
    new_q = quat_multiply(rotvec_2_quat(w * dt), q)
    new_v = v + (RT_a - g) * dt
    new_p = p + v * dt + 0.5 * (RT_a - g) * dt * dt
    return new_q, new_p, new_v


@njit(cache=True)
def imu_mean_analytical(q, p, v, w, a, dt, g):
    """Constant corrected readings over the step, integrals in closed form:
    ``v+ = v - g dt + R^T dt Jl(w dt) a``, ``p+ = p + v dt - g dt^2/2 + R^T Xi2 a``."""
    RT = quat_2_rot(q).T.copy()
    new_q = quat_multiply(rotvec_2_quat(w * dt), q)
    new_v = v - g * dt + mat3_vec(RT, mat3_vec(Jl_so3(w * dt), a)) * dt
    new_p = p + v * dt - 0.5 * g * dt * dt + mat3_vec(RT, mat3_vec(xi2_so3(w, dt), a))
    return new_q, new_p, new_v


@njit(cache=True)
def imu_mean_rk4(q, p, v, w1, a1, w2, a2, dt, g):
    """RK4 on the relative quaternion, velocity and position; readings linear in time."""
    RT0 = quat_2_rot(q).T.copy()
    wm = 0.5 * (w1 + w2)
    am = 0.5 * (a1 + a2)
    dq0 = np.array([0.0, 0.0, 0.0, 1.0])
    k1q = _omega_dq(w1, dq0) * dt
    k1p = v * dt
    k1v = (mat3_vec(RT0, mat3T_vec(quat_2_rot(dq0), a1)) - g) * dt
    dq1 = quat_normalize(dq0 + 0.5 * k1q)
    v1 = v + 0.5 * k1v
    k2q = _omega_dq(wm, dq1) * dt
    k2p = v1 * dt
    k2v = (mat3_vec(RT0, mat3T_vec(quat_2_rot(dq1), am)) - g) * dt
    dq2 = quat_normalize(dq0 + 0.5 * k2q)
    v2 = v + 0.5 * k2v
    k3q = _omega_dq(wm, dq2) * dt
    k3p = v2 * dt
    k3v = (mat3_vec(RT0, mat3T_vec(quat_2_rot(dq2), am)) - g) * dt
    dq3 = quat_normalize(dq0 + k3q)
    v3 = v + k3v
    k4q = _omega_dq(w2, dq3) * dt
    k4p = v3 * dt
    k4v = (mat3_vec(RT0, mat3T_vec(quat_2_rot(dq3), a2)) - g) * dt
    dq = quat_normalize(dq0 + (k1q + 2.0 * k2q + 2.0 * k3q + k4q) / 6.0)
    new_q = quat_multiply(dq, q)
    new_p = p + (k1p + 2.0 * k2p + 2.0 * k3p + k4p) / 6.0
    new_v = v + (k1v + 2.0 * k2v + 2.0 * k3v + k4v) / 6.0
    return new_q, new_p, new_v


# ---------------------------------------------------------------- error-state transition
@njit(cache=True)
def _bg_coupling_integrand(w, a, tau):
    """``exp([w tau]x) [a]x Jr(w tau) tau``: sensitivity of the integrated specific force."""
    return mat_mat(mat_mat(exp_so3(w * tau), skew_x(a)), Jr_so3(w * tau)) * tau


@njit(cache=True)
def step_blocks(method, R_lin, p_lin, v_lin, new_q, new_p, new_v, w, a, dt, g, A):
    """Non-trivial 3x3 blocks of one step's transition into ``A`` (8,3,3):
    ``[tt, t_bg, p_t, p_bg, p_ba, v_t, v_bg, v_ba]``; the others are I, dt I or 0.

    Linearized at ``(R_lin, p_lin, v_lin)`` (the first estimates with FEJ) and the new
    estimate. Discrete uses the seed's Phi (exact for the zero-order-hold map); RK4 and
    analytical add the within-step bias couplings of the constant-rate flow (integrals of
    ``exp([w tau]x)`` in closed form or by Simpson's rule).
    """
    RT = R_lin.T.copy()
    dR = mat_mat(quat_2_rot(new_q), RT)
    A[0] = dR
    A[1] = -mat_mat(dR, Jr_so3(-w * dt)) * dt
    dp = new_p - p_lin - v_lin * dt + 0.5 * g * dt * dt
    dv = new_v - v_lin + g * dt
    A[2] = -mat_mat(skew_x(dp), RT)
    A[5] = -mat_mat(skew_x(dv), RT)
    if method == METHOD_DISCRETE:
        A[3] = 0.0
        A[6] = 0.0
        A[4] = -0.5 * RT * dt * dt
        A[7] = -RT * dt
    else:
        F_half = _bg_coupling_integrand(w, a, 0.5 * dt)
        F_full = _bg_coupling_integrand(w, a, dt)
        A[6] = mat_mat(RT, (4.0 * F_half + F_full) * (dt / 6.0))
        A[3] = mat_mat(RT, F_half * (dt * dt / 3.0))
        A[7] = -mat_mat(RT, Jl_so3(w * dt)) * dt
        A[4] = -mat_mat(RT, xi2_so3(w, dt))


@njit(cache=True)
def phi_left_multiply(A, dt, M, out):
    """``out = Phi M`` for a step transition ``Phi`` given by its blocks ``A`` (M is 15 x n)."""
    n = M.shape[1]
    for c in range(n):
        for i in range(3):
            st = 0.0
            sp = M[3 + i, c] + dt * M[6 + i, c]
            sv = M[6 + i, c]
            for j in range(3):
                mt = M[j, c]
                mg = M[9 + j, c]
                ma = M[12 + j, c]
                st += A[0, i, j] * mt + A[1, i, j] * mg
                sp += A[2, i, j] * mt + A[3, i, j] * mg + A[4, i, j] * ma
                sv += A[5, i, j] * mt + A[6, i, j] * mg + A[7, i, j] * ma
            out[i, c] = st
            out[3 + i, c] = sp
            out[6 + i, c] = sv
            out[9 + i, c] = M[9 + i, c]
            out[12 + i, c] = M[12 + i, c]


@njit(cache=True)
def step_noise(A, dt, noise):
    """Discrete noise ``Qd = G diag(sw^2, sa^2, swb^2, sab^2)/dt G^T`` of one step.

    ``G`` columns: gyro noise enters like the gyro bias (blocks t_bg, p_bg, v_bg), accel noise
    like the accel bias (p_ba, v_ba), the bias random walks as ``dt I``.
    """
    sw2 = noise[0] * noise[0] / dt
    sa2 = noise[1] * noise[1] / dt
    Gg = np.zeros((9, 3))
    Ga = np.zeros((9, 3))
    for i in range(3):
        for j in range(3):
            Gg[i, j] = A[1, i, j]
            Gg[3 + i, j] = A[3, i, j]
            Gg[6 + i, j] = A[6, i, j]
            Ga[3 + i, j] = A[4, i, j]
            Ga[6 + i, j] = A[7, i, j]
    Qd = np.zeros((15, 15))
    for r in range(9):
        for c in range(r, 9):
            s = 0.0
            for k in range(3):
                s += sw2 * Gg[r, k] * Gg[c, k] + sa2 * Ga[r, k] * Ga[c, k]
            Qd[r, c] = s
            Qd[c, r] = s
    for i in range(3):
        Qd[9 + i, 9 + i] = noise[2] * noise[2] * dt
        Qd[12 + i, 12 + i] = noise[3] * noise[3] * dt
    return Qd


@njit(cache=True)
def _imu_state_vector(q, p, v, bg, ba):
    """The IMU state ``[q (4), p, v, b_g, b_a]`` (16,) of its parts."""
    x = np.empty(16)
    x[0:4] = q
    x[4:7] = p
    x[7:10] = v
    x[10:13] = bg
    x[13:16] = ba
    return x


@njit(cache=True)
def _imu_state_and_linearization(x, x_fej, do_fej):
    """Copies of ``q, p, v, b_g, b_a`` of the IMU state ``x`` (16,) and the linearization
    point ``q, p, v`` of the first step: ``x_fej``'s with ``do_fej``, else the state's."""
    q = x[0:4].copy()
    p = x[4:7].copy()
    v = x[7:10].copy()
    bg = x[10:13].copy()
    ba = x[13:16].copy()
    src = x_fej if do_fej else x
    return q, p, v, bg, ba, src[0:4].copy(), src[4:7].copy(), src[7:10].copy()


@njit(cache=True)
def propagate_imu_interval(x, x_fej, ts, wms, ams, gravity_mag, method, do_fej, noise):
    """Integrate all IMU steps ``ts[k] -> ts[k+1]`` and accumulate the interval's transition.

    Returns ``(x_new (16,), Phi (15x15), Qd (15x15))`` with ``P+ = Phi P Phi^T + Qd`` for the
    IMU block. ``noise = [sigma_w, sigma_a, sigma_wb, sigma_ab]`` (continuous densities).
    With ``do_fej`` the first step is linearized at ``x_fej`` (q, p, v), later steps at the
    previous propagated estimate (which becomes the first estimate of the next state).
    """
    g = np.array([0.0, 0.0, gravity_mag])
    q, p, v, bg, ba, qL, pL, vL = _imu_state_and_linearization(x, x_fej, do_fej)
    Phi = np.eye(15)
    Qd = np.zeros((15, 15))
    A = np.zeros((8, 3, 3))
    T = np.empty((15, 15))
    TT = np.empty((15, 15))
    Phi_new = np.empty((15, 15))
    for k in range(ts.shape[0] - 1):
        dt = ts[k + 1] - ts[k]
        w1 = wms[k] - bg
        a1 = ams[k] - ba
        if method == METHOD_RK4:
            w2 = wms[k + 1] - bg
            a2 = ams[k + 1] - ba
            nq, np_, nv = imu_mean_rk4(q, p, v, w1, a1, w2, a2, dt, g)
            w_lin = 0.5 * (w1 + w2)
            a_lin = 0.5 * (a1 + a2)
        elif method == METHOD_ANALYTICAL:
            nq, np_, nv = imu_mean_analytical(q, p, v, w1, a1, dt, g)
            w_lin = w1
            a_lin = a1
        else:
            nq, np_, nv = imu_mean_discrete(q, p, v, w1, a1, dt, g)
            w_lin = w1
            a_lin = a1
        step_blocks(method, quat_2_rot(qL), pL, vL, nq, np_, nv, w_lin, a_lin, dt, g, A)
        phi_left_multiply(A, dt, Phi, Phi_new)
        Phi[:, :] = Phi_new
        phi_left_multiply(A, dt, Qd, T)
        for i in range(15):
            for j in range(15):
                TT[i, j] = T[j, i]
        phi_left_multiply(A, dt, TT, T)
        Qk = step_noise(A, dt, noise)
        for i in range(15):
            for j in range(15):
                Qd[i, j] = 0.5 * (T[i, j] + T[j, i]) + Qk[i, j]
        q, p, v = nq, np_, nv
        qL, pL, vL = nq, np_, nv
    return _imu_state_vector(q, p, v, bg, ba), Phi, Qd


@njit(cache=True)
def apply_imu_propagation(P, i0, Phi, Qd):
    """In place: ``P_II <- Phi P_II Phi^T + Qd`` and ``P_Ix <- Phi P_Ix`` (IMU rows at i0)."""
    n = P.shape[0]
    tmp = np.empty(15)
    for c in range(n):
        if i0 <= c < i0 + 15:
            continue
        for i in range(15):
            s = 0.0
            for k in range(15):
                s += Phi[i, k] * P[i0 + k, c]
            tmp[i] = s
        for i in range(15):
            P[i0 + i, c] = tmp[i]
            P[c, i0 + i] = tmp[i]
    PI = np.empty((15, 15))
    for i in range(15):
        for j in range(15):
            s = 0.0
            for k in range(15):
                s += Phi[i, k] * P[i0 + k, i0 + j]
            PI[i, j] = s
    for i in range(15):
        for j in range(i, 15):
            s = 0.0
            for k in range(15):
                s += PI[i, k] * Phi[j, k]
            s += 0.5 * (Qd[i, j] + Qd[j, i])
            P[i0 + i, i0 + j] = s
            P[i0 + j, i0 + i] = s


@njit(cache=True)
def stacked_correction(values, dx, seg_val, seg_dx, seg_len, quat_val, quat_dx):
    """EKF correction of the stacked state values (in place).

    Additive segments: ``values[v:v+n] += dx[o:o+n]`` for ``(v, o, n)`` of ``seg_*``.
    Quaternions: ``q <- normalize(dq(dx[o:o+3]) (x) q)`` for ``q = values[v:v+4]``,
    ``(v, o)`` of ``quat_*``: the operations of ``JPLQuat.update`` (the product, then the
    normalization of ``set_value``). Returns the (K, 3, 3) rotations ``R_GtoI`` of the new
    quaternions."""
    for s in range(seg_val.shape[0]):
        v = seg_val[s]
        o = seg_dx[s]
        for i in range(seg_len[s]):
            values[v + i] = values[v + i] + dx[o + i]
    K = quat_val.shape[0]
    R = np.empty((K, 3, 3))
    for k in range(K):
        v = quat_val[k]
        o = quat_dx[k]
        q = quat_normalize(quat_multiply(quat_from_small_angle(dx[o:o + 3]), values[v:v + 4]))
        for i in range(4):
            values[v + i] = q[i]
        R[k] = quat_2_rot(q)
    return R


@njit(cache=True)
def gather_square(P, idx):
    """``P[np.ix_(idx, idx)]`` as a new C-ordered array (the same values; NumPy's fancy
    gather of a square block costs several times more for scattered indices)."""
    k = idx.shape[0]
    out = np.empty((k, k))
    for r in range(k):
        i = idx[r]
        for c in range(k):
            out[r, c] = P[i, idx[c]]
    return out


@njit(cache=True)
def covariance_health(P, rows, rel_tol):
    """First problem of ``P``: code 0 ok, 1 non-finite, 2 non-symmetric, 3 negative diagonal.

    Checks the whole diagonal and the listed rows against their columns; the symmetry
    tolerance is ``rel_tol * max(sqrt(P_ii P_jj), |P_ij|, |P_ji|)``. Returns (code, i, j).
    """
    n = P.shape[0]
    for i in range(n):
        d = P[i, i]
        if not np.isfinite(d):
            return 1, i, i
        if d < 0.0:
            return 3, i, i
    for r in range(rows.shape[0]):
        i = rows[r]
        for j in range(n):
            a = P[i, j]
            b = P[j, i]
            if not np.isfinite(a):
                return 1, i, j
            if not np.isfinite(b):
                return 1, j, i
            diff = abs(a - b)
            if diff > 0.0:
                scale = np.sqrt(P[i, i] * P[j, j])
                if abs(a) > scale:
                    scale = abs(a)
                if abs(b) > scale:
                    scale = abs(b)
                if diff > rel_tol * scale:
                    return 2, i, j
    return 0, -1, -1


# ---------------------------------------------------------------- IMU intrinsics
# Error order of the intrinsic block that follows the IMU (OpenVINS's state order):
# dw (6), da (6), [tg (9) with g-sensitivity], dtheta of R_GYROtoIMU (kalibr) or R_ACCtoIMU (rpng).
IMU_MODEL_KALIBR = IMU_MODEL_CODES["kalibr"]
IMU_MODEL_RPNG = IMU_MODEL_CODES["rpng"]


@njit(cache=True)
def triangular_matrix(model, d):
    """``D`` from its 6 column-wise entries: lower triangle (kalibr) or upper triangle (rpng)."""
    D = np.zeros((3, 3))
    for k in range(6):
        D[TRI_INDEX[model, k, 0], TRI_INDEX[model, k, 1]] = d[k]
    return D


@njit(cache=True)
def triangular_jacobian(model, u):
    """``d(D u)/d(d6)`` (3x6): seed's ``H_Dw`` / ``H_Da`` for the model (entry k at (i, j)
    moves row i by u_j)."""
    H = np.zeros((3, 6))
    for k in range(6):
        H[TRI_INDEX[model, k, 0], k] = u[TRI_INDEX[model, k, 1]]
    return H


@njit(cache=True)
def intrinsic_block_size(calib, g_sens):
    """Error dofs of the intrinsic block (0 when the intrinsics are not calibrated)."""
    if not calib:
        return 0
    return 6 + 6 + 3 + (9 if g_sens else 0)


@njit(cache=True)
def corrected_reading(wm, am, bg, ba, RwDw, RaDa, Tg):
    """``(w_I, a_I, w_raw, a_raw)``: ``a_raw = a_m - b_a``, ``a_I = R_a D_a a_raw``,
    ``w_raw = w_m - T_g a_I - b_g``, ``w_I = R_w D_w w_raw``."""
    a_raw = am - ba
    a_I = RaDa @ a_raw
    w_raw = wm - Tg @ a_I - bg
    w_I = RwDw @ w_raw
    return w_I, a_I, w_raw, a_raw


@njit(cache=True)
def intrinsic_step_jacobians(model, calib, g_sens, A, w_I, a_I, w_raw, a_raw, Rw, Ra, RwDw, RaDa, Tg):
    """Columns of one step's transition for the biases (9x6) and the intrinsics (9 x n).

    ``A`` are the step blocks of :func:`step_blocks` for readings ``w = w_m - b_g``: the
    sensitivities of ``[dtheta, dp, dv]`` to the corrected rate and force are
    ``J_w = -[A_t_bg; A_p_bg; A_v_bg]``, ``J_a = -[0; A_p_ba; A_v_ba]``; each column is then
    ``J_w dw_I/dx + J_a da_I/dx`` (seed "IMU Reading Linearization")."""
    Jw = np.zeros((9, 3))
    Ja = np.zeros((9, 3))
    for i in range(3):
        for j in range(3):
            Jw[i, j] = -A[1, i, j]
            Jw[3 + i, j] = -A[3, i, j]
            Jw[6 + i, j] = -A[6, i, j]
            Ja[3 + i, j] = -A[4, i, j]
            Ja[6 + i, j] = -A[7, i, j]
    RwDwTg = RwDw @ Tg
    B = np.zeros((9, 6))
    B[:, 0:3] = -(Jw @ RwDw)
    B[:, 3:6] = Jw @ (RwDwTg @ RaDa) - Ja @ RaDa
    n = intrinsic_block_size(calib, g_sens)
    C = np.zeros((9, n))
    if n == 0:
        return B, C
    C[:, 0:6] = Jw @ (Rw @ triangular_jacobian(model, w_raw))
    Hda_a = Ra @ triangular_jacobian(model, a_raw)
    C[:, 6:12] = Ja @ Hda_a - Jw @ (RwDwTg @ Hda_a)
    c = 12
    if g_sens:
        for k in range(3):   # d(T_g a_I)/d(column k of T_g) = a_I[k] I
            C[:, c + 3 * k:c + 3 * k + 3] = -a_I[k] * (Jw @ RwDw)
        c += 9
    if model == IMU_MODEL_KALIBR:   # R_w = (I - [dth]x) R_w_hat: dw_I = [w_I]x dth
        C[:, c:c + 3] = Jw @ skew_x(w_I)
    else:                            # da_I = [a_I]x dth, and through T_g into w_I
        Sa = skew_x(a_I)
        C[:, c:c + 3] = Ja @ Sa - Jw @ (RwDwTg @ Sa)
    return B, C


@njit(cache=True)
def propagate_imu_interval_intrinsics(x, x_fej, ts, wms, ams, gravity_mag, method, do_fej, noise,
                                      model, dw, da, tg, q_GYROtoIMU, q_ACCtoIMU, calib, g_sens):
    """:func:`propagate_imu_interval` with the readings corrected by the IMU intrinsics.

    Returns ``(x_new (16,), Phi (15 x (15+n)), Qd (15x15))``: ``Phi`` maps the error of
    ``[IMU (15), intrinsics (n)]`` (n = :func:`intrinsic_block_size`; the intrinsics are
    constant, their rows of the transition are ``[0 I]``) to the new IMU error, and
    ``P+ = Phi_full P Phi_full^T + Qd`` on the IMU block. ``tg`` is ``T_g`` column-wise.
    """
    g = np.array([0.0, 0.0, gravity_mag])
    Dw = triangular_matrix(model, dw)
    Da = triangular_matrix(model, da)
    Tg = np.empty((3, 3))
    for j in range(3):
        for i in range(3):
            Tg[i, j] = tg[3 * j + i]
    Rw = quat_2_rot(q_GYROtoIMU)
    Ra = quat_2_rot(q_ACCtoIMU)
    RwDw = Rw @ Dw
    RaDa = Ra @ Da
    n = intrinsic_block_size(calib, g_sens)
    q, p, v, bg, ba, qL, pL, vL = _imu_state_and_linearization(x, x_fej, do_fej)
    Phi = np.zeros((15, 15 + n))
    for i in range(15):
        Phi[i, i] = 1.0
    Qd = np.zeros((15, 15))
    A = np.zeros((8, 3, 3))
    F = np.zeros((15, 15))
    sw2 = noise[0] * noise[0]
    sa2 = noise[1] * noise[1]
    for k in range(ts.shape[0] - 1):
        dt = ts[k + 1] - ts[k]
        w1, a1, wr1, ar1 = corrected_reading(wms[k], ams[k], bg, ba, RwDw, RaDa, Tg)
        if method == METHOD_RK4:
            w2, a2, wr2, ar2 = corrected_reading(wms[k + 1], ams[k + 1], bg, ba, RwDw, RaDa, Tg)
            nq, np_, nv = imu_mean_rk4(q, p, v, w1, a1, w2, a2, dt, g)
            # the corrections are affine in the readings: the mean reading's correction
            w_lin = 0.5 * (w1 + w2)
            a_lin = 0.5 * (a1 + a2)
            wr_lin = 0.5 * (wr1 + wr2)
            ar_lin = 0.5 * (ar1 + ar2)
        elif method == METHOD_ANALYTICAL:
            nq, np_, nv = imu_mean_analytical(q, p, v, w1, a1, dt, g)
            w_lin, a_lin, wr_lin, ar_lin = w1, a1, wr1, ar1
        else:
            nq, np_, nv = imu_mean_discrete(q, p, v, w1, a1, dt, g)
            w_lin, a_lin, wr_lin, ar_lin = w1, a1, wr1, ar1
        step_blocks(method, quat_2_rot(qL), pL, vL, nq, np_, nv, w_lin, a_lin, dt, g, A)
        B, C = intrinsic_step_jacobians(model, calib, g_sens, A, w_lin, a_lin, wr_lin, ar_lin,
                                        Rw, Ra, RwDw, RaDa, Tg)
        F[:, :] = 0.0
        for i in range(3):
            for j in range(3):
                F[i, j] = A[0, i, j]
                F[3 + i, j] = A[2, i, j]
                F[6 + i, j] = A[5, i, j]
            F[3 + i, 3 + i] = 1.0
            F[3 + i, 6 + i] = dt
            F[6 + i, 6 + i] = 1.0
        for i in range(9):
            for j in range(6):
                F[i, 9 + j] = B[i, j]
        for i in range(9, 15):
            F[i, i] = 1.0
        Phi_new = F @ Phi
        for i in range(9):
            for j in range(n):
                Phi_new[i, 15 + j] += C[i, j]
        Phi = Phi_new
        Qd = F @ Qd @ F.T
        # noise enters like the biases (seed: H_n = H_b)
        for r in range(9):
            for c in range(r, 9):
                s = 0.0
                for m in range(3):
                    s += sw2 / dt * B[r, m] * B[c, m] + sa2 / dt * B[r, 3 + m] * B[c, 3 + m]
                Qd[r, c] += s
                if c != r:
                    Qd[c, r] += s
        for i in range(3):
            Qd[9 + i, 9 + i] += noise[2] * noise[2] * dt
            Qd[12 + i, 12 + i] += noise[3] * noise[3] * dt
        Qd = 0.5 * (Qd + Qd.T)
        q, p, v = nq, np_, nv
        qL, pL, vL = nq, np_, nv
    return _imu_state_vector(q, p, v, bg, ba), Phi, Qd


@njit(cache=True)
def apply_block_propagation(P, i0, Phi, Qd):
    """In place: the IMU block (rows ``i0 .. i0+15``) and the intrinsics right after it
    (``Phi`` is 15 x m, m = 15 + n) propagated by ``[[Phi], [0 I]]``:
    ``P_II <- Phi P_BB Phi^T + Qd``, ``P_Ix <- Phi P_Bx`` for every other column x
    (the intrinsic columns included); the intrinsic rows among themselves are unchanged."""
    m = Phi.shape[1]
    T = Phi @ np.ascontiguousarray(P[i0:i0 + m, :])          # 15 x N
    PII = np.ascontiguousarray(T[:, i0:i0 + m]) @ Phi.T
    N = P.shape[0]
    for c in range(N):
        if i0 <= c < i0 + 15:
            continue
        for i in range(15):
            P[i0 + i, c] = T[i, c]
            P[c, i0 + i] = T[i, c]
    for i in range(15):
        for j in range(i, 15):
            s = 0.5 * (PII[i, j] + PII[j, i]) + 0.5 * (Qd[i, j] + Qd[j, i])
            P[i0 + i, i0 + j] = s
            P[i0 + j, i0 + i] = s
