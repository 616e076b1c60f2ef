"""The observability-constrained MSCKF update (``update_jacobians: oc``): the unobservable
directions of the clone window, their projection out of ``H``, and the information the update
adds along the first estimates' yaw."""
import numpy as np
import pytest

from openvins_py.core.config import ConfigError, load_config
from openvins_py.feat.options import FeatureInitializerOptions
from openvins_py.update import kernels as kn
from openvins_py.update import representations as rp
from openvins_py.update.options import RobustOptions, UpdaterOptions
from openvins_py.update.updater_helper import UpdateWindow, project_out, unobservable_basis
from openvins_py.update.updater_msckf import UpdaterMSCKF, chi2_thresholds
from openvins_py.utils.quat_ops import exp_so3, rot_2_quat

from test_msckf_batch import _features, _state
from pathlib import Path

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "sim_default" / "estimator_config.yaml"


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _moved_estimates(st, rng, dtheta=0.02, dp=0.1):
    """Clone estimates moved away from their first estimates (as after large updates)."""
    for c in st.clones_IMU.values():
        R = exp_so3(rng.normal(0, dtheta, 3)) @ c.Rot()
        c.set_value(np.concatenate([rot_2_quat(R), c.pos() + rng.normal(0, dp, 3)]))


def test_unobservable_basis_is_a_global_yaw_and_translation_of_the_clones():
    rng = np.random.default_rng(5)
    R = np.stack([exp_so3(rng.normal(0, 1.0, 3)) for _ in range(4)])
    p = rng.normal(0, 5.0, (4, 3))
    N = unobservable_basis(R, p, 4 * 6 + 9)
    assert N.shape == (33, 4) and np.all(N[24:] == 0.0)
    # finite yaw of the global frame: p' = Rz p, R_GtoI' = R_GtoI Rz^T
    a = 1e-6
    for k in range(4):
        R2, p2 = R[k] @ _rz(a).T, _rz(a) @ p[k]
        # JPL error: R2 = (I - [dtheta]x) R  ->  [dtheta]x = I - R2 R^T
        D = np.eye(3) - R2 @ R[k].T
        dtheta = np.array([D[2, 1], D[0, 2], D[1, 0]])
        np.testing.assert_allclose(dtheta / a, N[6 * k:6 * k + 3, 0], atol=1e-6)
        np.testing.assert_allclose((p2 - p[k]) / a, N[6 * k + 3:6 * k + 6, 0], atol=1e-5)
        np.testing.assert_array_equal(N[6 * k + 3:6 * k + 6, 1:4], np.eye(3))
        np.testing.assert_array_equal(N[6 * k:6 * k + 3, 1:4], np.zeros((3, 3)))


def test_project_out_is_the_smallest_change_that_annihilates_the_directions():
    rng = np.random.default_rng(6)
    H = rng.normal(0, 100.0, (40, 30))
    N = rng.normal(0, 1.0, (30, 4))
    Hp = project_out(H, N)
    assert np.abs(Hp @ N).max() < 1e-10 * np.abs(H).max()
    # the change lies in the row space of N^T (orthogonal to every vector N annihilates)
    Q, _ = np.linalg.qr(N, mode="complete")
    np.testing.assert_allclose((H - Hp) @ Q[:, 4:], 0.0, atol=1e-9)
    # nothing to do when H N = 0 already
    H0 = Hp.copy()
    np.testing.assert_allclose(project_out(H0, N), H0, atol=1e-10)


def _stacked_jacobian(st, feats, window):
    clone_times = np.array(list(st.clones_IMU.keys()))
    for f in feats:
        f.clean_old_measurements(clone_times)
    feats = [f for f in feats if f.num_measurements() >= 2]
    from openvins_py.feat.feature_initializer import triangulate_features
    ok = triangulate_features(feats, window.stacked_clones(), FeatureInitializerOptions())
    good = [f for f, o in zip(feats, ok) if o]
    code = rp.rep_code(st.options.feat_rep_msckf)
    offsets, obs_clone, obs_cam, uv = window.observations_batch(good)
    lam, bearing, a_clone, a_cam = window.representation_batch(good, code)
    H, _, status = kn.msckf_features_stack(
        code, lam, bearing, a_clone, a_cam, window.R_GtoI, window.p_IinG, window.R_GtoI_lin,
        window.p_IinG_lin, window.zeros_K3, offsets, obs_clone, obs_cam, uv, window.R_ItoC,
        window.p_IinC, window.calib8, window.model_codes, window.calib_ext, window.calib_intr,
        window.marginal_covariance(), 1.0, 1e9, chi2_thresholds(2 * int(np.diff(offsets).max())))
    return H


