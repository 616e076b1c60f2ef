"""The dynamic initializer's MLE with the camera calibration as variables
(``init_dyn_mle_opt_calib``): Jacobians against finite differences, and on simulated windows
with a calibration drawn from its prior, the refined calibration against the truth."""
import numba
import numpy as np
import pytest

from openvins_py.init import kernels as K
from openvins_py.init.dynamic_init import DynamicInitializer
from openvins_py.init.options import InitializerOptions
from openvins_py.init.synthetic import default_camera, make_scenario, truncate_features
from openvins_py.utils.quat_ops import exp_so3, log_so3, quat_2_rot, rot_2_quat
from openvins_py.utils.sensor_calib import ImuNoises


def _rand_rot(rng):
    return exp_so3(rng.normal(0, 1.0, 3))


def _options(sc, **kw):
    base = dict(init_window_time=2.0, init_max_features=40, init_dyn_min_deg=10.0,
                init_dyn_num_pose=6, init_dyn_mle_max_iter=30, cameras=sc.cameras,
                sigma_pix=1.0, imu_noises=ImuNoises())
    base.update(kw)
    return InitializerOptions(**base)


# ------------------------------------------------------------------ camera factor kernel
@pytest.mark.parametrize("model", ["radtan", "equidistant"])
def test_camera_factor_calib_jacobians_match_finite_differences(model):
    """All columns of one observation (clone pose and velocity, feature, extrinsics,
    intrinsics, time offset) against central differences through the retraction of each
    variable (rotations ``R <- exp(-d) R``). The whitened residual is ~100 (a 50 px offset at
    sigma 0.5 px): h = 1e-6 gives rounding ~1e-16 * 100 / 1e-6 = 1e-8 and truncation ~1e-10, so
    1e-6 relative to the largest entry of a column (at least 1) only fails on a wrong
    derivative."""
    rng = np.random.default_rng(3)
    cam = default_camera()
    code = 0
    if model == "equidistant":
        cam.model, cam.distortion, code = "equidistant", np.array([0.01, -0.005, 0.002, -0.001]), 1
    R_ItoC0 = quat_2_rot(cam.q_ItoC)
    p_IinC0 = np.asarray(cam.p_IinC, float)
    calib0 = cam.calib8
    R0, p0, v0 = _rand_rot(rng), rng.normal(size=3), rng.normal(size=3)
    w = rng.normal(0, 1.0, 3)
    dtd0 = 0.004
    p_C = np.array([0.3, -0.2, 4.0])
    pf0 = R0.T @ (R_ItoC0.T @ (p_C - p_IinC0)) + p0
    uv = np.array([[350.0, 240.0]])
    i0 = np.zeros(1, dtype=np.int64)
    n = 33   # clone 15 | feature 3 | extrinsics 6 | intrinsics 8 | time offset 1

    def run(d, cols=(18, 24, 32)):
        R = exp_so3(np.ascontiguousarray(-d[0:3])) @ R0
        Rc = exp_so3(np.ascontiguousarray(-d[18:21])) @ R_ItoC0
        Jac = np.zeros((2, n))
        res = np.zeros(2)
        K.camera_factors_calib(i0, i0, i0, uv, R[None].copy(), (p0 + d[3:6])[None].copy(),
                               (v0 + d[6:9])[None].copy(), w[None].copy(),
                               (pf0 + d[15:18])[None].copy(), Rc[None].copy(),
                               (p_IinC0 + d[21:24])[None].copy(), np.array([code]),
                               (calib0 + d[24:32])[None].copy(), dtd0 + d[32], 2.0,
                               np.array([0]), np.array([15]), np.array([cols[0]]),
                               np.array([cols[1]]), cols[2], 0, Jac, res)
        return res, Jac

    res, Jac = run(np.zeros(n))
    h = 1e-6
    Jn = np.zeros((2, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        Jn[:, i] = (run(e)[0] - run(-e)[0]) / (2 * h)
    scale = np.maximum(np.abs(Jn).max(axis=0), 1.0)
    rel = np.abs(Jac - Jn).max(axis=0) / scale
    assert rel.max() < 1e-6, [(i, rel[i]) for i in np.nonzero(rel >= 1e-6)[0]]
    assert np.all(Jac[:, 9:15] == 0.0)
    # with the calibration fixed and no time shift it is the calibration-free factor
    Jac0 = np.zeros((2, 18))
    res0 = np.zeros(2)
    K.camera_factors(i0, i0, i0, uv, R0[None].copy(), p0[None].copy(), pf0[None].copy(),
                     R_ItoC0[None].copy(), p_IinC0[None].copy(), np.array([code]),
                     calib0[None].copy(), 2.0, np.array([0]), np.array([15]), 0, Jac0, res0)
    res1, Jac1 = run(np.r_[np.zeros(32), -dtd0], cols=(-1, -1, -1))
    np.testing.assert_allclose(res1, res0, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(Jac1[:, :18], Jac0, rtol=1e-13, atol=1e-12)
    assert np.all(Jac1[:, 18:] == 0.0)


# ------------------------------------------------------------------ whole problem
def _perturbed_calibration(sc_cams, rng, s):
    """Cameras and time offset drawn from the prior around the truth (``s``: the prior stds)."""
    cams = []
    for cam in sc_cams:
        c = cam.copy()
        R = exp_so3(-rng.normal(0, s["ext_ori"], 3)) @ quat_2_rot(c.q_ItoC)
        c.q_ItoC = rot_2_quat(R)
        c.p_IinC = c.p_IinC + rng.normal(0, s["ext_pos"], 3)
        c.intrinsics = c.intrinsics + rng.normal(0, s["focal_center"], 4)
        c.distortion = c.distortion + rng.normal(0, s["distortion"], 4)
        cams.append(c)
    return cams, float(rng.normal(0, s["timeoffset"]))


PRIOR = {"ext_ori": 0.005, "ext_pos": 0.015, "focal_center": 1.0, "distortion": 0.005,
         "timeoffset": 0.01}


def _calib_options(sc, cams, **kw):
    return _options(sc, cameras=cams, init_dyn_mle_opt_calib=True,
                    prior_std_ext_ori=PRIOR["ext_ori"], prior_std_ext_pos=PRIOR["ext_pos"],
                    prior_std_focal_center=PRIOR["focal_center"],
                    prior_std_distortion=PRIOR["distortion"],
                    prior_std_timeoffset=PRIOR["timeoffset"], **kw)


def _scenario(seed, cams=None):
    rng = np.random.default_rng(90 + seed)
    return make_scenario(t_end=2.6, imu_rate=200.0, n_landmarks=100, seed=seed,
                         imu_noises=ImuNoises(), sigma_pix=1.0,
                         cameras=cams or [default_camera(0)],
                         bias_g=rng.normal(0, 0.01, 3), bias_a=rng.normal(0, 0.01, 3))


def test_problem_jacobian_with_calibration_matches_finite_differences():
    """The whole MLE Jacobian (inertial, camera, priors of Section 4.3 and of the calibration)
    at a state away from the optimum (2 iterations from the linear guess, calibration off its
    prior) against central differences of the residual through ``retract``. Rows are whitened
    (the gauge prior by 1e5): compared relative to each column's largest entry."""
    sc = _scenario(0)
    cams, td = _perturbed_calibration(sc.cameras, np.random.default_rng(1), PRIOR)
    init = DynamicInitializer(_calib_options(sc, cams, init_dyn_mle_max_iter=2))
    init.initialize(sc.imu, truncate_features(sc.features, 2.5), time_offset=td)
    prob, x = init.last_problem, init.last_solution
    assert prob.n_calib == 15 and prob.td_col == prob.n_x - 1
    # move the calibration off its prior so that the prior rows are not at zero
    d = np.zeros(prob.n_x)
    d[prob.calib_col0:] = np.random.default_rng(2).normal(0, 1e-3, prob.n_calib)
    x = prob.retract(x, d)
    r, J = prob.evaluate(x)
    h = 1e-6
    Jn = np.zeros_like(J)
    for i in range(prob.n_x):
        e = np.zeros(prob.n_x)
        e[i] = h
        Jn[:, i] = (prob.evaluate(prob.retract(x, e))[0]
                    - prob.evaluate(prob.retract(x, -e))[0]) / (2 * h)
    scale = np.maximum(np.abs(Jn).max(axis=0), 1.0)
    err = np.abs(J - Jn).max(axis=0) / scale
    assert err.max() < 1e-5, (int(np.argmax(err)), err.max())


def _calib_error(res, cams_true, td_true):
    """Error of the result's calibration in its covariance's order and coordinates."""
    e = []
    for c, cam in enumerate(cams_true):
        est = res.calibration["cameras"][c]
        R_e, R_t = quat_2_rot(est["q_ItoC"]), quat_2_rot(cam.q_ItoC)
        e += list(-log_so3(np.ascontiguousarray(R_t @ R_e.T)))   # R_t = exp(-e) R_e
        e += list(cam.p_IinC - est["p_IinC"])
        e += list(cam.calib8 - est["calib8"])
    e.append(td_true - res.calibration["timeoffset"])
    return np.array(e)


def _prior_error(cams, cams_true, td, td_true):
    e = []
    for cam, ct in zip(cams, cams_true):
        e += list(-log_so3(np.ascontiguousarray(quat_2_rot(ct.q_ItoC) @ quat_2_rot(cam.q_ItoC).T)))
        e += list(ct.p_IinC - cam.p_IinC)
        e += list(ct.calib8 - cam.calib8)
    e.append(td_true - td)
    return np.array(e)


@pytest.mark.parametrize("stereo", [False, True])
def test_refined_calibration_moves_toward_the_truth_and_is_consistent(stereo):
    """Windows simulated with the true calibration (time offset 0); the initializer is given a
    calibration and time offset drawn from the prior (the filter's prior stds). Over N seeds:

    - every window passes the MLE's chi2 cost gate (the cost is consistent with the model);
    - the calibration NEES (error of the refined calibration against its marginal covariance,
      15 dof per camera + 1) has its mean inside the two-sided 99 % interval of
      chi2(n N) / N: the refined calibration is as close to the truth as its covariance says;
    - the refined calibration is closer to the truth than the prior in the prior's metric
      (sum over seeds of the squared prior-normalized error; measured over the 8 seeds: mono
      129 -> 94, mostly the distortion, whose std halves; stereo 262 -> 120, the extrinsics
      too; the time offset std only drops from 10 to 5-6 ms in these 2 s windows);
    - its covariance is below the prior's (the data can only add information)."""
    from scipy.stats import chi2
    cams_true = [default_camera(0)]
    if stereo:
        cams_true.append(default_camera(1, baseline=0.11))
        cams_true[1].cam_id = 1
    sig = np.concatenate([np.r_[[PRIOR["ext_ori"]] * 3, [PRIOR["ext_pos"]] * 3,
                                [PRIOR["focal_center"]] * 4, [PRIOR["distortion"]] * 4]
                         for _ in cams_true] + [np.r_[PRIOR["timeoffset"]]])
    seeds = range(8)
    nees, before, after = [], [], []
    for seed in seeds:
        sc = _scenario(seed, cams_true)
        cams, td = _perturbed_calibration(cams_true, np.random.default_rng(200 + seed), PRIOR)
        init = DynamicInitializer(_calib_options(sc, cams))
        res = init.initialize(sc.imu, truncate_features(sc.features, 2.5), time_offset=td)
        assert res is not None, init.reason
        m = res.linear_result["mle"]
        assert m["cost"] <= m["cost_bound"]
        sl = res.covariance_slices()
        idx = np.concatenate([np.arange(s.start, s.stop) for k, s in sl.items()
                              if k[0] not in ("imu", "clone")])
        Pc = res.clone_covariance[np.ix_(idx, idx)]
        assert np.all(np.sqrt(np.diag(Pc)) <= sig * (1 + 1e-9))
        e = _calib_error(res, cams_true, 0.0)
        e0 = _prior_error(cams, cams_true, td, 0.0)
        nees.append(e @ np.linalg.solve(Pc, e))
        before.append(np.sum((e0 / sig) ** 2))
        after.append(np.sum((e / sig) ** 2))
        # the hand-over time: the newest image on the IMU clock with the refined offset
        assert res.timestamp == pytest.approx(2.5 + res.calibration["timeoffset"], abs=1e-12)
    n = sig.size
    lo, hi = chi2.ppf([0.005, 0.995], n * len(seeds)) / len(seeds)
    assert lo < np.mean(nees) < hi, (nees, lo, hi)
    assert np.sum(after) < 0.8 * np.sum(before), (before, after)


def test_time_shift_hands_over_the_state_at_the_image_time():
    """With a prior time offset 0.02 s off the truth (0) the clones sit at t_img + 0.02; the
    hand-over state is moved to the image time with the refined offset, ``t_img + t_d``, and
    matches the truth at the image's IMU time (the shift model is the MLE's own)."""
    sc = _scenario(3)
    td = 0.02   # 2 prior stds
    init = DynamicInitializer(_calib_options(sc, sc.cameras))
    res = init.initialize(sc.imu, truncate_features(sc.features, 2.5), time_offset=td)
    assert res is not None, init.reason
    t_d = res.calibration["timeoffset"]
    assert abs(t_d) < 0.02
    R_t, p_t, v_t = sc.truth(res.timestamp - t_d)     # the image instant, true IMU time 2.5
    R_e = quat_2_rot(res.imu_state[0:4])
    # gravity direction and body-frame velocity (gauge-free)
    assert np.degrees(np.arccos(np.clip(R_e[:, 2] @ R_t[:, 2], -1, 1))) < 0.5
    assert np.linalg.norm(R_e @ res.imu_state[7:10] - R_t @ v_t) < 0.05
    k = sorted(res.clone_states)
    assert k[-1] == res.timestamp and len(k) == 6


def test_opt_calib_false_keeps_the_calibration_free_problem():
    sc = _scenario(0)
    init = DynamicInitializer(_options(sc))
    res = init.initialize(sc.imu, truncate_features(sc.features, 2.5))
    assert res is not None and res.calibration is None
    assert init.last_problem.calib is None and init.last_problem.n_calib == 0
    assert {k[0] for k in res.clone_covariance_order} == {"imu", "clone"}
    assert init.last_problem.n_x == 15 * 6 + 3 * init.last_problem.N


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="one CPU: one Numba thread")
@pytest.mark.parametrize("opt_calib", [False, True])
def test_mle_threads_give_identical_results(opt_calib, monkeypatch):
    """``init_dyn_mle_max_threads`` 1, 2 and 64 (bounded by the CPUs) with the per-thread work
    threshold lowered so that the parallel camera factors run: byte-identical results, and the
    caller's Numba thread count is restored."""
    import openvins_py.init.dynamic_init as D
    monkeypatch.setattr(D, "MLE_OBS_PER_THREAD", 1)
    sc = _scenario(1)
    out = []
    before = numba.get_num_threads()
    for n in (1, 2, 64):
        opt = (_calib_options(sc, sc.cameras, init_dyn_mle_max_threads=n) if opt_calib
               else _options(sc, init_dyn_mle_max_threads=n))
        init = DynamicInitializer(opt)
        res = init.initialize(sc.imu, truncate_features(sc.features, 2.5), time_offset=0.003)
        assert res is not None
        assert init.last_problem.n_threads == min(n, numba.config.NUMBA_NUM_THREADS)
        assert numba.get_num_threads() == before
        out.append(res)
    for res in out[1:]:
        assert res.imu_state.tobytes() == out[0].imu_state.tobytes()
        assert res.clone_covariance.tobytes() == out[0].clone_covariance.tobytes()
        assert res.linear_result["mle"]["cost"] == out[0].linear_result["mle"]["cost"]


def test_mle_thread_count_is_bounded():
    from openvins_py.init.dynamic_init import MLE_OBS_PER_THREAD, mle_thread_count, mle_threads
    cpus = numba.config.NUMBA_NUM_THREADS
    assert mle_thread_count(6, 300) == 1                      # OpenVINS's sizes: one thread
    assert mle_thread_count(1, 100 * MLE_OBS_PER_THREAD) == 1
    assert mle_thread_count(1000, 100 * MLE_OBS_PER_THREAD) == cpus
    assert mle_thread_count(1000, 2 * MLE_OBS_PER_THREAD) == min(2, cpus)
    before = numba.get_num_threads()
    with mle_threads(1000) as n:
        assert n == cpus == numba.get_num_threads()
    with mle_threads(1) as n:   # serial kernels: Numba's thread count left alone
        assert n == 1 and numba.get_num_threads() == before
    assert numba.get_num_threads() == before


def test_time_shift_jacobian_matches_finite_differences():
    """``_shift_to_refined_offset``'s hand-over Jacobian ``G`` (IMU at the newest clone, clone
    poses, calibration w.r.t. the MLE error state) against central differences of the shifted
    states in the filter's error coordinates (``R = exp(-dtheta) R_hat``). Smooth in a state of
    unit scale: h = 1e-6, tolerance 1e-6 relative to each column's largest entry (at least 1)."""
    from openvins_py.init.dynamic_init import _shift_to_refined_offset
    sc = _scenario(2)
    init = DynamicInitializer(_calib_options(sc, sc.cameras))
    res = init.initialize(sc.imu, truncate_features(sc.features, 2.5), time_offset=0.015)
    assert res is not None, init.reason
    prob, x = init.last_problem, init.last_solution
    C = prob.C
    last = 15 * (C - 1)
    cols = list(range(last, last + 15))
    for k in range(C):
        cols += list(range(15 * k, 15 * k + 6))
    cols = np.array(cols + list(range(prob.calib_col0, prob.n_x)))

    def shifted(xx):
        dtd = float(xx["td"][0] - prob.calib.td_prior)
        return _shift_to_refined_offset(prob, xx, cols, dtd, sc.imu, prob.clone_times, 9.81)

    def rot_err(Ra, Rb):
        return -log_so3(np.ascontiguousarray(Ra @ Rb.T))

    def errors(xa, xb):
        """Error of the hand-over blocks of ``xa`` from ``xb`` (the order of ``cols``)."""
        e = [rot_err(xa["R"][-1], xb["R"][-1])]
        e += [xa[key][-1] - xb[key][-1] for key in ("p", "v", "bg", "ba")]
        for k in range(C):
            e += [rot_err(xa["R"][k], xb["R"][k]), xa["p"][k] - xb["p"][k]]
        for c in range(xa["R_ItoC"].shape[0]):
            e += [rot_err(xa["R_ItoC"][c], xb["R_ItoC"][c]), xa["p_IinC"][c] - xb["p_IinC"][c],
                  xa["calibs"][c] - xb["calibs"][c]]
        e.append(xa["td"] - xb["td"])
        return np.concatenate(e)

    x_nom, G = shifted(x)
    assert abs(x["td"][0] - 0.015) > 1e-3   # the shift is not zero
    h = 1e-6
    Gn = np.zeros_like(G)
    for i in range(prob.n_x):
        e = np.zeros(prob.n_x)
        e[i] = h
        Gn[:, i] = (errors(shifted(prob.retract(x, e))[0], x_nom)
                    - errors(shifted(prob.retract(x, -e))[0], x_nom)) / (2 * h)
    scale = np.maximum(np.abs(Gn).max(axis=0), 1.0)
    err = np.abs(G - Gn).max(axis=0) / scale
    assert err.max() < 1e-6, (int(np.argmax(err)), err.max())
