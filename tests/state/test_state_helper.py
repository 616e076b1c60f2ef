"""State bookkeeping and EKF operations against dense textbook references."""
import copy

import numpy as np
import pytest

from openvins_py.state import CovarianceError, State, StateHelper
from openvins_py.state.options import StateOptions
from openvins_py.types import Landmark, Vec
from openvins_py.utils.quat_ops import exp_so3, quat_from_small_angle, quat_multiply, rot_2_quat
from openvins_py.utils.sensor_calib import CameraCalib


def _spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + 0.1 * np.eye(n))


def _make_state(rng, n_clones=3, n_slam=2, **opts):
    options = StateOptions(**opts)
    cams = [CameraCalib(cam_id=i) for i in range(options.num_cameras)]
    state = State(options, cams, 0.0)
    x = np.concatenate([rot_2_quat(exp_so3(rng.normal(size=3))), rng.normal(size=12)])
    state.imu.set_value(x)
    state.imu.set_fej(x)
    for k in range(n_clones):
        state.timestamp = 0.1 * k
        StateHelper.augment_clone(state, np.zeros(3))
    for k in range(n_slam):
        lm = Landmark("GLOBAL_3D", featid=5000 + k)
        lm.set_from_xyz(rng.normal(size=3))
        StateHelper.initialize_invertible(state, lm, [state.imu], np.zeros((3, 15)), np.eye(3),
                                          np.eye(3), np.zeros(3))
        state.features_SLAM[lm.featid] = lm
    n = state.max_covariance_size()
    state.Cov = _spd(rng, n, 1e-2)
    return state


def _dense_cols(state, H_order, H):
    Hf = np.zeros((H.shape[0], state.max_covariance_size()))
    c = 0
    for var in H_order:
        Hf[:, var.id:var.id + var.size] = H[:, c:c + var.size]
        c += var.size
    return Hf


def _assert_same_values(state_a, state_b, atol):
    for va, vb in zip(state_a.variables, state_b.variables):
        np.testing.assert_allclose(va.value, vb.value, atol=atol)


def test_state_layout_and_calibration_flags():
    rng = np.random.default_rng(0)
    s = State(StateOptions(num_cameras=2), [CameraCalib(cam_id=0), CameraCalib(cam_id=1)], 0.01)
    assert s.max_covariance_size() == 15 and s.imu.id == 0 and len(s.variables) == 1
    assert s.calib_dt_CAMtoIMU.id == -1 and s.calib_IMUtoCAM[1].id == -1
    assert s.cam_intrinsics[0].id == -1 and s.cam_intrinsics[0].size == 8
    assert s.calib_dt_CAMtoIMU.value[0] == 0.01
    opts = StateOptions(num_cameras=2, do_calib_camera_pose=True, do_calib_camera_intrinsics=True,
                        do_calib_camera_timeoffset=True)
    s = State(opts, [CameraCalib(cam_id=0), CameraCalib(cam_id=1)], 0.0)
    assert s.max_covariance_size() == 15 + 1 + 2 * (6 + 8)
    assert [v.id for v in s.variables] == [0, 15, 16, 22, 30, 36]
    d = np.sqrt(np.diag(s.Cov))
    np.testing.assert_allclose(d[15], opts.prior_std_timeoffset)
    np.testing.assert_allclose(d[16:19], opts.prior_std_ext_ori)
    np.testing.assert_allclose(d[19:22], opts.prior_std_ext_pos)
    np.testing.assert_allclose(d[22:26], opts.prior_std_focal_center)
    np.testing.assert_allclose(d[26:30], opts.prior_std_distortion)
    assert s.cam_intrinsics_cameras[1].fx == CameraCalib().intrinsics[0]
    with pytest.raises(ValueError, match="num_cameras"):
        State(StateOptions(num_cameras=2), [CameraCalib()], 0.0)
    with pytest.raises(ValueError, match="integration"):
        State(StateOptions(integration="euler"), None, 0.0)
    del rng


