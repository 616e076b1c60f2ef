"""Dynamic initializer on analytic visual-inertial scenarios (exact and noisy)."""
import numpy as np
import pytest

from openvins_py.init.dynamic_init import DynamicInitializer
from openvins_py.init.options import InitializerOptions
from openvins_py.init.synthetic import (AnalyticTrajectory, default_camera, make_scenario,
                                        truncate_features)
from openvins_py.utils.quat_ops import log_so3, quat_2_rot
from openvins_py.utils.sensor_calib import ImuNoises


def _options(sc, **kw):
    # no MLE time limit: where the budget stops it depends on the machine's speed and load
    base = dict(init_window_time=2.0, init_max_features=40, init_dyn_min_deg=10.0,
                init_dyn_num_pose=6, init_dyn_mle_max_iter=30, init_dyn_mle_max_time=1e3,
                cameras=sc.cameras, sigma_pix=1.0, imu_noises=ImuNoises())
    base.update(kw)
    return InitializerOptions(**base)


def _errors(sc, t, state):
    R, _, v = sc.truth(t)
    Re = quat_2_rot(state[0:4])
    grav = np.degrees(np.arccos(np.clip(Re[:, 2] @ R[:, 2], -1.0, 1.0)))
    vel = np.linalg.norm(Re @ state[7:10] - R @ v)  # IMU-frame velocity: yaw invariant
    return grav, vel


@pytest.fixture(scope="module")
def exact():
    return make_scenario(t_end=2.5, imu_rate=1000.0, cam_rate=10.0, n_landmarks=100, seed=1,
                         bias_g=(0.0, 0.0, 0.0), bias_a=(0.0, 0.0, 0.0))


def test_noise_free_linear_step_is_exact(exact):
    sc = exact
    init = DynamicInitializer(_options(sc, init_dyn_mle_max_iter=0))
    res = init.initialize(sc.imu, sc.features)
    assert res is not None, init.reason
    lin = res.linear_result
    assert res.timestamp == pytest.approx(2.5)
    assert len(res.clones) == 6 and lin["num_features"] == 40
    grav, vel = _errors(sc, res.timestamp, lin["imu_state"])
    assert grav < 1e-3 and vel < 1e-4
    # every frame and the features, in the recovered gravity-aligned frame
    t0 = min(lin["clone_states"])
    R0 = quat_2_rot(lin["clone_states"][t0][0:4])
    R0_true, p0_true, _ = sc.truth(t0)
    for t, st in lin["clone_states"].items():
        assert max(_errors(sc, t, st)) < 1e-3
        R_true, p_true, _ = sc.truth(t)
        # position relative to the first frame, in that frame: yaw invariant
        np.testing.assert_allclose(R0 @ st[4:7], R0_true @ (p_true - p0_true), atol=1e-4)
    assert np.linalg.norm(lin["clone_states"][t0][4:7]) < 1e-12  # G origin at I0
    for fid, pf in lin["features"].items():
        np.testing.assert_allclose(R0 @ pf, R0_true @ (sc.landmarks[fid] - p0_true), atol=1e-3)
    # QCLS: the gravity magnitude holds exactly
    assert abs(np.linalg.norm(lin["g_inI0"]) - sc.gravity_mag) < 1e-9
    np.testing.assert_allclose(lin["g_inI0"], R0_true @ np.array([0, 0, sc.gravity_mag]),
                               atol=2e-4)


