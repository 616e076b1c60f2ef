"""Batched MSCKF path: Householder compression vs NumPy QR, the window observations vs a
plain lookup, and the whole MSCKF update vs a dense NumPy EKF (finite-difference Jacobians,
SVD nullspace, textbook update: ``tests/_dense_reference.py``)."""
import copy

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from openvins_py.feat.feature_initializer import triangulate_features
from openvins_py.feat.options import FeatureInitializerOptions
from openvins_py.state import State, StateHelper
from openvins_py.state.options import StateOptions
from openvins_py.update import kernels as kn
from openvins_py.update.options import RobustOptions, UpdaterOptions
from openvins_py.update.updater_helper import UpdateWindow
from openvins_py.update.updater_msckf import UpdaterMSCKF
from openvins_py.utils.quat_ops import rot_2_quat

import _dense_reference as dense
from _state_test_helpers import project_feature, two_camera_rig


def _rot(v):
    return Rotation.from_rotvec(v).as_matrix()


# ------------------------------------------------------------------ Householder compression
def _staircase_system(rng, blocks=8, n=30, rows=(5, 14)):
    """Stacked feature-like blocks: each dense from a random first column on (a row
    permutation of a staircase, as the MSCKF stack)."""
    H_rows, r_rows = [], []
    for _ in range(blocks):
        m = int(rng.integers(*rows))
        first = int(rng.integers(0, n - 6))
        last = int(rng.integers(first + 6, n + 1))
        B = np.zeros((m, n))
        B[:, first:last] = rng.normal(0, 200.0, (m, last - first))
        H_rows.append(B)
        r_rows.append(rng.normal(0, 1.0, m))
    return np.vstack(H_rows), np.concatenate(r_rows)


@pytest.mark.parametrize("kind", ["dense", "staircase", "rank_deficient", "zero_columns"])
def test_householder_compression_matches_qr(kind):
    rng = np.random.default_rng(21)
    if kind == "dense":
        H, r = rng.normal(0, 100, (57, 20)), rng.normal(0, 1, 57)
    else:
        H, r = _staircase_system(rng)
        if kind == "rank_deficient":
            H[:, 7] = H[:, 3] - 2.0 * H[:, 11]
        if kind == "zero_columns":
            H[:, [0, 9, 29]] = 0.0
    H_c, r_c = kn.measurement_compress_householder_inplace(H.copy(), r.copy())
    n = H.shape[1]
    assert H_c.shape == (n, n) and r_c.shape == (n,)
    assert np.all(np.tril(H_c, -1) == 0.0) and np.all(np.diag(H_c) >= 0.0)
    scale = np.abs(H.T @ H).max()
    np.testing.assert_allclose(H_c.T @ H_c, H.T @ H, atol=1e-13 * scale)
    np.testing.assert_allclose(H_c.T @ r_c, H.T @ r, atol=1e-11 * np.abs(H.T @ r).max())
    # R1 of NumPy's QR up to the row signs; Q1^T r (where R1 is invertible)
    Q, R = np.linalg.qr(H)
    sg = np.where(np.diag(R) < 0, -1.0, 1.0)
    R_ref, qr_ref = sg[:, None] * R, sg * (Q.T @ r)
    if kind in ("dense", "staircase"):
        np.testing.assert_allclose(H_c, R_ref, atol=1e-11 * np.abs(R_ref).max())
        np.testing.assert_allclose(r_c, qr_ref, atol=1e-9)
        # and the Givens kernel gives the same R1 (both have a non-negative diagonal)
        H_g, r_g = kn.measurement_compress_inplace(H.copy(), r.copy())
        np.testing.assert_allclose(H_c, H_g, atol=1e-11 * np.abs(R_ref).max())
        np.testing.assert_allclose(r_c, r_g, atol=1e-9)


def test_householder_compression_skips_fat_system_and_rejects_nothing_else():
    rng = np.random.default_rng(22)
    H, r = rng.normal(size=(8, 12)), rng.normal(size=8)
    H_c, r_c = kn.measurement_compress_householder_inplace(H.copy(), r.copy())
    np.testing.assert_array_equal(H_c, H)
    np.testing.assert_array_equal(r_c, r)
    # a broken kernel (no reflection at all) must fail the invariants above
    H2, r2 = _staircase_system(rng)
    H_c, _ = kn.measurement_compress_householder_inplace(H2.copy(), r2.copy())
    assert not np.allclose(H_c, H2[:H2.shape[1]])


# ------------------------------------------------------------------ scenario
def _state(rng, n_clones=6, calib=True, rep="GLOBAL_3D"):
    opts = StateOptions(max_clone_size=n_clones, do_calib_camera_pose=calib,
                        do_calib_camera_intrinsics=calib, num_cameras=2, feat_rep_msckf=rep)
    cams = two_camera_rig()
    st = State(opts, cams, 0.0)
    for k in range(n_clones):
        x = np.concatenate([rot_2_quat(_rot(rng.normal(0, 0.05, 3))),
                            [0.15 * k, 0.04 * k, 0.01 * k], np.zeros(9)])
        st.imu.set_value(x)
        st.imu.set_fej(x)
        st.timestamp = 0.1 * (k + 1)
        StateHelper.augment_clone(st, np.zeros(3))
    n = st.Cov.shape[0]
    A = rng.normal(size=(n, n))
    st.Cov = 1e-5 * (A @ A.T / n + 0.2 * np.eye(n))
    return st


