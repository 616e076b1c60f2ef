"""IMU propagation with IMU intrinsics (kalibr and rpng models, seed "Analytical Propagation"):
the transition's IMU, bias and intrinsic columns and the noise against finite differences of
the mean map, the block covariance kernel against the dense formula, and the simulator's raw
readings against the model's correction."""
import numpy as np
import pytest

from openvins_py.sim.simulator import imu_readings_through_intrinsics, perturb_imu_intrinsics
from openvins_py.state import kernels as K
from openvins_py.utils.quat_ops import exp_so3, log_so3, quat_2_rot, quat_multiply, rot_2_quat, \
    rotvec_2_quat
from openvins_py.utils.sensor_calib import ImuIntrinsics, triangular_from_vec
from _state_test_helpers import fd_discrete_noise
from test_propagator import _random_imu_problem as _problem, boxminus, boxplus  # the IMU error (+)/(-) of the plain propagation's tests

G = 9.81
NOISE = np.array([1.6968e-04, 2.0e-3, 1.9393e-05, 3.0e-3])  # [w, a, wb, ab] (rpng_sim)
METHODS = ("discrete", "rk4", "analytical")
MODELS = ("kalibr", "rpng")


def _intrinsics(model, seed):
    """Clearly non-ideal intrinsics (5 % scale/skew, 0.01 g-sensitivity, 3 deg rotations)."""
    rng = np.random.default_rng(seed)
    tri = triangular_from_vec(model, np.ones(6)) != 0
    Dw = np.eye(3) + 0.05 * rng.normal(size=(3, 3)) * tri
    Da = np.eye(3) + 0.05 * rng.normal(size=(3, 3)) * tri
    return ImuIntrinsics.from_matrices(model, Dw, Da, 0.01 * rng.normal(size=(3, 3)),
                                       exp_so3(0.05 * rng.normal(size=3)),
                                       exp_so3(0.05 * rng.normal(size=3)))


def _prop(x, intr, ts, wms, ams, code, calib=True, g_sens=True):
    return K.propagate_imu_interval_intrinsics(
        x, x, ts, wms, ams, G, code, True, NOISE, intr.model_code, intr.dw, intr.da, intr.tg,
        intr.q_GYROtoIMU, intr.q_ACCtoIMU, calib, g_sens)


def intr_plus(intr, e, g_sens):
    """Intrinsics moved by the error ``e`` in the state's order: dw, da, [tg], dtheta of the
    model's rotation (``R = exp(-dtheta) R_hat``, the JPL left error)."""
    out = intr.copy()
    out.dw = intr.dw + e[0:6]
    out.da = intr.da + e[6:12]
    c = 12
    if g_sens:
        out.tg = intr.tg + e[12:21]
        c = 21
    dq = rotvec_2_quat(e[c:c + 3])
    if intr.model == "kalibr":
        out.q_GYROtoIMU = quat_multiply(dq, intr.q_GYROtoIMU)
    else:
        out.q_ACCtoIMU = quat_multiply(dq, intr.q_ACCtoIMU)
    return out