def test_ekf_update_matches_dense():
    rng = np.random.default_rng(1)
    state = _make_state(rng)
    clones = list(state.clones_IMU.values())
    lm = state.features_SLAM[5001]
    H_order = [clones[2], lm, state.imu.v(), clones[0]]  # sub-variable and scrambled order
    m = 9
    H = rng.normal(size=(m, 6 + 3 + 3 + 6))
    res = 0.05 * rng.normal(size=m)
    R = _spd(rng, m, 1e-3)
    Hf = _dense_cols(state, H_order, H)
    P = state.Cov.copy()
    S = Hf @ P @ Hf.T + R
    K = P @ Hf.T @ np.linalg.inv(S)
    P_ref = P - K @ S @ K.T
    dx_ref = K @ res
    expected = copy.deepcopy(state)
    StateHelper._apply_correction(expected, dx_ref)
    StateHelper.EKFUpdate(state, H_order, H, res, R)
    # |P| = 0.018, cond(S) = 40: kernel and dense inv(S) updates differ by ~eps*cond*|P| = 2e-16;
    # 1e-13 leaves a 600x margin for other CPUs and still fails a 1e-6 relative error (2e-8)
    np.testing.assert_allclose(state.Cov, P_ref, atol=1e-13)
    _assert_same_values(state, expected, 1e-13)
    np.testing.assert_array_equal(state.Cov, state.Cov.T)
    with pytest.raises(ValueError, match="H must be"):
        StateHelper.EKFUpdate(state, H_order, H[:, :-1], res, R)
    with pytest.raises(ValueError, match="not in the covariance"):
        StateHelper.EKFUpdate(state, [Vec(3)], np.ones((1, 3)), np.ones(1), np.eye(1))


def test_ekf_propagation_general_matches_dense():
    rng = np.random.default_rng(2)
    state = _make_state(rng)
    clone = list(state.clones_IMU.values())[1]
    order_new = [state.imu]
    order_old = [state.imu, clone]
    Phi = rng.normal(size=(15, 21))
    Q = _spd(rng, 15, 1e-3)
    n = state.max_covariance_size()
    F = np.eye(n)
    F[0:15, :] = 0.0
    F[0:15, 0:15] = Phi[:, :15]
    F[0:15, clone.id:clone.id + 6] = Phi[:, 15:]
    E = np.zeros((n, 15))
    E[0:15] = np.eye(15)
    P_ref = F @ state.Cov @ F.T + E @ Q @ E.T
    StateHelper.EKFPropagation(state, order_new, order_old, Phi, Q)
    # worst-case rounding of F P F^T here: 2 n eps max(|F||P||F|^T) = 1.5e-14 (n = 39)
    np.testing.assert_allclose(state.Cov, P_ref, atol=1e-12)


def test_marginalize_ids_and_subvariable_rejection():
    rng = np.random.default_rng(3)
    state = _make_state(rng)
    P = state.Cov.copy()
    clones = list(state.clones_IMU.values())
    target = clones[1]
    others = [v for v in state.variables if v is not target]
    old_ids = {id(v): v.id for v in others}
    t_id = target.id
    keep = np.r_[0:t_id, t_id + 6:P.shape[0]]
    StateHelper.marginalize(state, target)
    np.testing.assert_array_equal(state.Cov, P[np.ix_(keep, keep)])
    assert target.id == -1 and target.q().id == -1 and all(v is not target for v in state.variables)
    for v in others:
        shift = 6 if old_ids[id(v)] > t_id else 0
        assert v.id == old_ids[id(v)] - shift
    # Variables stay contiguous and cover the covariance.
    ends = sorted((v.id, v.id + v.size) for v in state.variables)
    assert ends[0][0] == 0 and ends[-1][1] == state.max_covariance_size()
    assert all(a[1] == b[0] for a, b in zip(ends, ends[1:]))
    assert clones[2].p().id == clones[2].id + 3
    with pytest.raises(ValueError, match="sub-variable"):
        StateHelper.marginalize(state, state.imu.v())
    with pytest.raises(ValueError, match="not a variable"):
        StateHelper.marginalize(state, Vec(2))