@pytest.mark.parametrize("rep", ["GLOBAL_3D", "ANCHORED_MSCKF_INVERSE_DEPTH"])
def test_jacobians_annihilate_the_directions_of_their_linearization_point(rep):
    rng = np.random.default_rng(7)
    st = _state(rng, rep=rep)
    feats = _features(st, rng)
    _moved_estimates(st, rng)
    for current in (False, True):  # at the first estimates / at the current ones
        window = UpdateWindow(st, current_jacobians=current)
        H = _stacked_jacobian(st, [f.copy() for f in feats], window)
        N_lin = unobservable_basis(window.R_GtoI_lin, window.p_IinG_lin, window.num_cols)
        N_lin /= np.linalg.norm(N_lin, axis=0)
        assert np.abs(H @ N_lin).max() < 1e-9 * np.abs(H).max()
        if current:  # the current Jacobians see the first estimates' yaw: it must go
            N_fej = window.unobservable_directions()
            N_fej /= np.linalg.norm(N_fej, axis=0)
            assert np.abs(H @ N_fej[:, 0]).max() > 1e-4 * np.abs(H).max()
            assert np.abs(project_out(H, N_fej) @ N_fej).max() < 1e-9 * np.abs(H).max()


def _yaw_information_gain(mode, do_fej=True):
    """``n^T (P+^-1 - P^-1) n`` along the first estimates' yaw ``n`` of the clones (zero
    elsewhere) for one MSCKF update, and ``n^T P^-1 n`` before it."""
    rng = np.random.default_rng(8)
    st = _state(rng, calib=False)
    st.options.do_fej = do_fej
    st.options.update_jacobians = mode
    feats = _features(st, rng)
    _moved_estimates(st, rng)
    clones = list(st.clones_IMU.values())
    n = np.zeros(st.Cov.shape[0])
    N = unobservable_basis(np.stack([c.Rot_fej() for c in clones]),
                           np.stack([c.pos_fej() for c in clones]), 6 * len(clones))
    for k, c in enumerate(clones):
        n[c.id:c.id + 6] = N[6 * k:6 * k + 6, 0]
    info0 = n @ np.linalg.solve(st.Cov, n)
    # the plain update: no reprojection check or re-test (robust gating is tested elsewhere)
    UpdaterMSCKF(UpdaterOptions(chi2_multipler=1e9, sigma_pix=1.0), FeatureInitializerOptions(),
                 RobustOptions(max_reproj_sigma=1e9, retest_mult=0.0)).update(st, feats)
    return n @ np.linalg.solve(st.Cov, n) - info0, info0


def test_oc_update_adds_no_information_along_the_first_estimates_yaw():
    gain_oc, info0 = _yaw_information_gain("oc")
    gain_fej, _ = _yaw_information_gain("fej")
    gain_current, _ = _yaw_information_gain("oc", do_fej=False)  # plain EKF
    assert abs(gain_oc) < 1e-6 * info0 and abs(gain_fej) < 1e-6 * info0
    assert gain_current > 1e-3 * info0  # without the constraint the yaw looks observable


def test_update_jacobians_key_is_checked():
    opts = load_config(str(CONFIG), overrides={"update_jacobians": "oc"})
    assert opts.state.update_jacobians == "oc"
    with pytest.raises(ConfigError, match="update_jacobians"):
        load_config(str(CONFIG), overrides={"update_jacobians": "first"})


# ------------------------------------------------------------------ SLAM landmarks
from openvins_py.state import StateHelper  # noqa: E402
from openvins_py.update.updater_helper import landmark_unobservable_rows  # noqa: E402

from test_updater_slam import _feature, _make_state, _updater  # noqa: E402