def test_noise_free_mle_stays_at_the_truth_and_covariance_is_valid(exact):
    sc = exact
    opt = _options(sc)
    res = DynamicInitializer(opt).initialize(sc.imu, sc.features)
    assert res is not None
    grav, vel = _errors(sc, res.timestamp, res.imu_state)
    assert grav < 2e-3 and vel < 2e-4
    np.testing.assert_allclose(res.imu_state[10:16], 0.0, atol=2e-3)
    P = res.covariance
    assert P.shape == (15, 15) and np.all(np.linalg.eigvalsh(P) > 0)
    raw = res.covariance_raw
    np.testing.assert_allclose(P[0:3, 0:3], raw[0:3, 0:3] * opt.init_dyn_inflation_ori)
    np.testing.assert_allclose(P[6:9, 6:9], raw[6:9, 6:9] * opt.init_dyn_inflation_vel)
    np.testing.assert_allclose(P[3:6, 3:6], raw[3:6, 3:6])
    n = 15 + 6 * len(res.clones)
    assert res.clone_covariance.shape == (n, n)
    assert res.clone_covariance_order[0] == ("imu", res.timestamp)
    assert [t for _, t in res.clone_covariance_order[1:]] == sorted(res.clones)
    # the newest clone block duplicates the IMU pose block (before inflation)
    np.testing.assert_allclose(res.clone_covariance[n - 6:, n - 6:], raw[0:6, 0:6], rtol=1e-6,
                               atol=1e-14)
    # yaw and position of the first clone are fixed by the Section 4.3 prior
    t0 = min(res.clones)
    R0 = quat_2_rot(res.clones[t0][0])
    P0 = res.clone_covariance[15:21, 15:21]
    yaw_dir = R0 @ np.array([0.0, 0.0, 1.0])  # global z in the IMU frame
    assert yaw_dir @ P0[0:3, 0:3] @ yaw_dir < 1e-8
    assert np.all(np.diag(P0[3:6, 3:6]) < 1e-8)
    assert res.features and all(p.shape == (3,) for p in res.features.values())


def test_waiting_reasons(exact):
    sc = exact
    opt = _options(sc)
    init = DynamicInitializer(opt)
    assert init.initialize(sc.imu, truncate_features(sc.features, 1.2)) is None
    assert "not enough camera frames" in init.reason
    assert init.initialize(sc.imu[sc.imu[:, 0] <= 2.0], sc.features) is None
    assert "waiting for IMU" in init.reason
    init_rot = DynamicInitializer(_options(sc, init_dyn_min_deg=80.0))
    assert init_rot.initialize(sc.imu, sc.features) is None
    assert "not enough rotation" in init_rot.reason
    few = {fid: sc.features[fid] for fid in list(sc.features)[:3]}
    assert init.initialize(sc.imu, few) is None and "too few features" in init.reason
    assert init.initialize(sc.imu, {}) is None and "no feature tracks" in init.reason
    with pytest.raises(ValueError, match="camera id"):
        init.initialize(sc.imu, {0: {3: (np.zeros(1), np.zeros((1, 2)), np.zeros((1, 2)))}})


def test_time_offset_shifts_the_frames(exact):
    sc = exact
    shifted = {fid: {c: (t - 0.01, uvr, uvn) for c, (t, uvr, uvn) in pc.items()}
               for fid, pc in sc.features.items()}
    res = DynamicInitializer(_options(sc, init_dyn_mle_max_iter=0)).initialize(
        sc.imu, shifted, time_offset=0.01)
    assert res is not None and res.timestamp == pytest.approx(2.5)
    assert max(_errors(sc, res.timestamp, res.linear_result["imu_state"])) < 1e-3


@pytest.mark.parametrize("stereo", [False, True])
def test_noisy_mle_improves_and_is_consistent(stereo):
    """Rpng_sim noise values, 1 px, gyro biases away from the prior guess (zero): over a few
    seeds the MLE beats the linear step (which assumes the prior biases) and the
    orientation-velocity NEES (6 dof, covariance before inflation) is consistent: its mean
    over the N seeds inside the two-sided 99 % interval of chi2(6 N) / N. Measured: mean 6.9
    (mono, one seed at 36) and 4.5 (stereo) over 12 seeds; 6 seeds were too few for the mono
    tail (10.6 against an upper bound of 10.3)."""
    from scipy.stats import chi2
    cams = [default_camera(0)]
    if stereo:
        cams.append(default_camera(1, baseline=0.11))
        cams[1].cam_id = 1
    lin_g, mle_g, lin_v, mle_v, nees = [], [], [], [], []
    seeds = range(12)
    for seed in seeds:
        rng = np.random.default_rng(50 + seed)
        sc = make_scenario(t_end=2.5, imu_rate=200.0, n_landmarks=100, seed=seed,
                           imu_noises=ImuNoises(), sigma_pix=1.0, cameras=cams,
                           bias_g=rng.normal(0, 0.01, 3), bias_a=rng.normal(0, 0.01, 3))
        res = DynamicInitializer(_options(sc)).initialize(sc.imu, sc.features)
        assert res is not None
        g1, v1 = _errors(sc, res.timestamp, res.linear_result["imu_state"])
        g2, v2 = _errors(sc, res.timestamp, res.imu_state)
        lin_g.append(g1)
        lin_v.append(v1)
        mle_g.append(g2)
        mle_v.append(v2)
        # truth in the estimate's gauge: yaw of the first clone
        t0 = min(res.clones)
        R0t = sc.truth(t0)[0]
        R0e = quat_2_rot(res.clones[t0][0])
        psi = (np.arctan2(R0t[0, 1], R0t[0, 0]) - np.arctan2(R0e[0, 1], R0e[0, 0]))
        Rz = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
        R, _, v = sc.truth(res.timestamp)
        Re = quat_2_rot(res.imu_state[0:4])
        dth = -log_so3(np.ascontiguousarray((R @ Rz) @ Re.T))
        e = np.concatenate([dth, Rz.T @ v - res.imu_state[7:10]])
        idx = np.r_[0:3, 6:9]
        nees.append(e @ np.linalg.solve(res.covariance_raw[np.ix_(idx, idx)], e))
    # The velocity always gains (x5-10); the gravity direction gains against a wrong gyro
    # bias, but its MLE error is bounded by the weakly observable horizontal accel bias
    # (about |b_a| / g), so with stereo it is only required to stay small.
    assert np.median(mle_v) < 0.5 * np.median(lin_v) and np.median(mle_v) < 0.05
    if not stereo:
        assert np.median(mle_g) < np.median(lin_g)
    assert np.median(mle_g) < 0.6
    lo, hi = chi2.ppf([0.005, 0.995], 6 * len(seeds)) / len(seeds)
    assert lo < np.mean(nees) < hi, (nees, lo, hi)


