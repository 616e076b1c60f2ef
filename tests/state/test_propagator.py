"""IMU propagation: buffer, interpolation, Phi/Qd vs finite differences, integration accuracy,
covariance kernel vs dense formula, clone timing and a Monte-Carlo NEES consistency check."""
import warnings

import numpy as np
import pytest

from openvins_py.state import Propagator, State, StateHelper
from openvins_py.state import kernels as K
from openvins_py.state.options import StateOptions
from openvins_py.state.propagator import select_imu_readings
from openvins_py.utils.quat_ops import exp_so3, log_so3, quat_2_rot, quat_multiply, rot_2_quat, \
    rotvec_2_quat, skew_x
from openvins_py.utils.sensor_calib import ImuNoises
from _state_test_helpers import fd_discrete_noise

G = 9.81
NOISE = np.array([1.6968e-04, 2.0e-3, 1.9393e-05, 3.0e-3])  # [w, a, wb, ab] (rpng_sim)
METHODS = ("discrete", "rk4", "analytical")


def boxplus(x, e):
    """``x (+) e``: left quaternion error (``R = exp(-dtheta) R_hat``), additive for the rest."""
    y = x.copy()
    y[0:4] = quat_multiply(rotvec_2_quat(e[0:3]), x[0:4])
    y[4:16] = x[4:16] + e[3:15]
    return y


def boxminus(xa, xb):
    e = np.empty(15)
    e[0:3] = -log_so3(quat_2_rot(xa[0:4]) @ quat_2_rot(xb[0:4]).T)
    e[3:15] = xa[4:16] - xb[4:16]
    return e


def _random_imu_problem(seed, n=21, T=0.05):
    rng = np.random.default_rng(seed)
    x = np.concatenate([rot_2_quat(exp_so3(rng.normal(size=3))), rng.normal(size=6),
                        0.01 * rng.normal(size=3), 0.05 * rng.normal(size=3)])
    ts = np.linspace(0.0, T, n)
    wms = np.array([0.8, -0.5, 1.2]) + 0.3 * np.sin(ts[:, None] * np.array([20.0, 30.0, 40.0]))
    ams = np.array([0.5, 0.2, 9.81]) + np.cos(ts[:, None] * np.array([10.0, 25.0, 35.0]))
    return x, ts, wms, ams


def _prop(x, ts, wms, ams, code, x_fej=None):
    return K.propagate_imu_interval(x, x if x_fej is None else x_fej, ts, wms, ams, G, code,
                                    True, NOISE)


# ---------------------------------------------------------------- buffer and selection
def test_feed_imu_validation_and_pruning():
    prop = Propagator(ImuNoises(), G, "rk4", True)
    for k in range(100):
        prop.feed_imu(0.01 * k, [0, 0, 0], [0, 0, G])
    with pytest.raises(ValueError, match="non-increasing IMU time t=0.5"):
        prop.feed_imu(0.5, [0, 0, 0], [0, 0, G])
    with pytest.raises(ValueError, match="non-finite IMU reading at t=1.5"):
        prop.feed_imu(1.5, [0, np.nan, 0], [0, 0, G])
    prop.feed_imu(1.0, [0, 0, 0], [0, 0, G], oldest_time=0.5)
    t = prop.imu_data.t
    assert t[0] >= 0.4 - 1e-12 and t[0] < 0.41 and t[-1] == 1.0
    with pytest.raises(ValueError, match="integration"):
        Propagator(ImuNoises(), G, "euler", True)