@pytest.mark.parametrize("g_sens", (True, False))
@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("method", METHODS)
def test_phi_with_intrinsics_matches_finite_differences(method, model, g_sens):
    code = K.METHOD_CODES[method]
    intr = _intrinsics(model, 3)
    x, ts, wms, ams = _problem(0)
    x_new, Phi, _ = _prop(x, intr, ts, wms, ams, code, True, g_sens)
    n = 15 + (24 if g_sens else 15)
    assert Phi.shape == (15, n)
    eps = 1e-6
    Phi_fd = np.empty((15, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = eps
        if j < 15:
            xp = _prop(boxplus(x, e[:15]), intr, ts, wms, ams, code, True, g_sens)[0]
            xm = _prop(boxplus(x, -e[:15]), intr, ts, wms, ams, code, True, g_sens)[0]
        else:
            xp = _prop(x, intr_plus(intr, e[15:], g_sens), ts, wms, ams, code, True, g_sens)[0]
            xm = _prop(x, intr_plus(intr, -e[15:], g_sens), ts, wms, ams, code, True, g_sens)[0]
        Phi_fd[:, j] = (boxminus(xp, x_new) - boxminus(xm, x_new)) / (2 * eps)
    # Discrete: Phi is the exact Jacobian of the zero-order-hold mean map, so only the central
    # difference's O(eps^2) and the cancellation eps_mach/eps (~1e-10 of the block scale)
    # remain. Analytical: the position's coupling to the rate error is integrated by Simpson's
    # rule (error ~(w dt)^4 relative, ~1e-6 here). RK4: the within-step couplings assume constant rates (the readings
    # vary linearly) and take the intrinsic sensitivities (H_Dw, H_Da, H_Tg depend on the
    # reading) at the step's mean reading: a relative error of the order of the reading's
    # change over a step (here ~3e-4; a wrong column is off by O(1)).
    tol = {"discrete": 1e-7, "analytical": 1e-5, "rk4": 1e-3}[method]
    blocks = [(0, 3), (3, 6), (6, 9), (9, 12), (12, 15)]
    blocks += [(15, 21), (21, 27)] + ([(27, 36)] if g_sens else []) + [(n - 3, n)]
    for r0 in (0, 3, 6, 9, 12):
        for c0, c1 in blocks:
            blk = np.s_[r0:r0 + 3, c0:c1]
            scale = max(np.abs(Phi_fd[blk]).max(), 1e-3)
            assert np.abs(Phi[blk] - Phi_fd[blk]).max() <= tol * scale + 1e-9, (method, r0, c0)
    # the intrinsics matter (a zero column block would fail above, but say it plainly)
    assert np.abs(Phi_fd[6:9, 15:]).max() > 1e-3


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("method", ("discrete", "analytical"))
def test_qd_with_intrinsics_matches_noise_jacobians(method, model):
    """Qd = sum_k (dx_N/dn_k) Qc/dt (dx_N/dn_k)^T for white noise on each raw reading (finite
    differences of the mean through the intrinsics), plus the bias random walks carried by the
    rest of the interval."""
    code = K.METHOD_CODES[method]
    intr = _intrinsics(model, 4)
    x, ts, wms, ams = _problem(2, n=9, T=0.02)
    x_new, Phi, Qd = _prop(x, intr, ts, wms, ams, code)
    Q_ref = fd_discrete_noise(lambda x_, t_, w_, a_: _prop(x_, intr, t_, w_, a_, code)[:2],
                              x, ts, wms, ams, NOISE, boxminus)
    # central differences: relative error ~1e-9 of the largest entry; 1e-6 leaves margin
    np.testing.assert_allclose(Qd, Q_ref, rtol=0, atol=1e-6 * np.abs(Q_ref).max())
    np.testing.assert_array_equal(Qd, Qd.T)


@pytest.mark.parametrize("i0", (0, 4))
def test_block_propagation_matches_dense_formula(i0):
    rng = np.random.default_rng(7)
    N, m = i0 + 15 + 24 + 10, 15 + 24
    L = rng.normal(size=(N, N))
    P = L @ L.T + N * np.eye(N)
    Phi = rng.normal(size=(15, m))
    Qd = rng.normal(size=(15, 15))
    Qd = Qd @ Qd.T
    F = np.eye(N)
    F[i0:i0 + 15, :] = 0.0
    F[i0:i0 + 15, i0:i0 + m] = Phi
    Q = np.zeros((N, N))
    Q[i0:i0 + 15, i0:i0 + 15] = Qd
    ref = F @ P @ F.T + Q
    out = P.copy()
    K.apply_block_propagation(out, i0, Phi, Qd)
    # a few products of N-term sums of O(|P||Phi|^2) values: rounding ~ N eps of that scale
    scale = np.abs(P).max() * np.abs(Phi).max() ** 2 * N
    np.testing.assert_allclose(out, ref, rtol=0, atol=64 * N * np.finfo(float).eps * scale)
    np.testing.assert_array_equal(out, out.T)


@pytest.mark.parametrize("model", MODELS)
def test_simulated_readings_invert_the_correction(model):
    """The simulator's raw readings (solve with R D) corrected by the seed's model (products)
    give back the true rate and specific force."""
    intr = _intrinsics(model, 5)
    rng = np.random.default_rng(1)
    w_I = rng.normal(size=(20, 3))
    a_I = rng.normal(size=(20, 3)) + [0.0, 0.0, G]
    w, a = imu_readings_through_intrinsics(w_I, a_I, intr)
    a_back = (intr.R_ACCtoIMU() @ intr.Da() @ a.T).T
    w_back = (intr.R_GYROtoIMU() @ intr.Dw() @ (w - a_back @ intr.Tg().T).T).T
    # condition of R D ~ 1.2: a few ulps of |a| ~ 10
    np.testing.assert_allclose(a_back, a_I, rtol=0, atol=1e-13)
    np.testing.assert_allclose(w_back, w_I, rtol=0, atol=1e-13)


def test_perturbation_changes_only_the_calibrated_parts():
    rng = np.random.default_rng(3)
    for model, rot_name, fixed_name in (("kalibr", "q_GYROtoIMU", "q_ACCtoIMU"),
                                        ("rpng", "q_ACCtoIMU", "q_GYROtoIMU")):
        base = ImuIntrinsics.identity(model)
        out = perturb_imu_intrinsics(base, rng, g_sensitivity=False)
        tri = triangular_from_vec(model, np.ones(6)) != 0
        assert np.all(out.Dw()[~tri] == 0) and np.all(out.Da()[~tri] == 0)   # stays in the model
        assert 1e-4 < np.abs(out.dw - base.dw).max() < 0.03          # 0.004 std, 6 draws
        assert not np.any(out.tg)                                    # no g-sensitivity: T_g kept
        np.testing.assert_array_equal(getattr(out, fixed_name), getattr(base, fixed_name))
        angle = np.linalg.norm(log_so3(quat_2_rot(getattr(out, rot_name))))
        assert 1e-5 < angle < 0.02
        assert np.any(perturb_imu_intrinsics(base, rng, g_sensitivity=True).tg)


def _chain(x, intr, ts, wms, ams, code, n_int, g_sens=True):
    """Propagate through ``n_int`` consecutive intervals as the filter does between images
    (no update: each interval's first estimate is the previous end). Returns the end state
    and the product of the interval transitions ``[[Phi_i], [0 I]]`` (15 x 15+n)."""
    m = 15 + K.intrinsic_block_size(True, g_sens)
    T = np.eye(m)
    edges = np.linspace(0, ts.shape[0] - 1, n_int + 1).astype(int)
    for a, b in zip(edges[:-1], edges[1:]):
        sl = slice(a, b + 1)
        x, Phi, _ = K.propagate_imu_interval_intrinsics(
            x, x, ts[sl], wms[sl], ams[sl], G, code, True, NOISE, intr.model_code, intr.dw,
            intr.da, intr.tg, intr.q_GYROtoIMU, intr.q_ACCtoIMU, True, g_sens)
        F = np.eye(m)
        F[0:15, :] = Phi
        T = F @ T
    return x, T[0:15, :]


def _handheld_readings(seed, rate=400.0, T=1.0):
    """Readings of a hand-held motion at ``rate`` Hz: rates ~1 rad/s, specific force around
    gravity with ~2 m/s^2 of excitation on every axis (so every D_a entry is excited)."""
    rng = np.random.default_rng(seed)
    ts = np.arange(int(round(T * rate)) + 1) / rate
    f = rng.uniform(0.5, 3.0, size=(2, 3))
    ph = rng.uniform(0, 2 * np.pi, size=(2, 3))
    wms = 0.2 * rng.normal(size=3) + np.sin(2 * np.pi * f[0] * ts[:, None] + ph[0])
    ams = np.array([0.3, -0.2, G]) + 2.0 * np.sin(2 * np.pi * f[1] * ts[:, None] + ph[1])
    x, _, _, _ = _problem(seed)
    return x, ts, wms, ams


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("steps, n_int", ((1, 1), (400, 10)))
def test_da_columns_over_one_step_and_many_intervals(method, model, steps, n_int):
    """The D_a (and every other intrinsic) columns of the transition, chained over one IMU step
    and over 1 s of 400 Hz readings split into 10 image intervals with the first-estimate hand
    over of the filter, against central differences of the whole mean map. The readings go
    through a_I = R_a D_a (a_m - b_a) with non-ideal D_a, T_g and rotations, so a wrong entry
    order (upper/lower triangle, row/column) or a wrong product order changes a column by O(1)."""
    code = K.METHOD_CODES[method]
    intr = _intrinsics(model, 11)
    x, ts, wms, ams = _handheld_readings(5)
    ts, wms, ams = ts[:steps + 1], wms[:steps + 1], ams[:steps + 1]
    x_new, Phi = _chain(x, intr, ts, wms, ams, code, n_int)
    n = Phi.shape[1]
    eps = 1e-6
    Phi_fd = np.empty((15, n - 15))
    for j in range(n - 15):
        e = np.zeros(n - 15)
        e[j] = eps
        xp = _chain(x, intr_plus(intr, e, True), ts, wms, ams, code, n_int)[0]
        xm = _chain(x, intr_plus(intr, -e, True), ts, wms, ams, code, n_int)[0]
        Phi_fd[:, j] = (boxminus(xp, x_new) - boxminus(xm, x_new)) / (2 * eps)
    # Tolerances relative to each 3-row block of a column group: discrete is the exact Jacobian
    # of its mean map (left: central-difference O(eps^2) and cancellation eps_mach/eps, 1e-10
    # relative, grown by the ~400 products of the chain); analytical integrates the position's
    # coupling by Simpson's rule (~(w dt)^4 relative); RK4 takes the within-step couplings at
    # constant rates and the intrinsic sensitivities at the step's mean reading: a relative
    # error of the order of the reading's relative change over a step (``rel``, ~4e-2 here;
    # the one-step velocity-from-D_w block, itself O(dt^2), shows ~1e-2 of it). A wrong D_a
    # entry or order is off by O(1). Floor: the differences of states of size |x| lose
    # eps_mach |x| / eps absolutely (a one-step position block is ~1e-5).
    rel = max(np.abs(np.diff(wms, axis=0)).max() / np.abs(wms).max(),
              np.abs(np.diff(ams, axis=0)).max() / np.abs(ams).max())
    tol = {"discrete": 1e-6, "analytical": 1e-5, "rk4": 0.5 * rel}[method]
    atol = 100 * np.finfo(float).eps * max(1.0, np.abs(x_new).max()) / eps
    groups = {"dw": (0, 6), "da": (6, 12), "tg": (12, 21), "rot": (21, 24)}
    for r0 in (0, 3, 6):
        for name, (c0, c1) in groups.items():
            blk = np.s_[r0:r0 + 3, c0:c1]
            ref = Phi_fd[blk]
            got = Phi[r0:r0 + 3, 15 + c0:15 + c1]
            scale = max(np.abs(ref).max(), 1e-12)
            assert np.abs(got - ref).max() <= tol * scale + atol, (name, r0, np.abs(got - ref).max() / scale)
    # every D_a entry moves the velocity by about its reading times the time (readings >= ~0.1)
    assert np.all(np.abs(Phi_fd[6:9, 6:12]).max(axis=0) > 0.01 * ts[-1])