def test_clone_full_cross_covariance():
    rng = np.random.default_rng(4)
    state = _make_state(rng)
    P = state.Cov.copy()
    n = P.shape[0]
    new = StateHelper.clone(state, state.imu.pose())
    sel = np.zeros((6, n))
    sel[:, 0:6] = np.eye(6)
    A = np.vstack([np.eye(n), sel])
    np.testing.assert_allclose(state.Cov, A @ P @ A.T, atol=0)
    assert new.id == n and state.variables[-1] is new
    np.testing.assert_array_equal(new.value, state.imu.pose().value)
    vel = StateHelper.clone(state, state.imu.v())
    assert vel.id == n + 6 and vel.size == 3
    np.testing.assert_array_equal(state.Cov[n + 6:, n + 6:], P[6:9, 6:9])


def test_augment_clone_with_time_offset():
    rng = np.random.default_rng(5)
    state = _make_state(rng, n_clones=1, n_slam=0, do_calib_camera_timeoffset=True)
    P = state.Cov.copy()
    n = P.shape[0]
    w = rng.normal(size=3)
    state.timestamp = 1.0
    pose = StateHelper.augment_clone(state, w)
    assert state.clones_IMU[1.0] is pose and state.num_clones() == 2
    J = np.zeros((6, n))
    J[:, 0:6] = np.eye(6)
    J[:, state.calib_dt_CAMtoIMU.id] = np.concatenate([w, state.imu.vel()])
    A = np.vstack([np.eye(n), J])
    # sums of products of P entries in another order: within n eps (|A| |P| |A|^T) per entry
    bound = n * np.finfo(float).eps * (np.abs(A) @ np.abs(P) @ np.abs(A).T)
    np.testing.assert_array_less(np.abs(state.Cov - A @ P @ A.T), bound + 1e-300)
    with pytest.raises(ValueError, match="already exists"):
        StateHelper.augment_clone(state, w)


def test_marginalize_many_equals_the_gather_of_the_kept_rows():
    """Several variables at once (adjacent ones, the last one, one in the middle, given out of
    order): the covariance is exactly the kept rows / columns (marginal of a Gaussian), the
    remaining ids shift by the removed sizes before them, and the variables stay contiguous."""
    rng = np.random.default_rng(13)
    state = _make_state(rng, n_clones=4, n_slam=3)
    P = state.Cov.copy()
    lms = list(state.features_SLAM.values())
    clones = list(state.clones_IMU.values())
    margs = [lms[2], clones[1], lms[0], clones[2]]
    others = [v for v in state.variables if all(v is not m for m in margs)]
    gone = np.concatenate([np.arange(m.id, m.id + m.size) for m in margs])
    keep = np.setdiff1d(np.arange(P.shape[0]), gone)
    new_ids = [int(np.searchsorted(keep, v.id)) for v in others]
    StateHelper.marginalize_many(state, margs)
    np.testing.assert_array_equal(state.Cov, P[np.ix_(keep, keep)])
    assert state.variables == others and all(m.id == -1 for m in margs)
    assert [v.id for v in others] == new_ids
    ends = sorted((v.id, v.id + v.size) for v in state.variables)
    assert ends[0][0] == 0 and ends[-1][1] == state.max_covariance_size()
    assert all(a[1] == b[0] for a, b in zip(ends, ends[1:]))
    with pytest.raises(ValueError, match="twice"):
        StateHelper.marginalize_many(state, [lms[1], lms[1]])


def test_marginalize_old_clone():
    rng = np.random.default_rng(6)
    state = _make_state(rng, n_clones=4, n_slam=0, max_clone_size=3)
    oldest = state.clones_IMU[0.0]
    StateHelper.marginalize_old_clone(state)
    assert 0.0 not in state.clones_IMU and oldest.id == -1 and state.num_clones() == 3
    StateHelper.marginalize_old_clone(state)
    assert state.num_clones() == 3
    assert state.margtimestep() == pytest.approx(0.1)


