"""SLAM updater: anchor change vs finite differences, delayed initialization vs a dense EKF
with a diffuse feature prior, single-depth bearing projection, and short simulated runs."""
import copy
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from openvins_py.feat.feature import Feature
from openvins_py.state import State, StateHelper
from openvins_py.state.options import StateOptions
from openvins_py.update import representations as rp
from openvins_py.update.jacobians import feature_jacobian_kernel
from openvins_py.update.options import UpdaterOptions
from openvins_py.update.updater_helper import UpdateWindow
from openvins_py.update.updater_slam import UpdaterSLAM, anchor_change_jacobian
from openvins_py.feat.options import FeatureInitializerOptions
from openvins_py.utils.quat_ops import rot_2_quat
from openvins_py.utils.sensor_calib import CameraCalib

ANCHORED = [rp.ANCHORED_3D, rp.ANCHORED_FULL_INVERSE_DEPTH, rp.ANCHORED_MSCKF_INVERSE_DEPTH,
            rp.ANCHORED_INVERSE_DEPTH_SINGLE]
ALL_REPS = list(range(6))
DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
REPO = Path(__file__).resolve().parents[2]


def _rot(v):
    return Rotation.from_rotvec(v).as_matrix()


def _left(R, dtheta):
    """Left error convention ``R = (I - [dtheta]x) R_hat`` (exactly: exp(-dtheta) R_hat)."""
    return _rot(-np.asarray(dtheta)) @ R


# ------------------------------------------------------------------------------ anchor change
def _g(rep, lam, b_old, b_new, Ro, po, Rn, pn, Re_o, pe_o, Re_n, pe_n):
    p_FinG = rp.global_from_lambda(rep, np.atleast_1d(lam), Ro, po, Re_o, pe_o, b_old)
    return rp.lambda_from_global(rep, p_FinG, Rn, pn, Re_n, pe_n, b_new)


@pytest.mark.parametrize("rep", ANCHORED)
def test_anchor_change_jacobian_matches_finite_differences(rep):
    rng = np.random.default_rng(10 + rep)
    Ro, Rn = _rot(rng.normal(0, 0.2, 3)), _rot(rng.normal(0, 0.2, 3))
    po, pn = rng.normal(0, 0.3, 3), rng.normal(0, 0.3, 3) + [0.4, 0.0, 0.0]
    Re_o, Re_n = _rot(rng.normal(0, 0.1, 3)), _rot(rng.normal(0, 0.1, 3))
    pe_o, pe_n = rng.normal(0, 0.05, 3), rng.normal(0, 0.05, 3)
    p_FinG = np.array([0.6, -0.3, 5.0])
    b_old = rp.bearing_from_global(p_FinG, Ro, po, Re_o, pe_o)
    lam = rp.lambda_from_global(rep, p_FinG, Ro, po, Re_o, pe_o, b_old)
    lam_new, b_new, J_lam, J_ao, J_an, J_eo, J_en = anchor_change_jacobian(
        rep, lam, b_old, Ro, po, Re_o, pe_o, Rn, pn, Re_n, pe_n)
    # the point does not move
    np.testing.assert_allclose(rp.global_from_lambda(rep, lam_new, Rn, pn, Re_n, pe_n, b_new),
                               p_FinG, atol=1e-10)
    np.testing.assert_allclose(lam_new, _g(rep, lam, b_old, b_new, Ro, po, Rn, pn, Re_o, pe_o,
                                           Re_n, pe_n), atol=1e-12)
    args = dict(lam=lam, Ro=Ro, po=po, Rn=Rn, pn=pn, Re_o=Re_o, pe_o=pe_o, Re_n=Re_n, pe_n=pe_n)

    def g(**over):
        a = dict(args, **over)
        return _g(rep, a["lam"], b_old, b_new, a["Ro"], a["po"], a["Rn"], a["pn"], a["Re_o"],
                  a["pe_o"], a["Re_n"], a["pe_n"])

    eps = 1e-6

    def fd(fun, n):
        return np.array([(fun(e) - fun(-e)) / (2 * eps) for e in np.eye(n) * eps]).T

    num = {
        "lam": fd(lambda e: g(lam=lam + e), lam.size),
        "ao": np.hstack([fd(lambda e: g(Ro=_left(Ro, e)), 3), fd(lambda e: g(po=po + e), 3)]),
        "an": np.hstack([fd(lambda e: g(Rn=_left(Rn, e)), 3), fd(lambda e: g(pn=pn + e), 3)]),
        "eo": np.hstack([fd(lambda e: g(Re_o=_left(Re_o, e)), 3),
                         fd(lambda e: g(pe_o=pe_o + e), 3)]),
        "en": np.hstack([fd(lambda e: g(Re_n=_left(Re_n, e)), 3),
                         fd(lambda e: g(pe_n=pe_n + e), 3)]),
    }
    for key, J in (("lam", J_lam), ("ao", J_ao), ("an", J_an), ("eo", J_eo), ("en", J_en)):
        scale = max(1.0, np.abs(num[key]).max())
        np.testing.assert_allclose(J, num[key], atol=1e-6 * scale, err_msg=key)
    # a wrong sign on the new anchor would be caught
    assert np.abs(J_an).max() > 1e-3