def test_select_imu_readings_interpolates_ends():
    ts = np.arange(0.0, 1.0, 0.1)
    wm = np.column_stack([ts, 2 * ts, -ts])
    am = np.column_stack([ts ** 0, ts, 3 * ts])
    d = select_imu_readings((ts, wm, am), 0.25, 0.62)
    np.testing.assert_allclose(d.t, [0.25, 0.3, 0.4, 0.5, 0.6, 0.62])
    # linear interpolation (~4 roundings) vs the exact line, values <= 3: a few ulps of 3
    # (~7e-16 each) -- 1e-15 sat below that bound; a wrong weight would be off by >= 1e-3
    np.testing.assert_allclose(d.wm, np.column_stack([d.t, 2 * d.t, -d.t]), atol=1e-14)
    np.testing.assert_allclose(d.am, np.column_stack([d.t ** 0, d.t, 3 * d.t]), atol=1e-14)
    d = select_imu_readings((ts, wm, am), 0.3, 0.5)  # exact sample times
    np.testing.assert_allclose(d.t, [0.3, 0.4, 0.5])
    with pytest.warns(RuntimeWarning, match="does not cover"):
        d = select_imu_readings((ts, wm, am), 0.85, 1.2)
    np.testing.assert_allclose(d.t, [0.85, 0.9, 1.2])
    np.testing.assert_allclose(d.wm[-1], wm[-1])
    with pytest.raises(ValueError, match="no IMU data"):
        select_imu_readings((np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))), 0, 1)


# ---------------------------------------------------------------- Phi and Qd
@pytest.mark.parametrize("method", METHODS)
def test_phi_matches_finite_differences(method):
    code = K.METHOD_CODES[method]
    x, ts, wms, ams = _random_imu_problem(0)
    x_new, Phi, _ = _prop(x, ts, wms, ams, code)
    eps = 1e-6
    Phi_fd = np.empty((15, 15))
    for j in range(15):
        e = np.zeros(15)
        e[j] = eps
        xp = _prop(boxplus(x, e), ts, wms, ams, code, x_fej=boxplus(x, e))[0]
        xm = _prop(boxplus(x, -e), ts, wms, ams, code, x_fej=boxplus(x, -e))[0]
        Phi_fd[:, j] = (boxminus(xp, x_new) - boxminus(xm, x_new)) / (2 * eps)
    # Discrete and analytical: Phi is the exact Jacobian of the mean map. RK4: the within-step
    # bias couplings assume constant rates (readings vary linearly): small relative error.
    tol = 1e-8 if method != "rk4" else 1e-4
    for bi in range(5):
        for bj in range(5):
            blk = np.s_[3 * bi:3 * bi + 3, 3 * bj:3 * bj + 3]
            scale = max(np.abs(Phi_fd[blk]).max(), 1e-3)
            assert np.abs(Phi[blk] - Phi_fd[blk]).max() <= tol * scale + 1e-9, (method, bi, bj)
    # The bias couplings matter: a bias-blind Phi would fail the same check for RK4.
    assert np.abs(Phi_fd[6:9, 9:12]).max() > 1e-3 if method != "discrete" else True


def test_phi_uses_first_estimates():
    code = K.METHOD_CODES["rk4"]
    x, ts, wms, ams = _random_imu_problem(1)
    x_fej = boxplus(x, np.r_[1e-2, -2e-2, 1e-2, 0.1, 0.2, -0.1, 0.05, 0.0, 0.1, np.zeros(6)])
    x_new, Phi, _ = _prop(x, ts, wms, ams, code, x_fej=x_fej)
    x_new2, Phi2, _ = _prop(x, ts, wms, ams, code)
    np.testing.assert_array_equal(x_new, x_new2)  # FEJ changes the Jacobian, never the mean
    R_fej = quat_2_rot(x_fej[0:4])
    # First step linearized at fej: the orientation block is R_new R_fej^T composed along
    # the interval, i.e. R_new R_fej^T for the total.
    np.testing.assert_allclose(Phi[0:3, 0:3], quat_2_rot(x_new[0:4]) @ R_fej.T, atol=1e-12)
    # Position/velocity rows use the fej p, v: -[(p+ - p_fej - v_fej dt + g dt^2/2)]x R_fej^T.
    T = ts[-1] - ts[0]
    gvec = np.array([0.0, 0.0, G])
    dv = x_new[7:10] - x_fej[7:10] + gvec * T
    np.testing.assert_allclose(Phi[6:9, 0:3], -skew_x(dv) @ R_fej.T, atol=1e-9)
    assert np.abs(Phi - Phi2).max() > 1e-3