def _features(st, rng, n_good=12):
    """Tracks of random points in random clone/camera subsets (+0.5 px noise), one outlier
    track, one track with a single in-window measurement, one with off-window times."""
    times = np.array(sorted(st.clones_IMU))
    K = len(times)
    feats = []

    def measure(fid, p_FinG, obs, noise=0.5, extra_times=()):
        return project_feature(st, fid, p_FinG, obs, rng, noise_px=noise,
                               extra_times_cam0=extra_times)

    for i in range(n_good):
        p = np.array([rng.uniform(-1.5, 1.5), rng.uniform(-1.0, 1.0), rng.uniform(4.0, 7.0)])
        first = int(rng.integers(0, K - 2))
        obs = [(k, int(c)) for k in range(first, K) for c in rng.choice(2, rng.integers(1, 3),
                                                                        replace=False)]
        feats.append(measure(100 + i, p, obs))
    feats.append(measure(200, np.array([0.3, 0.2, 5.0]), [(k, 0) for k in range(K)], noise=40.0))
    feats.append(measure(201, np.array([0.1, 0.1, 5.0]), [(K - 1, 0)]))
    feats.append(measure(202, np.array([-0.4, 0.3, 6.0]), [(k, 1) for k in range(2, K)],
                         extra_times=(9.5, 9.6)))
    return feats


def _dense_reference_update(state, features, options, featinit):
    """The MSCKF update built densely in NumPy (``_dense_reference``): per feature the full
    finite-difference ``H`` and the SVD nullspace of its point columns, a scipy chi2 gate,
    then one textbook EKF update of the stacked rows on the full covariance."""
    clone_times = np.array(list(state.clones_IMU.keys()))
    for feat in features:
        feat.clean_old_measurements(clone_times)
    features = [f for f in features if f.num_measurements() >= 2]
    ok = triangulate_features(features, dense.clones_cam(state), featinit)
    Hs, rs, used, rejected = [], [], [], []
    for feat in [f for f, o in zip(features, ok) if o]:
        r, H = dense.msckf_feature_system(state, feat, np.asarray(feat.p_FinG))
        if not dense.gate(state, r, H, options.sigma_pix_sq, options.chi2_multipler):
            rejected.append(feat.featid)
            continue
        used.append(feat.featid)
        Hs.append(H)
        rs.append(r)
    dx, P = dense.ekf_update(state.Cov, np.vstack(Hs), np.concatenate(rs), options.sigma_pix_sq)
    return used, rejected, dx, P


def test_observations_batch_matches_plain_lookup():
    """The stacked window observations are those found by a plain search of the clone times."""
    rng = np.random.default_rng(31)
    st = _state(rng)
    feats = _features(st, rng)
    window = UpdateWindow(st)
    offsets, obs_clone, obs_cam, uv = window.observations_batch(feats)
    times = np.array(list(st.clones_IMU.keys()))
    for i, f in enumerate(feats):
        a, b = offsets[i], offsets[i + 1]
        got = sorted((float(times[k]), window.cam_ids[c], tuple(u))
                     for k, c, u in zip(obs_clone[a:b], obs_cam[a:b], uv[a:b]))
        want = sorted((t, c, tuple(u)) for t, c, u in dense.window_measurements(st, f))
        assert got == want
    assert offsets[-1] > 0 and np.diff(offsets)[-2] == 1  # feature 201: one in-window measurement


@pytest.mark.parametrize("rep,calib", [("GLOBAL_3D", True), ("GLOBAL_3D", False),
                                       ("ANCHORED_MSCKF_INVERSE_DEPTH", True)])
def test_msckf_update_matches_dense_numpy_ekf(rep, calib):
    """Anchored or global, the projected system of a feature is the same (the representation
    only reparametrizes the point, whose columns are projected out), so the dense global-point
    reference holds for both."""
    rng = np.random.default_rng(32)
    st = _state(rng, rep=rep, calib=calib)
    feats = _features(st, rng)
    st_ref, feats_ref = copy.deepcopy(st), [f.copy() for f in feats]
    options = UpdaterOptions(chi2_multipler=1.0, sigma_pix=1.0)
    featinit = FeatureInitializerOptions()
    used, rejected, dx_ref, P_ref = _dense_reference_update(st_ref, feats_ref, options, featinit)
    # the plain update (OpenVINS's gate): no reprojection check or re-test
    up = UpdaterMSCKF(options, featinit, RobustOptions(max_reproj_sigma=1e9, retest_mult=0.0))
    up.update(st, feats)
    assert up.last_stats["used"] == len(used) and up.last_stats["chi2_rejected"] == len(rejected)
    assert rejected == [200] and len(used) >= 8
    assert all(f.to_delete for f in feats if f.featid != 201)
    # Finite-difference H (relative error ~1e-10, see _dense_reference) and different
    # factorizations (QR + Cholesky vs SVD + LU): measured 8e-10 of the prior's scale; 1e-7
    # leaves 100x for other CPUs and is far below what the update changes (0.7 of the scale).
    scale = np.abs(st_ref.Cov).max()
    assert np.abs(P_ref - st_ref.Cov).max() > 1e5 * 1e-7 * scale
    np.testing.assert_allclose(st.Cov, P_ref, rtol=0, atol=1e-7 * scale)
    # The correction: the quaternion update q <- [dtheta/2, 1] (x) q differs from the rotation
    # exp(-[dtheta]x) at O(|dtheta|^2) relative, |dtheta| ~ 1e-3 here (measured 7e-8).
    dx = dense.applied_correction(st_ref, st)
    assert np.abs(dx_ref).max() > 1e-4
    np.testing.assert_allclose(dx, dx_ref, rtol=0, atol=1e-5 * np.abs(dx_ref).max())