@pytest.mark.parametrize("rep", [rp.GLOBAL_3D, rp.GLOBAL_FULL_INVERSE_DEPTH])
def test_landmark_rows_are_a_global_yaw_and_translation_of_the_point(rep):
    p = np.array([1.2, -0.7, 4.0])
    lam = rp.lambda_from_global(rep, p, np.eye(3), np.zeros(3), np.eye(3), np.zeros(3),
                                np.zeros(3))
    N = landmark_unobservable_rows(rep, lam)
    a = 1e-6
    moved = [_rz(a) @ p] + [p + a * e for e in np.eye(3)]
    for j, q in enumerate(moved):
        lam2 = rp.lambda_from_global(rep, q, np.eye(3), np.zeros(3), np.eye(3), np.zeros(3),
                                     np.zeros(3))
        np.testing.assert_allclose((lam2 - lam) / a, N[:, j], atol=1e-5)
    for anchored in (rp.ANCHORED_3D, rp.ANCHORED_INVERSE_DEPTH_SINGLE):
        assert not np.any(landmark_unobservable_rows(anchored, np.ones(rp.REP_SIZES[anchored])))


def _slam_state(rep, mode, do_fej=True):
    rng = np.random.default_rng(40 + rep)
    st = _make_state(rng)
    st.options.feat_rep_slam = rp.REP_NAMES[rep]
    st.options.do_fej = do_fej
    st.options.update_jacobians = mode
    upd = _updater()
    pts = [np.array([0.4, -0.2, 4.0]), np.array([-0.5, 0.3, 5.0]), np.array([0.1, 0.5, 3.5])]
    assert len(upd.delayed_init(st, [_feature(st, rng, 10 + i, p) for i, p in enumerate(pts)])) == 3
    _moved_estimates(st, rng, dtheta=0.01, dp=0.05)
    for lm in st.features_SLAM.values():
        lm.set_value(np.asarray(lm.value) * (1.0 + 0.05 * rng.normal(size=lm.size)))
    return st, upd, pts, rng


def _yaw_vector(st):
    """The first estimates' yaw over the whole state (clones and landmarks, zero elsewhere)."""
    n = np.zeros(st.Cov.shape[0])
    for c in st.clones_IMU.values():
        n[c.id:c.id + 6] = unobservable_basis(c.Rot_fej()[None], c.pos_fej()[None], 6)[:, 0]
    for lm in st.features_SLAM.values():
        n[lm.id:lm.id + lm.size] = landmark_unobservable_rows(
            rp.rep_code(lm.feat_representation), lm.fej)[:, 0]
    return n


@pytest.mark.parametrize("rep", [rp.GLOBAL_3D, rp.GLOBAL_FULL_INVERSE_DEPTH,
                                 rp.ANCHORED_MSCKF_INVERSE_DEPTH])
def test_oc_slam_update_adds_no_information_along_the_first_estimates_yaw(rep):
    gains = {}
    for mode, do_fej in (("oc", True), ("fej", True), ("oc", False)):
        st, upd, pts, rng = _slam_state(rep, mode, do_fej)
        n = _yaw_vector(st)
        info0 = n @ np.linalg.solve(st.Cov, n)
        feats = [_feature(st, rng, 10 + i, p) for i, p in enumerate(pts)]
        upd.options.chi2_multipler = 1e9  # the moved estimates leave large residuals
        upd.update(st, feats)
        assert upd.last_stats["used"] == 3
        gains[(mode, do_fej)] = (n @ np.linalg.solve(st.Cov, n) - info0) / info0
    assert abs(gains[("oc", True)]) < 1e-6 and abs(gains[("fej", True)]) < 1e-6
    assert gains[("oc", False)] > 1e-4  # plain EKF: the yaw looks observable