@pytest.mark.parametrize("use_aruco, kept", [(True, [3, 39, 41]), (False, [41])])
def test_marginalize_slam_keeps_aruco_ids_only_with_aruco(use_aruco, kept):
    """Ids below 4 * max_aruco_features (= 40) are ArUco corners only when ``use_aruco``:
    without it a flagged landmark with a small id (our trackers start at 0 / 1) is marginalized."""
    rng = np.random.default_rng(6)
    state = _make_state(rng, n_clones=3, n_slam=0, max_aruco_features=10)
    for fid in (3, 39, 40, 41, 77):
        lm = Landmark("GLOBAL_3D", featid=fid)
        lm.set_from_xyz(rng.normal(size=3))
        StateHelper.initialize_invertible(state, lm, [state.imu], np.zeros((3, 15)), np.eye(3),
                                          np.eye(3), np.zeros(3))
        lm.should_marg = fid != 41
        state.features_SLAM[fid] = lm
    n = state.max_covariance_size()
    state.Cov = _spd(rng, n, 1e-2)
    keep_vars = [state.imu] + [state.clones_IMU[t] for t in sorted(state.clones_IMU)] + \
        [state.features_SLAM[f] for f in kept]
    keep_idx = np.concatenate([np.arange(v.id, v.id + v.size) for v in keep_vars])
    P_kept = state.Cov[np.ix_(keep_idx, keep_idx)].copy()
    marged = [state.features_SLAM[f] for f in state.features_SLAM if f not in kept]
    assert StateHelper.is_aruco_feature(state, 39, use_aruco) == use_aruco
    assert not StateHelper.is_aruco_feature(state, 40, use_aruco)

    StateHelper.marginalize_slam(state, use_aruco=use_aruco)
    assert sorted(state.features_SLAM) == kept
    assert all(lm.id == -1 for lm in marged)
    assert state.max_covariance_size() == 15 + 18 + 3 * len(kept)
    # the kept variables' joint covariance is untouched (marginal of a Gaussian)
    np.testing.assert_array_equal(StateHelper.get_marginal_covariance(state, keep_vars), P_kept)


def _info_form_reference(state, H_order, H_R, H_L, R, res):
    """Posterior of [x, f] with the prior on x and a flat prior on f (information form)."""
    Hx = _dense_cols(state, H_order, H_R)
    Ri = np.linalg.inv(R)
    P = state.Cov
    n, nf = P.shape[0], H_L.shape[1]
    Lam = np.zeros((n + nf, n + nf))
    Lam[:n, :n] = np.linalg.inv(P) + Hx.T @ Ri @ Hx
    Lam[:n, n:] = Hx.T @ Ri @ H_L
    Lam[n:, :n] = Lam[:n, n:].T
    Lam[n:, n:] = H_L.T @ Ri @ H_L
    eta = np.concatenate([Hx.T @ Ri @ res, H_L.T @ Ri @ res])
    cov = np.linalg.inv(Lam)
    return cov, cov @ eta


def test_initialize_matches_dense_augmented_reference():
    rng = np.random.default_rng(7)
    state = _make_state(rng)
    clones = list(state.clones_IMU.values())
    H_order = [clones[0], clones[2], state.imu]
    m = 10
    H_R = rng.normal(size=(m, 27))
    H_L = rng.normal(size=(m, 3))
    R = 1e-2 * np.eye(m)
    res = 0.01 * rng.normal(size=m)
    lm = Landmark("GLOBAL_3D", featid=9000)
    f0 = np.array([1.0, -2.0, 3.0])
    lm.set_from_xyz(f0)
    cov_ref, dx_ref = _info_form_reference(state, H_order, H_R, H_L, R, res)
    expected = copy.deepcopy(state)
    StateHelper._apply_correction(expected, dx_ref[:-3])
    ok = StateHelper.initialize(state, lm, H_order, H_R.copy(), H_L.copy(), R, res.copy(), 10.0)
    assert ok
    assert lm.id == cov_ref.shape[0] - 3 and state.variables[-1] is lm
    np.testing.assert_allclose(state.Cov, cov_ref, atol=1e-10)
    _assert_same_values(state, expected, 1e-10)
    np.testing.assert_allclose(lm.value, f0 + dx_ref[-3:], atol=1e-10)