@pytest.mark.parametrize("method", ("discrete", "analytical"))
def test_qd_matches_noise_jacobians(method):
    """Qd = sum_k (dx_N/dn_k) Qc/dt (dx_N/dn_k)^T for white noise on each zero-order-hold
    reading (finite differences of the mean), plus the bias random walks propagated by Phi."""
    code = K.METHOD_CODES[method]
    x, ts, wms, ams = _random_imu_problem(2, n=9, T=0.02)
    x_new, Phi, Qd = _prop(x, ts, wms, ams, code)
    Q_ref = fd_discrete_noise(lambda x_, t_, w_, a_: _prop(x_, t_, w_, a_, code)[:2],
                              x, ts, wms, ams, NOISE, boxminus)
    np.testing.assert_allclose(Qd, Q_ref, rtol=0, atol=1e-6 * np.abs(Q_ref).max())
    np.testing.assert_array_equal(Qd, Qd.T)


# ---------------------------------------------------------------- integration accuracy
def _fine(x, ts, wms, ams, code, sub):
    """Reference: the same step rule on ``sub`` substeps of linearly interpolated readings."""
    t_f = np.concatenate([np.linspace(ts[k], ts[k + 1], sub + 1)[:-1] for k in range(ts.size - 1)] + [ts[-1:]])
    w_f = np.column_stack([np.interp(t_f, ts, wms[:, i]) for i in range(3)])
    a_f = np.column_stack([np.interp(t_f, ts, ams[:, i]) for i in range(3)])
    return _prop(x, t_f, w_f, a_f, code)[0]


def test_rk4_mean_vs_fine_step_reference():
    x, ts, wms, ams = _random_imu_problem(3, n=41, T=0.1)
    x_rk4 = _prop(x, ts, wms, ams, K.METHOD_RK4)[0]
    x_ref = _fine(x, ts, wms, ams, K.METHOD_RK4, 16)
    err = boxminus(x_rk4, x_ref)
    assert np.abs(err[0:3]).max() < 1e-10 and np.abs(err[3:9]).max() < 1e-10
    x_disc = _prop(x, ts, wms, ams, K.METHOD_DISCRETE)[0]
    assert np.abs(boxminus(x_disc, x_ref)[3:9]).max() > 1e-5  # the check can tell methods apart


def test_analytical_is_exact_for_constant_readings():
    """With piecewise-constant readings the analytical step is the exact flow: it equals the
    limit of many tiny zero-order-hold steps."""
    x, ts, wms, ams = _random_imu_problem(4, n=11, T=0.05)
    x_an = _prop(x, ts, wms, ams, K.METHOD_ANALYTICAL)[0]
    x_ref = x.copy()
    for k in range(ts.size - 1):  # fine RK4 on each interval with its reading held constant
        t_f = np.linspace(ts[k], ts[k + 1], 33)
        x_ref = _prop(x_ref, t_f, np.tile(wms[k], (33, 1)), np.tile(ams[k], (33, 1)),
                      K.METHOD_RK4)[0]
    err = boxminus(x_an, x_ref)
    assert np.abs(err).max() < 1e-11
    assert np.abs(boxminus(_prop(x, ts, wms, ams, K.METHOD_DISCRETE)[0], x_ref)).max() > 1e-4


# ---------------------------------------------------------------- state-level propagation
def _state_with_clones(rng, **opts):
    state = State(StateOptions(**opts), None, 0.0)
    x, _, _, _ = _random_imu_problem(5)
    state.imu.set_value(x)
    state.imu.set_fej(x)
    for k in range(3):
        state.timestamp = -0.3 + 0.1 * k
        StateHelper.augment_clone(state, np.zeros(3))
    n = state.max_covariance_size()
    A = rng.normal(size=(n, n))
    state.Cov = 1e-2 * (A @ A.T / n + 0.1 * np.eye(n))
    state.timestamp = 0.0
    return state


def _feed(prop, t_end=1.0, rate=200.0):
    _, _, wms, ams = _random_imu_problem(6, n=int(t_end * rate) + 1, T=t_end)
    ts = np.linspace(0.0, t_end, int(t_end * rate) + 1) - 0.02
    prop.feed_imu_batch(ts, wms, ams)