# ------------------------------------------------------------------------------ small state
def _make_state(rng, n_clones=5, calib_ext=False, calib_intr=False, cams=None):
    """Clones along x, random SPD covariance; ``cams`` (default one radtan camera)."""
    if cams is None:
        cams = [CameraCalib(cam_id=0, intrinsics=np.array([450.0, 452.0, 376.0, 240.0]),
                            distortion=np.array([-0.2, 0.05, 1e-4, -2e-4]))]
    opts = StateOptions(max_clone_size=n_clones, do_calib_camera_pose=calib_ext,
                        do_calib_camera_intrinsics=calib_intr, num_cameras=len(cams))
    st = State(opts, cams, 0.0)
    for k in range(n_clones):
        R = _rot(rng.normal(0, 0.05, 3))
        x = np.concatenate([rot_2_quat(R), [0.15 * k, 0.02 * k, 0.0], np.zeros(9)])
        st.imu.set_value(x)
        st.imu.set_fej(x)
        st.timestamp = 0.1 * (k + 1)
        StateHelper.augment_clone(st, np.zeros(3))
    n = st.max_covariance_size()
    A = rng.normal(size=(n, n))
    st.Cov = 1e-4 * (A @ A.T / n + 0.2 * np.eye(n))
    return st


def _stereo_cams():
    """Two radtan cameras, cam1 ~11 cm beside cam0 and slightly rotated (EuRoC-like)."""
    return [CameraCalib(cam_id=0, intrinsics=np.array([450.0, 452.0, 376.0, 240.0]),
                        distortion=np.array([-0.2, 0.05, 1e-4, -2e-4])),
            CameraCalib(cam_id=1, intrinsics=np.array([455.0, 454.0, 370.0, 245.0]),
                        distortion=np.array([-0.25, 0.06, -2e-4, 1e-4]),
                        q_ItoC=rot_2_quat(_rot([0.01, -0.02, 0.005])),
                        p_IinC=np.array([-0.11, 0.002, 0.001]))]


def _feature(st, rng, featid, p_FinG, sigma_px=0.5):
    """Measurements of ``p_FinG`` in every clone of camera 0 (+ noise)."""
    window = UpdateWindow(st)
    K = len(window.times)
    obs_clone = np.arange(K, dtype=np.int64)
    obs_cam = np.zeros(K, dtype=np.int64)
    r, _, _, ok = feature_jacobian_kernel(
        rp.GLOBAL_3D, np.asarray(p_FinG, float), np.zeros(3), 0, 0, window.R_GtoI,
        window.p_IinG, window.R_GtoI, window.p_IinG, window.zeros_K3, window.zeros_K3,
        obs_clone, obs_cam, np.zeros((K, 2)), window.R_ItoC, window.p_IinC, window.calib8,
        window.model_codes, False, False, False)
    assert ok
    uv = -r.reshape(K, 2) + rng.normal(0, sigma_px, (K, 2))
    uvn = st.cam_intrinsics_cameras[0].undistort(uv)
    f = Feature(featid)
    f.set_measurements(0, window.times, uv, uvn)
    return f


def _updater():
    return UpdaterSLAM(UpdaterOptions(chi2_multipler=1.0, sigma_pix=1.0),
                       FeatureInitializerOptions())


def _full_idx(variables):
    return np.concatenate([np.arange(v.id, v.id + v.size) for v in variables])


@pytest.mark.parametrize("rep", ALL_REPS)
def test_delayed_init_matches_dense_ekf_with_diffuse_prior(rep):
    """Delayed init (Givens split + invertible init + update) equals the EKF update of the
    state augmented with the feature under a diffuse prior; for the single depth, the 3D
    point is initialized that way and its bearing then marginalized (seed's description)."""
    rng = np.random.default_rng(100 + rep)
    st = _make_state(rng, calib_ext=True)
    st.options.feat_rep_slam = rp.REP_NAMES[rep]
    feat = _feature(st, rng, 7, [0.4, -0.2, 4.0])
    upd = _updater()

    # the linearization the updater uses, taken on an untouched copy
    ref_state = copy.deepcopy(st)
    ref_feat = feat.copy()
    ref_feat.clean_old_measurements(list(ref_state.clones_IMU))
    window = UpdateWindow(ref_state)
    assert window.triangulate(upd.initializer, [ref_feat]) == [True]
    lin_rep = rp.ANCHORED_MSCKF_INVERSE_DEPTH if rep == rp.ANCHORED_INVERSE_DEPTH_SINGLE else rep
    lm0, r, H_x, H_f = upd._init_system(window, ref_feat, lin_rep)
    assert H_f.shape[1] == 3

    added = upd.delayed_init(st, [feat])
    assert len(added) == 1 and feat.to_delete
    lm = st.features_SLAM[7]
    assert lm.feat_representation == rp.REP_NAMES[rep]

    # dense reference: information-form update of [x, f] with no prior information on f
    # (the diffuse limit), unit pixel noise
    n = ref_state.max_covariance_size()
    idx = _full_idx(window.H_order)
    H = np.zeros((r.size, n + 3))
    H[:, idx] = H_x
    H[:, n:] = H_f
    info = H.T @ H
    info[:n, :n] += np.linalg.inv(ref_state.Cov)
    P_post = np.linalg.inv(info)
    P_post = 0.5 * (P_post + P_post.T)
    dx = P_post @ (H.T @ r)
    lam_post = np.asarray(lm0.value) + dx[n:]
    if rep == rp.ANCHORED_INVERSE_DEPTH_SINGLE:
        # marginalize the bearing [alpha, beta]; rho = rho_z * b_z along the fixed bearing
        b = lm.bearing_single
        keep = np.r_[np.arange(n), n + 2]
        T = np.eye(n + 1)
        T[n, n] = b[2]
        P_post = T @ P_post[np.ix_(keep, keep)] @ T.T
        lam_post = np.array([lam_post[2] * b[2]])
        dx = np.r_[dx[:n], 0.0]
    got = st.Cov
    assert got.shape == P_post.shape
    scale = np.abs(P_post).max()
    np.testing.assert_allclose(got, P_post, atol=2e-6 * scale, rtol=0)
    np.testing.assert_allclose(lm.value, lam_post, rtol=1e-6, atol=1e-9)
    # the state correction from the remaining rows
    for va, vb in zip(st.variables[:len(ref_state.variables)], ref_state.variables):
        if va.size == 6:
            np.testing.assert_allclose(va.value[4:], vb.value[4:] + dx[va.id + 3:va.id + 6],
                                       atol=1e-9)


