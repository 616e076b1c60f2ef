"""Initializer kernels against independent references: analytic trajectory truth, finite
differences and a Monte Carlo of the preintegration noise."""
import numpy as np
import pytest

from openvins_py.init import kernels as K
from openvins_py.init.synthetic import AnalyticTrajectory, default_camera
from openvins_py.utils.quat_ops import exp_so3, log_so3, quat_2_rot

G = np.array([0.0, 0.0, 9.81])


def _imu_from_traj(traj, t0, t1, rate, bg=np.zeros(3), ba=np.zeros(3)):
    ts = np.arange(t0, t1 + 0.5 / rate, 1.0 / rate)
    imu = np.zeros((ts.size, 7))
    for i, t in enumerate(ts):
        R, _, _, a, w = traj.pose(t)
        imu[i] = [t, *(w + bg), *(R @ (a + G) + ba)]
    return imu


def test_imu_segment_interpolates_the_ends():
    imu = np.column_stack([np.arange(10) * 0.1, np.arange(60, dtype=float).reshape(10, 6)])
    seg = K.imu_segment(imu, 0.25, 0.61)
    assert seg[0, 0] == pytest.approx(0.25) and seg[-1, 0] == pytest.approx(0.61)
    np.testing.assert_allclose(seg[0, 1:], 0.5 * (imu[2, 1:] + imu[3, 1:]), atol=1e-12)
    np.testing.assert_allclose(seg[-1, 1:], 0.9 * imu[6, 1:] + 0.1 * imu[7, 1:], atol=1e-12)
    np.testing.assert_allclose(seg[1:-1, 0], [0.3, 0.4, 0.5, 0.6])
    # an end on a reading is not duplicated
    seg2 = K.imu_segment(imu, 0.3, 0.5)
    np.testing.assert_allclose(seg2[:, 0], [0.3, 0.4, 0.5])


def test_preintegration_matches_the_analytic_trajectory():
    traj = AnalyticTrajectory()
    bg = np.array([0.01, -0.02, 0.015])
    ba = np.array([0.1, -0.05, 0.08])
    t0, t1 = 0.3, 1.9
    imu = _imu_from_traj(traj, 0.0, 2.0, 500.0, bg, ba)
    seg = K.imu_segment(imu, t0, t1)
    dR, alpha, beta = K.preintegrate(seg, bg, ba, 0.0, 0.0, 0.0, 0.0, False)[:3]
    R0, p0, v0, _, _ = traj.pose(t0)
    R1, p1, v1, _, _ = traj.pose(t1)
    dT = t1 - t0
    ang_err = np.linalg.norm(log_so3(np.ascontiguousarray(dR @ (R1 @ R0.T).T)))
    assert ang_err < 1e-6
    np.testing.assert_allclose(beta, R0 @ (v1 - v0 + G * dT), atol=2e-6)
    np.testing.assert_allclose(alpha, R0 @ (p1 - p0 - v0 * dT + 0.5 * G * dT ** 2), atol=2e-6)
    # a wrong bias must show up
    beta_bad = K.preintegrate(seg, bg, ba + 0.01, 0.0, 0.0, 0.0, 0.0, False)[2]
    assert np.linalg.norm(beta_bad - beta) > 0.01


def test_preintegration_bias_jacobians_match_finite_differences():
    traj = AnalyticTrajectory()
    imu = _imu_from_traj(traj, 0.0, 1.0, 200.0)
    seg = K.imu_segment(imu, 0.1, 0.9)
    bg = np.array([0.003, -0.002, 0.001])
    ba = np.array([0.02, 0.01, -0.03])
    out = K.preintegrate(seg, bg, ba, 0.0, 0.0, 0.0, 0.0, False)
    dR, alpha, beta, dR_dbg, dB_bg, dB_ba, dA_bg, dA_ba = out[:8]
    h = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        p = K.preintegrate(seg, bg + e, ba, 0.0, 0.0, 0.0, 0.0, False)
        m = K.preintegrate(seg, bg - e, ba, 0.0, 0.0, 0.0, 0.0, False)
        # dR(bg + d) = exp(-dR_dbg d) dR  ->  -log(dR(bg+d) dR^T) / h = column of dR_dbg
        col = -0.5 * (log_so3(np.ascontiguousarray(p[0] @ dR.T))
                      - log_so3(np.ascontiguousarray(m[0] @ dR.T))) / h
        np.testing.assert_allclose(col, dR_dbg[:, i], atol=1e-6)
        np.testing.assert_allclose((p[2] - m[2]) / (2 * h), dB_bg[:, i], atol=1e-5)
        np.testing.assert_allclose((p[1] - m[1]) / (2 * h), dA_bg[:, i], atol=1e-5)
        p = K.preintegrate(seg, bg, ba + e, 0.0, 0.0, 0.0, 0.0, False)
        m = K.preintegrate(seg, bg, ba - e, 0.0, 0.0, 0.0, 0.0, False)
        np.testing.assert_allclose((p[2] - m[2]) / (2 * h), dB_ba[:, i], atol=1e-6)
        np.testing.assert_allclose((p[1] - m[1]) / (2 * h), dA_ba[:, i], atol=1e-6)
    assert np.linalg.norm(dB_bg) > 0.1 and np.linalg.norm(dR_dbg) > 0.5