def test_covariance_kernel_matches_dense():
    rng = np.random.default_rng(7)
    state = _state_with_clones(rng)
    prop = Propagator(ImuNoises(), G, "rk4", True)
    _feed(prop)
    P = state.Cov.copy()
    x0, fej0 = state.imu.value.copy(), state.imu.fej.copy()
    data = select_imu_readings(prop.imu_data, 0.0, 0.05)
    _, Phi, Qd = K.propagate_imu_interval(x0, fej0, data.t, data.wm, data.am, G, K.METHOD_RK4,
                                          True, prop.noise_vector)
    n = P.shape[0]
    F = np.eye(n)
    F[0:15, 0:15] = Phi
    Qf = np.zeros((n, n))
    Qf[0:15, 0:15] = Qd
    P_ref = F @ P @ F.T + Qf
    prop.propagate(state, 0.05)
    np.testing.assert_allclose(state.Cov, P_ref, atol=1e-14 * np.abs(P_ref).max() * n)
    np.testing.assert_array_equal(state.Cov, state.Cov.T)
    assert state.timestamp == 0.05
    np.testing.assert_array_equal(state.imu.fej, state.imu.value)


def test_propagate_and_clone_with_time_offset():
    rng = np.random.default_rng(8)
    state = _state_with_clones(rng, do_calib_camera_timeoffset=True)
    state.calib_dt_CAMtoIMU.set_value([0.01])
    prop = Propagator(ImuNoises(), G, "analytical", False)
    prop.last_prop_time_offset = 0.01
    _feed(prop)
    ref_state = _copy_state(state)
    ref_prop = Propagator(ImuNoises(), G, "analytical", False)
    _feed(ref_prop)
    # Reference: plain propagation over the IMU-clock interval [0.01, 0.06].
    data = select_imu_readings(ref_prop.imu_data, 0.01, 0.06)
    x_ref, _, _ = K.propagate_imu_interval(ref_state.imu.value, ref_state.imu.fej, data.t,
                                           data.wm, data.am, G, K.METHOD_ANALYTICAL, False,
                                           ref_prop.noise_vector)
    n_before = state.max_covariance_size()
    last_w = prop.propagate_and_clone(state, 0.05)
    # the same kernel on the same selected readings: equal to rounding of the end stamp only
    np.testing.assert_allclose(state.imu.value, x_ref, atol=1e-15)
    np.testing.assert_allclose(last_w, data.wm[-1] - x_ref[10:13])
    clone = state.clones_IMU[0.05]
    assert state.timestamp == 0.05 and clone.id == n_before
    np.testing.assert_array_equal(clone.value, state.imu.pose().value)
    P = state.Cov
    tid = state.calib_dt_CAMtoIMU.id
    J = np.concatenate([last_w, state.imu.vel()])
    # a sum of two products computed in the kernel (possibly FMA-contracted) and here: a few
    # ulps of the terms, not a fixed 1e-15 that ignores their magnitude
    eps = np.finfo(float).eps
    np.testing.assert_allclose(P[clone.id:clone.id + 6, tid], P[0:6, tid] + J * P[tid, tid], rtol=0,
                               atol=8 * eps * (np.abs(P[0:6, tid]) + np.abs(J) * P[tid, tid]).max())
    with pytest.raises(ValueError, match="already at time"):
        prop.propagate_and_clone(state, 0.05)
    with pytest.raises(ValueError, match="backwards"):
        prop.propagate_and_clone(state, 0.04)


def _copy_state(state):
    import copy
    return copy.deepcopy(state)


def test_fast_state_propagate_leaves_state_untouched():
    rng = np.random.default_rng(9)
    state = _state_with_clones(rng)
    prop = Propagator(ImuNoises(), G, "rk4", True)
    _feed(prop)
    before = _copy_state(state)
    plus, cov = prop.fast_state_propagate(state, 0.07)
    np.testing.assert_array_equal(state.Cov, before.Cov)
    np.testing.assert_array_equal(state.imu.value, before.imu.value)
    assert state.timestamp == before.timestamp and plus.shape == (13,) and cov.shape == (12, 12)
    prop.propagate(state, 0.07)
    # fast_state_propagate and propagate call the same two kernels on the same readings, so
    # they agree to the last bit on any CPU (1e-15 only allows a harmless last-ulp change)
    np.testing.assert_allclose(plus[0:10], state.imu.value[0:10], atol=1e-15)
    np.testing.assert_allclose(cov[0:9, 0:9], state.Cov[0:9, 0:9], atol=1e-15)
    np.testing.assert_allclose(cov[0:9, 9:12], -state.Cov[0:9, 9:12], atol=1e-15)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