@pytest.mark.parametrize("rep", ALL_REPS)
def test_batched_delayed_init_matches_dense_ekf_with_diffuse_prior(rep):
    """slam_delayed_init=batch: three features initialized together equal the EKF update of
    the state augmented with the three points under a diffuse prior, all linearized at the
    estimate before the batch (what the batch uses: no relinearization between them); for the
    single depth, each point's bearing is then marginalized. Same tolerances as the one-feature
    test above (the condition of the diffuse-limit information matrix)."""
    rng = np.random.default_rng(200 + rep)
    st = _make_state(rng, calib_ext=True)
    st.options.feat_rep_slam = rp.REP_NAMES[rep]
    st.options.slam_delayed_init = "batch"
    feats = [_feature(st, rng, 7 + i, p) for i, p in
             enumerate([[0.4, -0.2, 4.0], [-0.6, 0.3, 6.0], [0.1, 0.5, 3.0]])]
    upd = _updater()

    ref_state = copy.deepcopy(st)
    ref_feats = [f.copy() for f in feats]
    for f in ref_feats:
        f.clean_old_measurements(list(ref_state.clones_IMU))
    window = UpdateWindow(ref_state)
    assert window.triangulate(upd.initializer, ref_feats) == [True] * 3
    lin_rep = rp.ANCHORED_MSCKF_INVERSE_DEPTH if rep == rp.ANCHORED_INVERSE_DEPTH_SINGLE else rep
    systems = [upd._init_system(window, f, lin_rep) for f in ref_feats]

    added = upd.delayed_init(st, feats)
    assert [lm.featid for lm in added] == [7, 8, 9]
    assert upd.last_stats["initialized"] == 3

    n = ref_state.max_covariance_size()
    idx = _full_idx(window.H_order)
    H = np.zeros((sum(r.size for _, r, _, _ in systems), n + 9))
    r_all = np.concatenate([r for _, r, _, _ in systems])
    row = 0
    for i, (_, r, H_x, H_f) in enumerate(systems):
        H[row:row + r.size, idx] = H_x
        H[row:row + r.size, n + 3 * i:n + 3 * i + 3] = H_f
        row += r.size
    info = H.T @ H
    info[:n, :n] += np.linalg.inv(ref_state.Cov)
    P_post = np.linalg.inv(info)
    P_post = 0.5 * (P_post + P_post.T)
    dx = P_post @ (H.T @ r_all)
    lam_post = [np.asarray(lm0.value) + dx[n + 3 * i:n + 3 * i + 3]
                for i, (lm0, _, _, _) in enumerate(systems)]
    if rep == rp.ANCHORED_INVERSE_DEPTH_SINGLE:
        keep = np.r_[np.arange(n), n + 2, n + 5, n + 8]
        T = np.eye(n + 3)
        for i, lm in enumerate(added):
            b = lm.bearing_single
            T[n + i, n + i] = b[2]
            lam_post[i] = np.array([lam_post[i][2] * b[2]])
        P_post = T @ P_post[np.ix_(keep, keep)] @ T.T
    got = st.Cov
    assert got.shape == P_post.shape
    scale = np.abs(P_post).max()
    np.testing.assert_allclose(got, P_post, atol=2e-6 * scale, rtol=0)
    for lm, lp in zip(added, lam_post):
        np.testing.assert_allclose(lm.value, lp, rtol=1e-6, atol=1e-9)
    for va, vb in zip(st.variables[:len(ref_state.variables)], ref_state.variables):
        if va.size == 6:
            np.testing.assert_allclose(va.value[4:], vb.value[4:] + dx[va.id + 3:va.id + 6],
                                       atol=1e-9)