def test_mle_budget_and_condition_check(exact):
    sc = exact
    res = DynamicInitializer(_options(sc, init_dyn_mle_max_iter=1)).initialize(sc.imu, sc.features)
    assert res is not None and res.linear_result["mle"]["iterations"] <= 1
    # the wall-clock budget applies only as an explicit opt-in (it makes runs load-dependent)
    res = DynamicInitializer(_options(sc, init_dyn_mle_max_time=0.0)).initialize(
        sc.imu, sc.features)
    assert res is not None and res.linear_result["mle"]["status"] != "max_time"
    res = DynamicInitializer(_options(sc, init_dyn_mle_max_time=0.0, init_dyn_mle_time_budget=True)
                             ).initialize(sc.imu, sc.features)
    assert res is not None and res.linear_result["mle"]["status"] == "max_time"
    init = DynamicInitializer(_options(sc, init_dyn_min_rec_cond=0.5))
    assert init.initialize(sc.imu, sc.features) is None and "bad condition" in init.reason


def test_bias_prior_keys_set_the_mle_prior(exact):
    """``init_dyn_prior_sigma_bg/ba`` are the MLE's bias priors: a tighter accel-bias prior
    gives a smaller recovered (raw) accel-bias covariance (the newest clone's bias also carries
    the random walk over the window)."""
    sc = exact
    raw = {}
    for sigma in (0.10, 0.01):
        init = DynamicInitializer(_options(sc, init_dyn_prior_sigma_ba=sigma))
        assert init.prior_sigma_ba == sigma and init.prior_sigma_bg == 0.05
        res = init.initialize(sc.imu, sc.features)
        assert res is not None, init.reason
        raw[sigma] = np.sqrt(np.diag(res.covariance_raw)[12:15])
        walk = ImuNoises().sigma_ab * np.sqrt(2.0)
        assert np.all(raw[sigma] <= np.hypot(sigma, walk) * 1.01)
    assert np.all(raw[0.01] < 0.5 * raw[0.10])
    # an explicit constructor value wins over the options
    assert DynamicInitializer(_options(sc), prior_sigma_ba=0.3).prior_sigma_ba == 0.3


def test_bias_prior_keys_load_from_yaml(tmp_path):
    import re
    import shutil
    from pathlib import Path
    from openvins_py.core.config import load_config
    folder = tmp_path / "cfg"
    shutil.copytree(Path(__file__).resolve().parents[2] / "configs" / "sim_default", folder)
    cfg = folder / "estimator_config.yaml"
    text = cfg.read_text()
    assert load_config(cfg).init.init_dyn_prior_sigma_ba == 0.10
    text = re.sub(r"init_dyn_prior_sigma_bg: [^ ]+", "init_dyn_prior_sigma_bg: 0.002", text)
    cfg.write_text(re.sub(r"init_dyn_prior_sigma_ba: [^ ]+", "init_dyn_prior_sigma_ba: 0.03", text))
    opts = load_config(cfg)
    assert opts.init.init_dyn_prior_sigma_bg == 0.002 and opts.init.init_dyn_prior_sigma_ba == 0.03
    cfg.write_text(re.sub(r"init_dyn_prior_sigma_ba: [^ ]+", "init_dyn_prior_sigma_ba: -1.0", text))
    with pytest.raises(ValueError, match="init_dyn_prior_sigma_ba"):
        load_config(cfg)