def test_preintegration_covariance_matches_monte_carlo():
    """Sample covariance of the factor residual [theta, beta, alpha, bg, ba] (truth minus
    measurement) over noisy realizations vs the propagated covariance."""
    rng = np.random.default_rng(3)
    traj = AnalyticTrajectory()
    rate = 200.0
    dt = 1.0 / rate
    clean = _imu_from_traj(traj, 0.0, 0.5, rate)
    n = clean.shape[0]
    # large noises so that the discretization error is negligible against them
    sw, sa, swb, sab = 2e-3, 2e-2, 2e-3, 5e-2
    zeros = np.zeros(3)
    ref = K.preintegrate(clean, zeros, zeros, sw, sa, swb, sab, True)
    dR_t, alpha_t, beta_t, cov = ref[0], ref[1], ref[2], ref[8]
    n_mc = 1500
    res = np.zeros((n_mc, 15))
    for m in range(n_mc):
        bgw = np.vstack([zeros, np.cumsum(swb * np.sqrt(dt) * rng.standard_normal((n - 1, 3)), 0)])
        baw = np.vstack([zeros, np.cumsum(sab * np.sqrt(dt) * rng.standard_normal((n - 1, 3)), 0)])
        noisy = clean.copy()
        noisy[:, 1:4] += bgw + sw / np.sqrt(dt) * rng.standard_normal((n, 3))
        noisy[:, 4:7] += baw + sa / np.sqrt(dt) * rng.standard_normal((n, 3))
        meas = K.preintegrate(noisy, zeros, zeros, 0.0, 0.0, 0.0, 0.0, False)
        res[m, 0:3] = log_so3(np.ascontiguousarray(meas[0] @ dR_t.T))
        res[m, 3:6] = beta_t - meas[2]
        res[m, 6:9] = alpha_t - meas[1]
        res[m, 9:12] = bgw[-1]
        res[m, 12:15] = baw[-1]
    S = np.cov(res.T)
    ratio = np.diag(S) / np.diag(cov)
    assert np.all(ratio > 0.8) and np.all(ratio < 1.25), ratio
    # cross terms: correlation coefficients agree
    sd = np.sqrt(np.diag(cov))
    corr_model = cov / np.outer(sd, sd)
    sd_s = np.sqrt(np.diag(S))
    corr_mc = S / np.outer(sd_s, sd_s)
    assert np.max(np.abs(corr_model - corr_mc)) < 0.12


def _rand_rot(rng):
    return exp_so3(rng.normal(0, 1.0, 3))