def test_single_depth_projection_uses_the_rho_column():
    """``rho`` column from the MSCKF-inverse-depth linearization equals the single-depth
    kernel's own Jacobian (the projected update itself is checked against a dense NumPy EKF
    with an SVD projection in test_slam_batch)."""
    rng = np.random.default_rng(4)
    st = _make_state(rng)
    window = UpdateWindow(st)
    p_FinG = np.array([0.3, 0.1, 5.0])
    K = len(window.times)
    args = (window.R_GtoI[2], window.p_IinG[2], window.R_ItoC[0], window.p_IinC[0])
    b = rp.bearing_from_global(p_FinG, *args)
    common = (window.R_GtoI, window.p_IinG, window.R_GtoI, window.p_IinG, window.zeros_K3,
              window.zeros_K3, np.arange(K), np.zeros(K, np.int64), np.zeros((K, 2)),
              window.R_ItoC, window.p_IinC, window.calib8, window.model_codes, False, False, False)
    lam5 = rp.lambda_from_global(5, p_FinG, *args, b)
    lam4 = rp.lambda_from_global(4, p_FinG, *args, b)
    r5, H_f5, H_x5, _ = feature_jacobian_kernel(5, lam5, b, 2, 0, *common)
    r4, H_f4, H_x4, _ = feature_jacobian_kernel(4, lam4, b, 2, 0, *common)
    np.testing.assert_allclose(H_f4[:, 2] / b[2], H_f5[:, 0], rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize("do_fej", [True, False])
@pytest.mark.parametrize("rep", ANCHORED)
def test_perform_anchor_change_covariance_and_value(rep, do_fej):
    rng = np.random.default_rng(50 + rep)
    st = _make_state(rng, calib_ext=True)
    st.options.do_fej = do_fej
    st.options.feat_rep_slam = rp.REP_NAMES[rep]
    upd = _updater()
    feat = _feature(st, rng, 11, [-0.3, 0.2, 4.5])
    assert len(upd.delayed_init(st, [feat])) == 1
    lm = st.features_SLAM[11]
    times = sorted(st.clones_IMU)
    # anchor the landmark in the oldest clone first (a change to the oldest), then back
    assert upd.perform_anchor_change(st, lm, times[0], 0)
    old_clone, new_clone = st.clones_IMU[times[0]], st.clones_IMU[times[-1]]
    ext = st.calib_IMUtoCAM[0]

    def p_FinG(landmark, clone):
        return rp.global_from_lambda(rep, np.asarray(landmark.value), clone.Rot(), clone.pos(),
                                     ext.Rot(), ext.pos(),
                                     np.zeros(3) if landmark.bearing_single is None
                                     else np.asarray(landmark.bearing_single))
    p_before = p_FinG(lm, old_clone)
    P_before = st.Cov.copy()
    lam_before = np.array(lm.value)
    bearing_before = None if lm.bearing_single is None else np.array(lm.bearing_single)
    assert upd.perform_anchor_change(st, lm, times[-1], 0)
    assert lm.anchor_clone_timestamp == times[-1]
    np.testing.assert_allclose(p_FinG(lm, new_clone), p_before, atol=1e-9)
    # dense reference: Phi = I except the landmark rows. With FEJ, the Jacobians are taken
    # at the first-estimate anchors, at the estimate's global point (OpenVINS); the delayed
    # init's update moved the clones away from their first estimates, so the two differ.
    if do_fej:
        R_o, p_o, R_n, p_n = (old_clone.Rot_fej(), old_clone.pos_fej(), new_clone.Rot_fej(),
                              new_clone.pos_fej())
        b = np.zeros(3) if bearing_before is None else bearing_before
        lam_lin = rp.lambda_from_global(rep, p_before, R_o, p_o, ext.Rot(), ext.pos(), b)
    else:
        R_o, p_o, R_n, p_n = old_clone.Rot(), old_clone.pos(), new_clone.Rot(), new_clone.pos()
        lam_lin = lam_before
    assert np.abs(old_clone.Rot_fej() - old_clone.Rot()).max() > 1e-6  # the cases differ
    _, _, J_lam, J_ao, J_an, J_eo, J_en = anchor_change_jacobian(
        rep, lam_lin, bearing_before, R_o, p_o, ext.Rot(), ext.pos(), R_n, p_n, ext.Rot(),
        ext.pos())
    n = P_before.shape[0]
    Phi = np.eye(n)
    rows = np.arange(lm.id, lm.id + lm.size)
    Phi[rows, :] = 0.0
    Phi[np.ix_(rows, rows)] = J_lam
    Phi[np.ix_(rows, np.arange(old_clone.id, old_clone.id + 6))] += J_ao
    Phi[np.ix_(rows, np.arange(new_clone.id, new_clone.id + 6))] += J_an
    Phi[np.ix_(rows, np.arange(ext.id, ext.id + 6))] += J_eo + J_en
    np.testing.assert_allclose(st.Cov, Phi @ P_before @ Phi.T, atol=1e-12 * np.abs(P_before).max() * 1e3)
    # change_anchors moves landmarks anchored in the clone that leaves the window
    assert upd.perform_anchor_change(st, lm, times[0], 0)
    st.timestamp = 0.1 * (len(times) + 1)
    StateHelper.augment_clone(st, np.zeros(3))
    upd.change_anchors(st)
    assert lm.anchor_clone_timestamp == st.timestamp


def _dense_anchor_change_phi(st, lm, old_clone, new_clone, ext, lin):
    """Dense ``Phi`` (n x n) of the anchor change old -> new anchor by central finite
    differences of the exact re-expression ``lambda_new = lambda_from_global(p_FinG(lambda,
    anchor_old), anchor_new)`` over the whole error state (left errors on the poses, lambda
    additive); rows outside the landmark are the identity. ``lin = (lam, R_o, p_o, R_n, p_n)``
    is the point where the map is differentiated. The single depth keeps its old bearing and
    takes the new one as the perturbed point's own (``rho_new = 1 / |p_FinCnew|``)."""
    rep = int(lm.rep)
    lam0, R_o0, p_o0, R_n0, p_n0 = (np.array(a, dtype=np.float64) for a in lin)
    R_e0, p_e0 = np.array(ext.Rot()), np.array(ext.pos())
    b_old = np.zeros(3) if lm.bearing_single is None else np.array(lm.bearing_single)
    n = st.Cov.shape[0]

    def g(dx):
        lam = lam0 + dx[lm.id:lm.id + lm.size]
        sl_o, sl_n, sl_e = (slice(v.id, v.id + 6) for v in (old_clone, new_clone, ext))
        R_o, p_o = _left(R_o0, dx[sl_o][:3]), p_o0 + dx[sl_o][3:]
        R_n, p_n = _left(R_n0, dx[sl_n][:3]), p_n0 + dx[sl_n][3:]
        R_e, p_e = (_left(R_e0, dx[sl_e][:3]), p_e0 + dx[sl_e][3:]) if ext.id >= 0 \
            else (R_e0, p_e0)
        p_G = rp.global_from_lambda(rep, lam, R_o, p_o, R_e, p_e, b_old)
        b_new = rp.bearing_from_global(p_G, R_n, p_n, R_e, p_e)
        return rp.lambda_from_global(rep, p_G, R_n, p_n, R_e, p_e, b_new)

    eps = 1e-6
    J = np.array([(g(e) - g(-e)) / (2 * eps) for e in np.eye(n) * eps]).T
    Phi = np.eye(n)
    rows = np.arange(lm.id, lm.id + lm.size)
    Phi[rows, :] = J
    return Phi


def _global_point_jacobian(st, lm, clone, ext, lin, b):
    """``d p_FinG / d x`` (3 x n) of an anchored landmark by central differences at ``lin =
    (lam, R_a, p_a)`` (a single depth: along the fixed bearing ``b``)."""
    rep = int(lm.rep)
    lam0, R_a0, p_a0 = (np.array(a, dtype=np.float64) for a in lin)
    R_e0, p_e0 = np.array(ext.Rot()), np.array(ext.pos())
    n = st.Cov.shape[0]

    def f(dx):
        sl_a, sl_e = slice(clone.id, clone.id + 6), slice(ext.id, ext.id + 6)
        R_e, p_e = (_left(R_e0, dx[sl_e][:3]), p_e0 + dx[sl_e][3:]) if ext.id >= 0 \
            else (R_e0, p_e0)
        return rp.global_from_lambda(rep, lam0 + dx[lm.id:lm.id + lm.size],
                                     _left(R_a0, dx[sl_a][:3]), p_a0 + dx[sl_a][3:], R_e, p_e, b)

    eps = 1e-6
    return np.array([(f(e) - f(-e)) / (2 * eps) for e in np.eye(n) * eps]).T


@pytest.mark.parametrize("anchor_cam", [0, 1])
@pytest.mark.parametrize("calib_ext", [True, False])
@pytest.mark.parametrize("do_fej", [True, False])
@pytest.mark.parametrize("rep", ANCHORED)
def test_anchor_change_covariance_matches_dense_finite_difference_construction(rep, do_fej,
                                                                             calib_ext,
                                                                             anchor_cam):
    """Issue 14 (b): the anchor change neither adds nor removes uncertainty. Reference, built
    without the updater's Jacobians: re-express the landmark in the new anchor exactly,
    differentiate that map by central differences over the whole error state, and propagate
    the full covariance ``Phi P Phi^T``. Without FEJ the map is differentiated at the current
    estimate; with FEJ at the OpenVINS linearization point (both anchors at their first
    estimates, the estimate's global point). Then the global point's covariance and its
    cross-covariance with every other state variable (the information the landmark carries)
    must be the same before and after the change, each linearized at its own point (for the
    single depth, its component along the new bearing). ``anchor_cam`` 1: a stereo state,
    the landmark anchored in the second camera (its extrinsics on both sides of the change)."""
    rng = np.random.default_rng(70 + rep + 10 * do_fej + 20 * calib_ext + 40 * anchor_cam)
    st = _make_state(rng, calib_ext=calib_ext, cams=_stereo_cams() if anchor_cam else None)
    st.options.do_fej = do_fej
    st.options.feat_rep_slam = rp.REP_NAMES[rep]
    upd = _updater()
    feat = _feature(st, rng, 12, [0.35, -0.25, 4.0])
    assert len(upd.delayed_init(st, [feat])) == 1
    lm = st.features_SLAM[12]
    times = sorted(st.clones_IMU)
    assert upd.perform_anchor_change(st, lm, times[0], anchor_cam)
    old_clone, new_clone = st.clones_IMU[times[0]], st.clones_IMU[times[-1]]
    ext = st.calib_IMUtoCAM[anchor_cam]
    assert (ext.id >= 0) == calib_ext
    assert np.abs(old_clone.Rot_fej() - old_clone.Rot()).max() > 1e-6  # FEJ != current
    b = np.zeros(3) if lm.bearing_single is None else np.array(lm.bearing_single)
    p_best = rp.global_from_lambda(rep, np.asarray(lm.value), old_clone.Rot(), old_clone.pos(),
                                   ext.Rot(), ext.pos(), b)
    if do_fej:
        R_o, p_o = old_clone.Rot_fej(), old_clone.pos_fej()
        R_n, p_n = new_clone.Rot_fej(), new_clone.pos_fej()
        lam_lin = rp.lambda_from_global(rep, p_best, R_o, p_o, ext.Rot(), ext.pos(), b)
    else:
        R_o, p_o, R_n, p_n = old_clone.Rot(), old_clone.pos(), new_clone.Rot(), new_clone.pos()
        lam_lin = np.asarray(lm.value)
    Phi = _dense_anchor_change_phi(st, lm, old_clone, new_clone, ext,
                                   (lam_lin, R_o, p_o, R_n, p_n))
    J_before = _global_point_jacobian(st, lm, old_clone, ext, (lam_lin, R_o, p_o), b)
    P_before = st.Cov.copy()
    assert upd.perform_anchor_change(st, lm, times[-1], anchor_cam)
    assert lm.anchor_cam_id == anchor_cam
    P_dense = Phi @ P_before @ Phi.T
    # FD truncation ~eps^2 |d3 g|, rounding ~1e-16 |g| / eps: well below 1e-7 of the entries
    scale = np.abs(P_dense).max()
    np.testing.assert_allclose(st.Cov, P_dense, rtol=0, atol=1e-7 * scale)
    # the landmark's own block (the part that could be inflated) to a relative tolerance
    rows = np.arange(lm.id, lm.id + lm.size)
    np.testing.assert_allclose(st.Cov[np.ix_(rows, rows)], P_dense[np.ix_(rows, rows)],
                               rtol=1e-6, atol=1e-9 * scale)
    # the global point: same covariance and cross-covariances before and after
    # the point the map was differentiated at (the single depth's lam_lin puts it along
    # the old bearing, not exactly at p_best)
    p_lin = rp.global_from_lambda(rep, lam_lin, R_o, p_o, ext.Rot(), ext.pos(), b)
    b_new = rp.bearing_from_global(p_lin, R_n, p_n, ext.Rot(), ext.pos())
    lam_new_lin = rp.lambda_from_global(rep, p_lin, R_n, p_n, ext.Rot(), ext.pos(), b_new)
    J_after = _global_point_jacobian(st, lm, new_clone, ext, (lam_new_lin, R_n, p_n), b_new)
    if rep == rp.ANCHORED_INVERSE_DEPTH_SINGLE:
        # only the depth along the new bearing is kept (the bearing is not a state): the
        # invariant is the global point's component along it
        b_G = R_n.T @ (ext.Rot().T @ b_new)
        J_before, J_after = b_G[None] @ J_before, b_G[None] @ J_after
    C_before, C_after = J_before @ P_before, J_after @ st.Cov
    keep = np.setdiff1d(np.arange(st.Cov.shape[0]), rows)
    np.testing.assert_allclose(C_after[:, keep], C_before[:, keep], rtol=0,
                               atol=1e-6 * np.abs(C_before).max())
    np.testing.assert_allclose(C_after @ J_after.T, C_before @ J_before.T, rtol=1e-5,
                               atol=1e-6 * np.abs(C_before @ J_before.T).max())


@pytest.mark.parametrize("calib_ext", [True, False])
def test_change_anchors_in_one_propagation_equals_the_changes_one_by_one(calib_ext):
    """change_anchors moves every landmark of the leaving clone in one propagation; each
    change touches only its own rows, so the result is that of perform_anchor_change called
    landmark by landmark (rounding apart), values and cross-covariances included."""
    rng = np.random.default_rng(80 + calib_ext)
    st = _make_state(rng, calib_ext=calib_ext)
    st.options.feat_rep_slam = rp.REP_NAMES[rp.ANCHORED_MSCKF_INVERSE_DEPTH]
    upd = _updater()
    feats = [_feature(st, rng, k, p) for k, p in
             enumerate([[-0.3, 0.2, 4.5], [0.4, -0.1, 5.0], [0.1, 0.3, 4.0], [0.5, 0.4, 3.0]])]
    assert len(upd.delayed_init(st, feats)) == 4
    times = sorted(st.clones_IMU)
    for k in range(3):  # three in the oldest clone, one stays in the newest
        assert upd.perform_anchor_change(st, st.features_SLAM[k], times[0], 0)
    st.timestamp = 0.1 * (len(times) + 1)
    StateHelper.augment_clone(st, np.zeros(3))
    ref = copy.deepcopy(st)
    upd.change_anchors(st)
    for k in range(3):
        assert upd.perform_anchor_change(ref, ref.features_SLAM[k], ref.timestamp, 0)
    for k in range(4):
        a, b = st.features_SLAM[k], ref.features_SLAM[k]
        assert a.anchor_clone_timestamp == b.anchor_clone_timestamp
        np.testing.assert_allclose(a.value, b.value, rtol=1e-12)
        np.testing.assert_allclose(a.fej, b.fej, rtol=1e-12)
    assert st.features_SLAM[0].anchor_clone_timestamp == st.timestamp
    np.testing.assert_allclose(st.Cov, ref.Cov, rtol=0, atol=1e-12 * np.abs(ref.Cov).max())


# ------------------------------------------------------------------------------ marginalization
@pytest.mark.parametrize("use_aruco", [False, True])
def test_marginalize_lost_keeps_aruco_range_ids_only_with_aruco(use_aruco):
    """Tracker ids start at 0 / 1: without ArUco a lost landmark with a small id is
    marginalized; with ArUco an id below 4 * max_aruco_features is a tag and kept."""
    rng = np.random.default_rng(60)
    st = _make_state(rng)
    upd = UpdaterSLAM(UpdaterOptions(chi2_multipler=1.0, sigma_pix=1.0),
                      FeatureInitializerOptions(), use_aruco=use_aruco)
    big_id = 4 * st.options.max_aruco_features
    feats = [_feature(st, rng, 1, [-0.3, 0.2, 4.5]), _feature(st, rng, 2, [0.4, -0.1, 5.0]),
             _feature(st, rng, big_id, [0.1, 0.3, 4.0])]
    assert len(upd.delayed_init(st, feats)) == 3
    lost = [st.features_SLAM[1], st.features_SLAM[big_id]]
    for lm in lost:
        lm.should_marg = True
    upd.marginalize_lost(st)
    assert sorted(st.features_SLAM) == ([1, 2] if use_aruco else [2])
    assert lost[1].id == -1 and (lost[0].id == -1) != use_aruco
    assert st.max_covariance_size() == 15 + 6 * st.num_clones() + 3 * len(st.features_SLAM)


# ------------------------------------------------------------------------------ simulated runs
def _landmark_nees(state, true_points):
    """``(NEES, dof)`` of all SLAM landmarks at once: errors ``p_true - p_FinG(lambda, anchor)``
    with the joint covariance ``J P J^T`` (``J`` over the landmark, its anchor clone and
    extrinsics, from ``representation_jacobians``). The single depth only knows the depth along
    its fixed bearing: its error and covariance are taken along the bearing (1 dof)."""
    n = state.Cov.shape[0]
    errs, Js = [], []
    for fid, lm in state.features_SLAM.items():
        rep = rp.rep_code(lm.feat_representation)
        lam = np.asarray(lm.value, dtype=np.float64)
        b = np.zeros(3) if lm.bearing_single is None else np.asarray(lm.bearing_single, float)
        clone = ext = None
        args = (np.eye(3), np.zeros(3), np.eye(3), np.zeros(3))
        if rp.is_anchored(rep):
            clone = state.clones_IMU[lm.anchor_clone_timestamp]
            ext = state.calib_IMUtoCAM[lm.anchor_cam_id]
            args = (clone.Rot(), clone.pos(), ext.Rot(), ext.pos())
        p, J_lam, J_anchor, J_ext = rp.representation_jacobians(rep, lam, *args, b)
        J = np.zeros((3, n))
        J[:, lm.id:lm.id + lm.size] = J_lam
        if clone is not None:
            J[:, clone.id:clone.id + 6] += J_anchor
            if ext.id >= 0:
                J[:, ext.id:ext.id + 6] += J_ext
        e = true_points[fid] - p
        if rep == rp.ANCHORED_INVERSE_DEPTH_SINGLE:
            b_G = args[0].T @ (args[2].T @ b)
            J, e = b_G[None] @ J, np.array([b_G @ e])
        errs.append(e)
        Js.append(J)
    e, J = np.concatenate(errs), np.vstack(Js)
    return float(e @ np.linalg.solve(J @ state.Cov @ J.T, e)), e.size


@pytest.mark.skipif(not (DATA / "trajectories" / "udel_gore.txt").is_file(),
                    reason="workspace data not available")
@pytest.mark.parametrize("rep", rp.REP_NAMES.values())
def test_short_simulation_with_slam_is_accurate(rep, tmp_path, monkeypatch):
    """Every representation: landmarks are initialized, updated and marginalized (counted in
    the updater), and the landmarks in the state at the end are consistent with the truth:
    their joint NEES (one Gaussian vector of 3 dof per landmark, so one run suffices) inside
    the two-sided 99 % chi-square interval (single depth: the upper bound only, see below).
    Measured (seed 1): NEES/dof 1.01-1.05 (single depth 0.46), ~40
    landmarks; 525-568 initialized, 2600-5400 landmark updates, 480-526 marginalized."""
    from scipy.stats import chi2
    from openvins_py.cli.run_simulation import build_simulation, run_estimator_on_simulation
    from openvins_py.update import updater_slam as us
    counts = {"initialized": 0, "updated": 0, "marginalized": 0}
    orig_init, orig_update, orig_marg = (us.UpdaterSLAM.delayed_init, us.UpdaterSLAM.update,
                                         us.UpdaterSLAM.marginalize_lost)

    def delayed_init(self, state, features):
        added = orig_init(self, state, features)
        counts["initialized"] += len(added)
        return added

    def update(self, state, features):
        out = orig_update(self, state, features)
        counts["updated"] += self.last_stats.get("used", 0)
        return out

    def marginalize_lost(self, state):
        before = len(state.features_SLAM)
        out = orig_marg(self, state)
        counts["marginalized"] += before - len(state.features_SLAM)
        return out

    monkeypatch.setattr(us.UpdaterSLAM, "delayed_init", delayed_init)
    monkeypatch.setattr(us.UpdaterSLAM, "update", update)
    monkeypatch.setattr(us.UpdaterSLAM, "marginalize_lost", marginalize_lost)
    cfg = REPO / "configs" / "sim_default" / "estimator_config.yaml"
    est, sim = build_simulation(str(cfg), str(DATA / "trajectories" / "udel_gore.txt"), seed=1,
                                duration=14.0, overrides={"max_slam": 50,
                                                          "feat_rep_slam": rep,
                                                          "dt_slam_delay": 1.0,
                                                          "num_pts": 150})
    s = run_estimator_on_simulation(est, sim, str(tmp_path))
    assert not s.error, s.error
    vio = s.extra["vio"]
    assert all(lm.feat_representation == rep for lm in vio.state.features_SLAM.values())
    assert len(vio.state.features_SLAM) >= 10
    assert counts["initialized"] >= 100 and counts["marginalized"] >= 50, counts
    # each landmark is updated in several later frames on average (measured 5-10 times)
    assert counts["updated"] >= 3 * counts["initialized"], counts
    nees, dof = _landmark_nees(vio.state, sim.feature_map)
    lo, hi = chi2.ppf([0.005, 0.995], dof)
    assert nees < hi, (nees / dof, dof, s.line())
    if rep != "ANCHORED_INVERSE_DEPTH_SINGLE":
        assert lo < nees, (nees / dof, dof, s.line())
    # The single depth's depth is conservative (measured NEES/dof 0.46, below the 99 % lower
    # bound 0.53 for 42 dof): every update projects the bearing out, which discards the
    # information coupling bearing and depth, so rho keeps more variance than it has error.
    assert s.ate_pos < 0.05 and s.ate_ori < 0.5, s.line()


@pytest.mark.skipif(not (DATA / "trajectories" / "udel_gore.txt").is_file(),
                    reason="workspace data not available")
def test_short_stereo_simulation_uses_both_cameras(tmp_path):
    """Stereo: features seen by both cameras enter MSCKF and SLAM with all observations; the
    landmarks are anchored in either camera."""
    from openvins_py.cli.run_simulation import build_simulation, run_estimator_on_simulation
    from openvins_py.update import updater_slam as us
    cfg = REPO / "configs" / "sim_stereo" / "estimator_config.yaml"
    est, sim = build_simulation(str(cfg), str(DATA / "trajectories" / "udel_gore.txt"), seed=1,
                                duration=14.0, overrides={
                                    "max_slam": 50, "dt_slam_delay": 1.0, "num_pts": 150,
                                    "feat_rep_slam": "ANCHORED_MSCKF_INVERSE_DEPTH",
                                    "feat_rep_msckf": "ANCHORED_3D"})
    seen = {"cams_per_update": 0}
    orig = us.UpdaterSLAM.landmark_observations

    def spy(self, window, features):
        obs = orig(self, window, features)
        offsets, obs_cam = obs[0], obs[2]
        for a, b in zip(offsets[:-1].tolist(), offsets[1:].tolist()):
            seen["cams_per_update"] = max(seen["cams_per_update"],
                                          len(set(obs_cam[a:b].tolist())))
        return obs
    us.UpdaterSLAM.landmark_observations = spy
    try:
        s = run_estimator_on_simulation(est, sim, str(tmp_path))
    finally:
        us.UpdaterSLAM.landmark_observations = orig
    assert not s.error, s.error
    lms = s.extra["vio"].state.features_SLAM.values()
    assert len(lms) >= 10
    assert seen["cams_per_update"] == 2
    assert {lm.anchor_cam_id for lm in lms} <= {0, 1}
    assert s.ate_pos < 0.05 and s.ate_ori < 0.5, s.line()