def test_chi2_upper_bound_against_scipy():
    """The Wilson-Hilferty bound of the MLE gate against SciPy's chi2 quantile (its error is
    O(1/dof): < 1e-3 relative from 30 dof; the MLE windows have hundreds)."""
    from scipy.stats import chi2
    from openvins_py.init.dynamic_init import chi2_upper_bound
    for dof in (30, 100, 445, 3000):
        assert chi2_upper_bound(dof) == pytest.approx(chi2.ppf(0.99, dof), rel=1e-3)


def test_unconverged_mle_is_rejected_then_a_converged_one_accepted():
    """A noisy window whose MLE is stopped after one iteration keeps the linear step's cost
    (biases at the prior guess, here 0.05 rad/s and 0.3 m/s^2 away) far above the chi2 bound of
    its dof: the initializer refuses it (and retries at a later frame in a run). Given the
    iterations it converges to a cost within the bound and is accepted."""
    rng = np.random.default_rng(7)
    sc = make_scenario(t_end=2.5, imu_rate=200.0, n_landmarks=100, seed=3,
                       imu_noises=ImuNoises(), sigma_pix=1.0, cameras=[default_camera(0)],
                       bias_g=0.05 * rng.choice([-1, 1], 3), bias_a=0.3 * rng.choice([-1, 1], 3))
    init = DynamicInitializer(_options(sc, init_dyn_mle_max_iter=1))
    assert init.initialize(sc.imu, sc.features) is None
    assert "MLE not consistent" in init.reason and "above the 99 % chi2 bound" in init.reason
    init = DynamicInitializer(_options(sc, init_dyn_mle_max_iter=50))
    res = init.initialize(sc.imu, sc.features)
    assert res is not None, init.reason
    m = res.linear_result["mle"]
    assert m["cost"] <= m["cost_bound"]


def test_bias_inflation_is_capped_at_the_prior():
    """``capped_inflation``: eigenvalues ``max(l, min(factor l, cap))`` of the raw block; the
    result never drops below the raw block (Loewner order) nor inflates past the cap, and a
    block far below the cap is inflated by the full factor."""
    from openvins_py.init.dynamic_init import capped_inflation
    rng = np.random.default_rng(4)
    A = rng.normal(size=(3, 3))
    V = np.linalg.qr(A)[0]
    lam = np.array([1e-6, 4e-4, 2e-2])  # std 1e-3, 0.02, 0.14 (cap 0.1^2 = 1e-2)
    B = (V * lam) @ V.T
    C = capped_inflation(B, 100.0, 1e-2)
    np.testing.assert_allclose(np.sort(np.linalg.eigvalsh(C)), [1e-4, 1e-2, 2e-2], rtol=1e-9)
    assert np.linalg.eigvalsh(C - B).min() > -1e-15
    np.testing.assert_allclose(capped_inflation(B * 1e-4, 100.0, 1e-2), 100.0 * B * 1e-4,
                               rtol=1e-9, atol=1e-20)


def _walk():
    """Low-excitation motion like a handheld walk: ~1 m/s forward, small sways and bob."""
    return AnalyticTrajectory(p_amp=np.array([0.3, 0.2, 0.05]), p_freq=np.array([0.9, 1.3, 3.5]),
                              p_lin=np.array([0.9, 0.3, 0.0]), r_amp=np.array([0.1, 0.1, 0.4]),
                              r_freq=np.array([1.5, 1.2, 0.5]))