# ---------------------------------------------------------------- NEES consistency
def test_propagation_nees_monte_carlo():
    """IMU-only propagation over 10 s at 400 Hz, 200 seeded runs: the mean 15-dof NEES of the
    final state must be close to 15 (expected spread of the mean: +-0.4)."""
    rate, T, runs = 400.0, 10.0, 200
    noises = ImuNoises(sigma_w=NOISE[0], sigma_wb=NOISE[2], sigma_a=NOISE[1], sigma_ab=NOISE[3],
                       update_rate=rate)
    # Truth: constant body rate, sinusoidal position (closed form at every time).
    w_true = np.array([0.3, -0.2, 0.5])
    amp, om = np.array([1.0, 0.5, 0.3]), np.array([0.6, 0.9, 1.3])
    R0 = exp_so3(np.array([0.2, -0.1, 0.4]))
    gvec = np.array([0.0, 0.0, G])

    def truth(t):
        return (exp_so3(-w_true * t) @ R0, amp * np.sin(om * t), amp * om * np.cos(om * t),
                -amp * om ** 2 * np.sin(om * t))

    ts = np.arange(int(T * rate) + 1) / rate
    a_body = np.array([truth(t)[0] @ (truth(t)[3] + gvec) for t in ts])
    P0 = np.diag(np.r_[[0.01] * 3, [0.1] * 3, [0.05] * 3, [1e-3] * 3, [1e-2] * 3]) ** 2
    L0 = np.linalg.cholesky(P0)
    bg0, ba0 = np.array([1e-3, -2e-3, 5e-4]), np.array([0.02, -0.01, 0.03])
    dt = 1.0 / rate
    R_T, p_T, v_T, _ = truth(T)
    R_0, p_0, v_0, _ = truth(0.0)
    nees = []
    for seed in range(runs):
        rng = np.random.default_rng(1000 + seed)
        n = ts.size
        walk = rng.normal(size=(2, n - 1, 3)) * np.sqrt(dt)
        bg = bg0 + np.vstack([np.zeros(3), np.cumsum(noises.sigma_wb * walk[0], axis=0)])
        ba = ba0 + np.vstack([np.zeros(3), np.cumsum(noises.sigma_ab * walk[1], axis=0)])
        white = rng.normal(size=(2, n, 3)) / np.sqrt(dt)
        wm = w_true + bg + noises.sigma_w * white[0]
        am = a_body + ba + noises.sigma_a * white[1]
        e0 = L0 @ rng.normal(size=15)
        x = np.concatenate([quat_multiply(rotvec_2_quat(-e0[0:3]), rot_2_quat(R_0)),
                            p_0 - e0[3:6], v_0 - e0[6:9], bg0 - e0[9:12], ba0 - e0[12:15]])
        state = State(StateOptions(integration="rk4"), None, 0.0)
        state.imu.set_value(x)
        state.imu.set_fej(x)
        state.Cov[:] = P0
        state.timestamp = 0.0
        prop = Propagator(noises, G, "rk4", True)
        prop.feed_imu_batch(ts, wm, am)
        for k in range(1, 101):  # ten "camera" intervals per second
            prop.propagate(state, 0.1 * k)
        xe = state.imu.value
        e = np.concatenate([-log_so3(R_T @ quat_2_rot(xe[0:4]).T), p_T - xe[4:7], v_T - xe[7:10],
                            bg[-1] - xe[10:13], ba[-1] - xe[13:16]])
        nees.append(e @ np.linalg.solve(state.Cov, e))
    mean_nees = float(np.mean(nees))
    print(f"propagation NEES mean over {runs} runs: {mean_nees:.3f}")
    assert 12.0 <= mean_nees <= 18.0