def test_initialize_batch_matches_dense_augmented_reference():
    """Three new variables (sizes 3, 1, 3; different pixel noises) initialized in one batch,
    a fourth rejected by its chi2 gate: the posterior of [x, f1, f2, f3] with the prior on x
    and a flat prior on every f (information form over all their rows), the rejected one
    leaving no trace. Tolerance: the information matrix has condition ~1e6 here (prior 1e-2
    against rows of 1e-2..1e-4 noise), so 1e-10 absolute on entries of order 1 is loose."""
    rng = np.random.default_rng(17)
    state = _make_state(rng)
    clones = list(state.clones_IMU.values())
    H_order = [clones[0], clones[2], state.imu]
    k = 27
    items, ref_rows = [], []
    for j, (nf, m, sig2, rep) in enumerate([(3, 10, 1e-2, "GLOBAL_3D"),
                                            (1, 6, 1e-4, "ANCHORED_INVERSE_DEPTH_SINGLE"),
                                            (3, 3, 1e-2, "ANCHORED_3D"),
                                            (3, 8, 1e-4, "GLOBAL_3D")]):
        H_R, H_L = rng.normal(size=(m, k)), rng.normal(size=(m, nf))
        res = 0.01 * rng.normal(size=m)
        if j == 3:
            res = 10.0 * rng.normal(size=m)   # hugely inconsistent: rejected
        lm = Landmark(rep, featid=9100 + j)
        lm.set_from_xyz([0.1 * j, -0.2, 2.0 + j])
        items.append((lm, H_R, H_L, sig2 * np.eye(m), res, 1.0))
        if j != 3:
            ref_rows.append((lm, H_R, H_L, sig2, res))
    n = state.max_covariance_size()
    nf_all = sum(lm.size for lm, *_ in ref_rows)
    H = np.zeros((0, n + nf_all))
    res_all, R_diag, o = [], [], n
    for lm, H_R, H_L, sig2, res in ref_rows:
        rows = np.zeros((res.size, n + nf_all))
        rows[:, :n] = _dense_cols(state, H_order, H_R)
        rows[:, o:o + lm.size] = H_L
        o += lm.size
        H = np.vstack([H, rows])
        res_all.append(res)
        R_diag.append(np.full(res.size, sig2))
    Ri = np.diag(1.0 / np.concatenate(R_diag))
    res_all = np.concatenate(res_all)
    Lam = H.T @ Ri @ H
    Lam[:n, :n] += np.linalg.inv(state.Cov)
    cov_ref = np.linalg.inv(Lam)
    dx_ref = cov_ref @ (H.T @ Ri @ res_all)
    expected = copy.deepcopy(state)
    StateHelper._apply_correction(expected, dx_ref[:n])
    values0 = [np.array(lm.value) for lm, *_ in ref_rows]
    ok = StateHelper.initialize_batch(
        state, [(lm, H_R.copy(), H_L.copy(), R, res.copy(), mult)
                for lm, H_R, H_L, R, res, mult in items], H_order)
    assert ok == [True, True, True, False]
    assert items[3][0].id == -1 and state.variables[-3:] == [lm for lm, *_ in ref_rows]
    np.testing.assert_allclose(state.Cov, cov_ref, atol=1e-10)
    for va, vb in zip(state.variables, expected.variables):
        np.testing.assert_allclose(va.value, vb.value, atol=1e-10)
    o = n
    for (lm, *_), v0 in zip(ref_rows, values0):
        assert lm.id == o
        np.testing.assert_allclose(lm.value, v0 + dx_ref[o:o + lm.size], atol=1e-10)
        o += lm.size


def test_initialize_single_depth_and_chi2_rejection():
    rng = np.random.default_rng(8)
    state = _make_state(rng)
    clone = list(state.clones_IMU.values())[1]
    lm = Landmark("ANCHORED_INVERSE_DEPTH_SINGLE", featid=9001)
    lm.set_from_xyz([0.1, 0.2, 2.0])
    m = 6
    H_R = rng.normal(size=(m, 6))
    H_L = rng.normal(size=(m, 1))
    R = 1e-4 * np.eye(m)
    bad_res = 10.0 * rng.normal(size=m)  # hugely inconsistent with P and R
    P0, n_vars = state.Cov.copy(), len(state.variables)
    assert not StateHelper.initialize(state, lm, [clone], H_R, H_L, R, bad_res, 1.0)
    np.testing.assert_array_equal(state.Cov, P0)
    assert len(state.variables) == n_vars and lm.id == -1
    cov_ref, dx_ref = _info_form_reference(state, [clone], H_R, H_L, R, np.zeros(m))
    assert StateHelper.initialize(state, lm, [clone], H_R, H_L, R, np.zeros(m), 1.0)
    np.testing.assert_allclose(state.Cov, cov_ref, atol=1e-10)
    with pytest.raises(ValueError, match="isotropic"):
        StateHelper.initialize(state, Landmark("GLOBAL_3D"), [clone], H_R, np.ones((m, 3)),
                               np.diag(np.arange(1.0, m + 1)), np.zeros(m), 1.0)