def _numeric_jac(fun, x0, retract, n, h=1e-7):
    f0 = fun(x0)
    J = np.zeros((f0.size, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        J[:, i] = (fun(retract(x0, e)) - fun(retract(x0, -e))) / (2 * h)
    return J


def _ret_clone(x, e):
    R, p, v, bg, ba = x
    return (exp_so3(np.ascontiguousarray(-e[0:3])) @ R, p + e[3:6], v + e[6:9], bg + e[9:12],
            ba + e[12:15])


def test_inertial_factor_jacobians_match_finite_differences():
    rng = np.random.default_rng(7)
    c0 = (_rand_rot(rng), rng.normal(size=3), rng.normal(size=3), rng.normal(0, .01, 3),
          rng.normal(0, .1, 3))
    c1 = (_rand_rot(rng), rng.normal(size=3), rng.normal(size=3), rng.normal(0, .01, 3),
          rng.normal(0, .1, 3))
    dT = 0.4
    meas = (exp_so3(rng.normal(0, .5, 3)), rng.normal(size=3), rng.normal(size=3),
            rng.normal(0, .5, (3, 3)), rng.normal(size=(3, 3)), rng.normal(size=(3, 3)),
            rng.normal(size=(3, 3)), rng.normal(size=(3, 3)))
    bg_lin = np.zeros(3)
    ba_lin = np.zeros(3)

    def f(a, b):
        return K.inertial_factor(*a, *b, G, dT, *meas, bg_lin, ba_lin)

    r, J0, J1 = f(c0, c1)
    Jn0 = _numeric_jac(lambda x: f(x, c1)[0], c0, _ret_clone, 15)
    Jn1 = _numeric_jac(lambda x: f(c0, x)[0], c1, _ret_clone, 15)
    np.testing.assert_allclose(J0, Jn0, atol=2e-6)
    np.testing.assert_allclose(J1, Jn1, atol=2e-6)
    # residual definition: perfect states give zero residual
    R0, p0, v0, bg0, ba0 = c0
    R1 = exp_so3(np.array([0.1, 0.2, -0.3])) @ R0
    v1 = v0 + R0.T @ meas[2] - G * dT
    p1 = p0 + v0 * dT - 0.5 * G * dT ** 2 + R0.T @ meas[1]
    exact_meas = (R1 @ R0.T,) + meas[1:]
    r_exact = K.inertial_factor(R0, p0, v0, bg_lin, ba_lin, R1, p1, v1, bg_lin, ba_lin, G, dT,
                                *exact_meas, bg_lin, ba_lin)[0]
    np.testing.assert_allclose(r_exact, 0.0, atol=1e-12)


@pytest.mark.parametrize("model", ["radtan", "equidistant"])
def test_camera_factor_jacobians_match_finite_differences(model):
    rng = np.random.default_rng(11)
    cam = default_camera()
    if model == "equidistant":
        cam.model = "equidistant"
        cam.distortion = np.array([0.01, -0.005, 0.002, -0.001])
    R_ItoC = quat_2_rot(cam.q_ItoC)[None].copy()
    p_IinC = np.asarray(cam.p_IinC, float)[None].copy()
    codes = np.array([0 if model == "radtan" else 1])
    calibs = cam.calib8[None].copy()
    R = _rand_rot(rng)[None].copy()
    p = rng.normal(size=(1, 3))
    # a point 4 m in front of the camera
    p_C = np.array([0.3, -0.2, 4.0])
    pf = (R[0].T @ (R_ItoC[0].T @ (p_C - p_IinC[0])) + p[0])[None].copy()
    idx0 = np.zeros(1, dtype=np.int64)
    uv = np.array([[350.0, 240.0]])

    def run(Rx, px, pfx):
        Jac = np.zeros((2, 18))
        res = np.zeros(2)
        K.camera_factors(idx0, idx0, idx0, uv, Rx, px, pfx, R_ItoC, p_IinC, codes, calibs, 2.0,
                         np.array([0]), np.array([15]), 0, Jac, res)
        return res, Jac

    res, Jac = run(R, p, pf)
    h = 1e-7
    Jn = np.zeros((2, 18))
    for i in range(18):
        e = np.zeros(18)
        e[i] = h
        out = []
        for s in (1, -1):
            Rx = (exp_so3(np.ascontiguousarray(-s * e[0:3])) @ R[0])[None].copy()
            out.append(run(Rx, p + s * e[3:6], pf + s * e[15:18])[0])
        Jn[:, i] = (out[0] - out[1]) / (2 * h)
    np.testing.assert_allclose(Jac[:, :6], Jn[:, :6], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(Jac[:, 15:], Jn[:, 15:], rtol=1e-5, atol=1e-5)
    assert np.all(Jac[:, 6:15] == 0.0)
    # residual = (h(x) - z) / sigma with sigma = 1 / 2.0
    from openvins_py.cam import make_camera
    z = make_camera(cam.model, cam.intrinsics, cam.distortion, cam.resolution).distort(
        p_C[:2] / p_C[2])
    np.testing.assert_allclose(res, 2.0 * (z - uv[0]), atol=1e-9)


def test_linear_system_rows_vanish_at_the_truth():
    rng = np.random.default_rng(5)
    R_ItoC = _rand_rot(rng)[None].copy()
    p_IinC = rng.normal(0, .05, (1, 3))
    v0 = rng.normal(size=3)
    g0 = exp_so3(rng.normal(size=3)) @ G
    K_fr = 4
    dT = np.arange(K_fr) * 0.3
    dR = np.array([exp_so3(rng.normal(0, .2, 3)) for _ in range(K_fr)])
    dR[0] = np.eye(3)
    alpha = rng.normal(size=(K_fr, 3))
    alpha[0] = 0.0
    pf = rng.normal(0, 1, (2, 3)) + np.array([0, 0, 5.0])
    obs_f, obs_k, uvn = [], [], []
    for j in range(2):
        for k in range(K_fr):
            p_I = v0 * dT[k] - 0.5 * g0 * dT[k] ** 2 + alpha[k]  # I_k position in I0
            p_C = R_ItoC[0] @ dR[k] @ (pf[j] - p_I) + p_IinC[0]
            obs_f.append(j)
            obs_k.append(k)
            uvn.append(p_C[:2] / p_C[2])
    A, b = K.build_linear_system(np.array(obs_f), np.array(obs_k), np.zeros(len(obs_f), int),
                                 np.array(uvn), dR, alpha, dT, R_ItoC, p_IinC, 2)
    x = np.concatenate([v0, pf.ravel(), g0])
    np.testing.assert_allclose(A @ x - b, 0.0, atol=1e-10)
    x_bad = x.copy()
    x_bad[-3:] = G
    assert np.linalg.norm(A @ x_bad - b) > 1e-3