def test_window_length_sets_a_consistent_scale_uncertainty_on_a_walk():
    """Why the shipped simulation configs use a 3 s window and no inflation (issue 17 item 5):
    on low-excitation motion the scale of a short window is weakly observable, and the MLE's
    own covariance says so correctly. Scale = estimated / true displacement from the first
    clone (the gauge anchor) to the hand-over state; its std from the position covariance along
    the displacement. Over 6 seeds (sim_default IMU noises, 1 px) at each window length, the
    normalized squared scale errors have a mean inside the two-sided 99 % interval of
    chi2(6) / 6 (consistent: nothing to inflate), and the 3 s window's median scale std is
    below 0.6x the 2 s window's (measured 0.070 -> 0.023 on 4 seeds)."""
    from scipy.stats import chi2
    noises = ImuNoises(sigma_w=1.6968e-4, sigma_a=2.0e-3, sigma_wb=1.9393e-5, sigma_ab=3.0e-3)
    seeds = range(6)
    lo, hi = chi2.ppf([0.005, 0.995], len(seeds)) / len(seeds)
    median_std = {}
    for window, num_pose in ((2.0, 6), (3.0, 8)):
        z2, std = [], []
        for seed in seeds:
            sc = make_scenario(t_end=window + 0.05, imu_rate=200.0, n_landmarks=100, seed=seed,
                               imu_noises=noises, sigma_pix=1.0, trajectory=_walk())
            opt = _options(sc, init_window_time=window, init_dyn_num_pose=num_pose,
                           init_max_features=50, init_dyn_min_deg=5.0, init_dyn_mle_max_iter=50,
                           imu_noises=noises)
            init = DynamicInitializer(opt)
            res = init.initialize(sc.imu, sc.features)
            assert res is not None, init.reason
            t0, t1 = min(res.clone_states), max(res.clone_states)
            d = res.clone_states[t1][4:7] - res.clone_states[t0][4:7]
            scale = np.linalg.norm(d) / np.linalg.norm(sc.truth(t1)[1] - sc.truth(t0)[1])
            sigma = np.sqrt(d @ res.covariance_raw[3:6, 3:6] @ d) / (d @ d)
            z2.append(((scale - 1.0) / sigma) ** 2)
            std.append(sigma)
        assert lo < np.mean(z2) < hi, (window, z2, std, (lo, hi))
        median_std[window] = np.median(std)
    assert median_std[3.0] < 0.6 * median_std[2.0], median_std


def test_relative_scale_std_against_a_dense_projection():
    """``relative_scale_std``: the std of the displacement first -> last pose along itself over
    its length, against the dense linear map ``d = A x`` applied to a random joint covariance."""
    from openvins_py.init.dynamic_init import relative_scale_std
    rng = np.random.default_rng(11)
    n, last = 15 * 5, 15 * 4
    L = rng.normal(size=(n, n))
    cov = L @ L.T * 1e-3
    p0, p1 = rng.normal(size=3), rng.normal(size=3) + 3.0
    A = np.zeros((3, n))
    A[:, 3:6] = -np.eye(3)
    A[:, last + 3:last + 6] = np.eye(3)
    d = p1 - p0
    u = d / np.linalg.norm(d)
    ref = np.sqrt(u @ A @ cov @ A.T @ u) / np.linalg.norm(d)
    assert relative_scale_std(p0, p1, cov, last) == pytest.approx(ref, rel=1e-12)


def test_scale_gate_refuses_an_undetermined_window_and_accepts_a_determined_one():
    """``init_dyn_max_scale_std``: a 2 s window of the walk whose MLE scale std is s is refused
    with a gate at 0.9 s (the initializer waits for a better window) and accepted at 1.1 s;
    0 (the default, OpenVINS) never refuses."""
    noises = ImuNoises(sigma_w=1.6968e-4, sigma_a=2.0e-3, sigma_wb=1.9393e-5, sigma_ab=3.0e-3)
    sc = make_scenario(t_end=2.05, imu_rate=200.0, n_landmarks=100, seed=0, imu_noises=noises,
                       sigma_pix=1.0, trajectory=_walk())
    kw = dict(init_max_features=50, init_dyn_min_deg=5.0, init_dyn_mle_max_iter=50,
              imu_noises=noises)
    res = DynamicInitializer(_options(sc, **kw)).initialize(sc.imu, sc.features)
    assert res is not None
    s = res.linear_result["mle"]["scale_std"]
    assert 0.0 < s < 1.0
    init = DynamicInitializer(_options(sc, init_dyn_max_scale_std=0.9 * s, **kw))
    assert init.initialize(sc.imu, sc.features) is None
    assert "scale not determined" in init.reason
    init = DynamicInitializer(_options(sc, init_dyn_max_scale_std=1.1 * s, **kw))
    assert init.initialize(sc.imu, sc.features) is not None, init.reason