def test_check_covariance_raises():
    rng = np.random.default_rng(10)
    state = _make_state(rng)
    StateHelper.check_covariance(state, "test", full=True)
    clone = list(state.clones_IMU.values())[1]
    i = clone.id + 2
    s = copy.deepcopy(state)
    s.Cov[i, 0] = np.nan
    with pytest.raises(CovarianceError, match="non-finite") as e:
        StateHelper.check_covariance(s, "unit test", full=True)
    assert "clone@" in str(e.value) and "unit test" in str(e.value)
    s = copy.deepcopy(state)
    s.Cov[i, i] = np.inf
    with pytest.raises(CovarianceError, match="non-finite"):
        StateHelper.check_covariance(s)  # diagonal always checked
    s = copy.deepcopy(state)
    s.Cov[i, 1] += 1e-4 * np.sqrt(s.Cov[i, i] * s.Cov[1, 1])
    with pytest.raises(CovarianceError, match="non-symmetric"):
        StateHelper.check_covariance(s, full=True)
    s = copy.deepcopy(state)
    s.Cov[i, 1] += 1e-9 * np.sqrt(s.Cov[i, i] * s.Cov[1, 1])
    StateHelper.check_covariance(s, full=True)  # within the 1e-6 relative tolerance
    s = copy.deepcopy(state)
    lm = s.features_SLAM[5000]
    s.Cov[lm.id + 1, lm.id + 1] = -1e-6
    with pytest.raises(CovarianceError, match="negative diagonal") as e:
        StateHelper.check_covariance(s)
    assert "SLAM feature 5000" in str(e.value) and e.value.row == lm.id + 1
    assert isinstance(e.value, FloatingPointError)


def test_stacked_correction_matches_per_variable_updates():
    """The one-shot correction of all variables gives what each type's own ``update`` gives
    (IMU, clones, extrinsics, intrinsics, time offset, landmarks of both sizes)."""
    rng = np.random.default_rng(21)
    state = _make_state(rng, n_clones=4, n_slam=2, num_cameras=2, do_calib_camera_pose=True,
                        do_calib_camera_intrinsics=True, do_calib_camera_timeoffset=True)
    lm = Landmark("ANCHORED_INVERSE_DEPTH_SINGLE", featid=7000)
    lm.set_value(np.array([0.4]))
    StateHelper.initialize_invertible(state, lm, [state.imu], np.zeros((1, 15)), np.eye(1),
                                      np.eye(1), np.zeros(1))
    n = state.max_covariance_size()
    for trial in range(4):  # the cached layout: reused, extended by an appended landmark,
        # rebuilt after a marginalization
        ref = copy.deepcopy(state)
        dx = 0.05 * rng.normal(size=n)
        for var in ref.variables:
            var.update(dx[var.id:var.id + var.size])
        StateHelper._apply_correction(state, dx)
        # Same floating-point operations in the same order: equal to the last bit; 1e-15
        # would only allow a different but equivalent rounding of the quaternion product.
        for va, vb in zip(state.variables, ref.variables):
            np.testing.assert_allclose(va.value, vb.value, rtol=0, atol=1e-15)
            assert not va.value.flags.writeable
        for c_a, c_b in zip(state.clones_IMU.values(), ref.clones_IMU.values()):
            np.testing.assert_allclose(c_a.Rot(), c_b.Rot(), rtol=0, atol=1e-15)
            np.testing.assert_array_equal(c_a.quat(), c_a.value[0:4])
            np.testing.assert_array_equal(c_a.pos(), c_a.value[4:7])
        imu = state.imu
        np.testing.assert_array_equal(imu.value, np.concatenate(
            [imu.quat(), imu.pos(), imu.vel(), imu.bias_g(), imu.bias_a()]))
        np.testing.assert_allclose(imu.Rot() @ imu.Rot().T, np.eye(3), atol=1e-14)
        if trial == 1:
            lm3 = Landmark("GLOBAL_3D", featid=7001)
            lm3.set_value(rng.normal(size=3))
            StateHelper.initialize_invertible(state, lm3, [state.imu], np.zeros((3, 15)),
                                              np.eye(3), np.eye(3), np.zeros(3))
            n = state.max_covariance_size()
        if trial == 2:
            StateHelper.marginalize(state, list(state.clones_IMU.values())[0])
            del state.clones_IMU[min(state.clones_IMU)]
            n = state.max_covariance_size()
    with pytest.raises(ValueError, match="not finite"):
        StateHelper._apply_correction(state, np.full(n, np.nan))