@pytest.mark.parametrize("mode", ["batch", "sequential"])
@pytest.mark.parametrize("rep", [rp.GLOBAL_3D, rp.ANCHORED_INVERSE_DEPTH_SINGLE])
def test_oc_delayed_init_system_annihilates_the_first_estimates_yaw(rep, mode, monkeypatch):
    seen = []
    real, real_batch = StateHelper.initialize, StateHelper.initialize_batch

    def spy(state, lm, H_order, H_x, H_f, R, r, mult):
        seen.append((state, lm, list(H_order), np.hstack([H_x, H_f])))
        return real(state, lm, H_order, H_x, H_f, R, r, mult)

    def spy_batch(state, items, H_order):
        seen.extend((state, lm, list(H_order), np.hstack([H_x, H_f]))
                    for lm, H_x, H_f, _, _, _ in items)
        return real_batch(state, items, H_order)

    monkeypatch.setattr(StateHelper, "initialize", staticmethod(spy))
    monkeypatch.setattr(StateHelper, "initialize_batch", staticmethod(spy_batch))
    rng = np.random.default_rng(50)
    st = _make_state(rng)
    st.options.feat_rep_slam = rp.REP_NAMES[rep]
    st.options.update_jacobians = "oc"
    st.options.slam_delayed_init = mode
    _moved_estimates(st, rng, dtheta=0.01, dp=0.05)
    assert len(_updater().delayed_init(st, [_feature(st, rng, 3, [0.3, 0.1, 4.5])])) == 1
    state, lm, order, H = seen[0]
    n = np.concatenate([unobservable_basis(c.Rot_fej()[None], c.pos_fej()[None], 6)[:, 0]
                        for c in order] +
                       [landmark_unobservable_rows(rp.rep_code(lm.feat_representation),
                                                   lm.fej)[:, 0]])
    assert np.abs(H @ n).max() < 1e-9 * np.abs(H).max()


# ------------------------------------------------------------------------------ anchor change
def _yaw_information(st, n):
    return n @ np.linalg.solve(st.Cov, n)


@pytest.mark.parametrize("rep", [rp.ANCHORED_3D, rp.ANCHORED_FULL_INVERSE_DEPTH,
                                 rp.ANCHORED_MSCKF_INVERSE_DEPTH,
                                 rp.ANCHORED_INVERSE_DEPTH_SINGLE])
def test_anchor_change_adds_no_information_along_the_first_estimates_yaw(rep):
    """Issue 14: with FEJ the anchor change ``lambda_new = g(lambda, anchor_old, anchor_new)``
    must map the first estimates' global yaw (clones turned, anchored landmark unchanged) onto
    itself, or the following updates take yaw information the images do not carry. The
    change is an invertible map ``Phi``, so the information ``n^T P^-1 n`` along that yaw is
    unchanged exactly when ``Phi n = n``. Reference: ``Phi`` built densely from
    :func:`anchor_change_jacobian` at the *current* anchors (the pre-fix linearization) does
    change it, so this test can fail."""
    from openvins_py.update.updater_slam import anchor_change_jacobian
    st, upd, _, _ = _slam_state(rep, "fej")
    lm = st.features_SLAM[10]
    times = sorted(st.clones_IMU)
    assert upd.perform_anchor_change(st, lm, times[0], 0)
    n = _yaw_vector(st)
    assert not np.any(n[lm.id:lm.id + lm.size])  # anchored: invariant to the yaw
    info0 = _yaw_information(st, n)
    P0 = st.Cov.copy()
    old, new, ext = st.clones_IMU[times[0]], st.clones_IMU[times[-1]], st.calib_IMUtoCAM[0]
    lam0 = np.array(lm.value)
    bearing0 = None if lm.bearing_single is None else np.array(lm.bearing_single)
    assert upd.perform_anchor_change(st, lm, times[-1], 0)
    # relative to info0; the covariance is well conditioned (cond ~ 1e2), so round-off of
    # the solve is ~1e-13
    assert abs(_yaw_information(st, n) - info0) < 1e-9 * info0
    _, _, J_lam, J_ao, J_an, _, _ = anchor_change_jacobian(
        rep, lam0, bearing0, old.Rot(), old.pos(), ext.Rot(), ext.pos(), new.Rot(), new.pos(),
        ext.Rot(), ext.pos())
    Phi = np.eye(P0.shape[0])
    rows = np.arange(lm.id, lm.id + lm.size)
    Phi[rows, :] = 0.0
    Phi[np.ix_(rows, rows)] = J_lam
    Phi[np.ix_(rows, np.arange(old.id, old.id + 6))] += J_ao
    Phi[np.ix_(rows, np.arange(new.id, new.id + 6))] += J_an
    P_cur = Phi @ P0 @ Phi.T
    if rep != rp.ANCHORED_INVERSE_DEPTH_SINGLE:
        # the estimates were moved by ~0.01 rad / 5 cm from their first estimates: the
        # current-anchor Phi moves the landmark along the yaw by ~1e-2 of its size (the
        # single depth has one row only, along the bearing, which the yaw hardly moves)
        assert abs(n @ np.linalg.solve(P_cur, n) - info0) > 1e-4 * info0