def test_lower_triangular_solve_matches_scipy():
    import scipy.linalg
    from openvins_py.state.state_helper import _solve_lower
    rng = np.random.default_rng(22)
    A = rng.normal(size=(6, 6))
    L = np.linalg.cholesky(A @ A.T + 6 * np.eye(6))
    B = rng.normal(size=(6, 4))
    for Lx in (L, np.asfortranarray(L)):
        for Bx in (B, B[:, 0], np.ascontiguousarray(B.T).T):
            ref = scipy.linalg.solve_triangular(Lx, Bx, lower=True)
            # The same LAPACK routine on the same system: equal to the last bit; 1e-14 would be
            # the conditioning bound (cond(L) < 10) if scipy ever changed its call.
            np.testing.assert_allclose(_solve_lower(Lx, Bx), ref, rtol=0, atol=1e-14)
    assert _solve_lower(L[:0, :0], np.zeros((0, 3))).shape == (0, 3)


def test_index_runs_cache_follows_the_layout():
    """The cached covariance indices of a variable list follow id changes (marginalization
    shifts the later variables), are read-only, and the variable checks still apply."""
    from openvins_py.state.state_helper import _index_runs
    rng = np.random.default_rng(23)
    state = _make_state(rng, n_clones=4, n_slam=2)
    clones = list(state.clones_IMU.values())
    lms = list(state.features_SLAM.values())
    order = clones[1:] + lms

    def reference(variables):   # plain concatenation of each variable's id range
        return np.concatenate([np.arange(v.id, v.id + v.size) for v in variables])

    for _ in range(2):   # computed, then from the cache
        idx, runs = _index_runs(order, "test")
        np.testing.assert_array_equal(idx, reference(order))
        assert not idx.flags.writeable
        assert runs == [(0, clones[1].id, 18 + 6)]   # clones 1..3 then both landmarks
    StateHelper.marginalize(state, clones[0])
    del state.clones_IMU[min(state.clones_IMU)]
    idx, _ = _index_runs(order, "test")
    np.testing.assert_array_equal(idx, reference(order))
    assert idx[0] == clones[1].id == 15
    idx, runs = _index_runs([lms[1], clones[2]], "test")   # order kept, two runs
    np.testing.assert_array_equal(idx, reference([lms[1], clones[2]]))
    assert runs == [(0, lms[1].id, 3), (3, clones[2].id, 6)]
    with pytest.raises(ValueError, match="not in the covariance"):
        _index_runs([clones[0]], "test")
    with pytest.raises(TypeError, match="expected Type"):
        _index_runs([clones[1], "x"], "test")


def test_square_block_gather_matches_fancy_indexing():
    """Covariance blocks over scattered indices (more runs than block copies are used for):
    the gather kernel copies exactly what NumPy's ``P[np.ix_(idx, idx)]`` gives."""
    from openvins_py.state.state_helper import _square_block
    rng = np.random.default_rng(24)
    P = rng.normal(size=(40, 40))
    for idx in (np.array([3, 9, 10, 11, 20, 25, 26, 39, 0]), np.arange(5, 17), np.array([7])):
        got = _square_block(P, idx.astype(np.int64))
        np.testing.assert_array_equal(got, P[np.ix_(idx, idx)])
        assert got.flags.c_contiguous
