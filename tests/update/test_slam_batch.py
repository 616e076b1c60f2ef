"""The SLAM landmark update (``kernels.slam_landmarks_stack`` + compression + EKF) against a
dense NumPy EKF (finite-difference Jacobians, SVD projection, textbook update:
``tests/_dense_reference.py``), for every representation at once."""
import copy

import numpy as np
import pytest

from openvins_py.feat.feature import Feature
from openvins_py.update import representations as rp
from test_updater_slam import _feature, _make_state, _stereo_cams, _updater

import _dense_reference as dense

POINTS = [[0.4, -0.2, 4.0], [-0.5, 0.3, 3.0], [0.1, 0.5, 5.0], [0.7, 0.1, 3.5],
          [-0.3, -0.4, 4.5], [0.0, 0.2, 2.5]]


def _slam_state(rng, calib_ext):
    """State with one landmark per representation (ids 10..15)."""
    st = _make_state(rng, calib_ext=calib_ext)
    upd = _updater()
    for rep, p in zip(range(6), POINTS):
        st.options.feat_rep_slam = rp.REP_NAMES[rep]
        assert len(upd.delayed_init(st, [_feature(st, rng, 10 + rep, p)])) == 1
    return st, upd


def _dense_reference_update(st, upd, feats):
    """The SLAM update built densely in NumPy (``_dense_reference``): per landmark the full
    finite-difference ``H`` at the updater's linearization point (FEJ for clones and global
    landmarks), the single depth's bearing projected out by an SVD, a scipy chi2 gate; one
    textbook EKF update of the accepted rows. Returns ``(status, dx, P)``."""
    lin = dense.linearization_point(st)
    status, Hs, rs = {}, [], []
    for f in feats:
        lm = st.features_SLAM[f.featid]
        meas = dense.window_measurements(st, f)
        need = 2 if lm.feat_representation == "ANCHORED_INVERSE_DEPTH_SINGLE" else 1
        if len(meas) < need:
            status[f.featid] = "skipped"
            continue
        r, H = dense.slam_landmark_system(st, f, lm, lin)
        if not dense.gate(st, r, H, upd.options.sigma_pix_sq, upd.options.chi2_multipler):
            status[f.featid] = "rejected"
            continue
        status[f.featid] = "used"
        Hs.append(H)
        rs.append(r)
    dx, P = dense.ekf_update(st.Cov, np.vstack(Hs), np.concatenate(rs), upd.options.sigma_pix_sq)
    return status, dx, P


@pytest.mark.parametrize("calib_ext,do_fej", [(False, True), (True, True), (True, False)])
def test_slam_update_matches_dense_numpy_ekf(calib_ext, do_fej):
    """One landmark per representation; new measurements: good ones, one outlier track (chi2),
    one outside the window (no measurement left)."""
    rng = np.random.default_rng(7 + calib_ext + 2 * do_fej)
    st, upd = _slam_state(rng, calib_ext)
    st.options.do_fej = do_fej
    feats = {fid: _feature(st, rng, fid, p, sigma_px=0.3) for fid, p in
             zip(range(10, 16), POINTS)}
    feats[13] = _feature(st, rng, 13, POINTS[3], sigma_px=40.0)
    times = np.array(sorted(st.clones_IMU))
    away = Feature(15)
    away.set_measurements(0, times + 0.05, np.full((len(times), 2), 300.0),
                          np.zeros((len(times), 2)))
    feats[15] = away
    for f in feats.values():
        f.clean_old_measurements(list(st.clones_IMU))
    if do_fej:  # the earlier initializations moved the estimates off the first estimates
        assert max(np.abs(c.pos() - c.pos_fej()).max() for c in st.clones_IMU.values()) > 1e-5
    st_ref = copy.deepcopy(st)
    status, dx_ref, P_ref = _dense_reference_update(st_ref, upd, [feats[i] for i in range(10, 15)])
    assert status == {10: "used", 11: "used", 12: "used", 13: "rejected", 14: "used"}
    upd.update(st, [feats[i] for i in range(10, 16)])
    assert upd.last_stats["used"] == 4 and upd.last_stats["chi2_rejected"] == 1
    assert [st.features_SLAM[i].update_fail_count for i in range(10, 16)] == [0, 0, 0, 1, 0, 0]
    # Finite-difference H (relative error ~1e-10) against QR + Cholesky: 1e-7 of the prior's
    # scale leaves a wide margin on any CPU and is far below what the update changes.
    scale = np.abs(st_ref.Cov).max()
    assert np.abs(P_ref - st_ref.Cov).max() > 1e4 * 1e-7 * scale
    np.testing.assert_allclose(st.Cov, P_ref, rtol=0, atol=1e-7 * scale)
    # quaternion update vs exp map: O(|dtheta|^2) relative (see test_msckf_batch)
    dx = dense.applied_correction(st_ref, st)
    np.testing.assert_allclose(dx, dx_ref, rtol=0, atol=1e-5 * np.abs(dx_ref).max())


def test_slam_update_counts_failures_and_spends_measurements():
    rng = np.random.default_rng(3)
    st, upd = _slam_state(rng, calib_ext=False)
    feats = [_feature(st, rng, fid, p, sigma_px=0.3) for fid, p in zip(range(10, 16), POINTS)]
    feats[2] = _feature(st, rng, 12, POINTS[2], sigma_px=40.0)
    upd.update(st, feats)
    assert upd.last_stats["used"] == 5 and upd.last_stats["chi2_rejected"] == 1
    assert [st.features_SLAM[fid].update_fail_count for fid in range(10, 16)] == [0, 0, 1, 0, 0, 0]
    assert all(f.to_delete for f in feats)
    # (what the update does to the covariance: test_slam_update_matches_dense_numpy_ekf)


# ------------------------------------------------------------------ stereo with calibration
def _stereo_state(rng):
    """Two cameras, extrinsics and intrinsics calibrated; covariance random SPD."""
    return _make_state(rng, calib_ext=True, calib_intr=True, cams=_stereo_cams())


def _stereo_feature(st, rng, featid, p_FinG, cams_of_clone, sigma_px=0.5):
    """Measurements of ``p_FinG`` (+ noise) in camera ``c`` of clone ``k`` for every ``c`` in
    ``cams_of_clone[k]``, predicted by the dense reference's OpenCV projection."""
    point = dense.Point(st)
    times = np.array(sorted(st.clones_IMU))
    f = Feature(featid)
    for c in (0, 1):
        ts = [t for t, cs in zip(times, cams_of_clone) if c in cs]
        if not ts:
            continue
        uv = np.array([point.pixel(np.asarray(p_FinG, float), t, c) for t in ts])
        uv += rng.normal(0, sigma_px, uv.shape)
        f.set_measurements(c, np.array(ts), uv, st.cam_intrinsics_cameras[c].undistort(uv))
    return f


# clone k seen by: both cameras, or mostly cam1 (anchor cam1: the camera with most measurements)
BOTH = [(0, 1)] * 5
MOSTLY_CAM1 = [(1,), (0, 1), (1,), (1,), (0, 1)]


@pytest.mark.parametrize("do_fej", [True, False])
def test_stereo_slam_update_with_calibration_matches_dense_numpy_ekf(do_fej):
    """Stereo, extrinsics and intrinsics of both cameras calibrated, landmarks anchored in cam0
    and in cam1 and seen by both: the update equals the dense finite-difference EKF (the
    second camera's extrinsic and intrinsic columns, and the anchor-camera extrinsics of a
    cam1 anchor, are all in the dense H)."""
    rng = np.random.default_rng(21 + do_fej)
    st = _stereo_state(rng)
    upd = _updater()
    cams = {}
    for i, (rep, p) in enumerate(zip(range(6), POINTS)):
        st.options.feat_rep_slam = rp.REP_NAMES[rep]
        cams[10 + i] = MOSTLY_CAM1 if i % 2 else BOTH
        f = _stereo_feature(st, rng, 10 + i, p, cams[10 + i])
        assert len(upd.delayed_init(st, [f])) == 1
    anchors = {fid: lm.anchor_cam_id for fid, lm in st.features_SLAM.items()
               if rp.rep_code(lm.feat_representation) >= 2}
    assert set(anchors.values()) == {0, 1}, anchors
    st.options.do_fej = do_fej
    feats = [_stereo_feature(st, rng, fid, p, cams[fid], sigma_px=0.3)
             for fid, p in zip(range(10, 16), POINTS)]
    for f in feats:
        f.clean_old_measurements(list(st.clones_IMU))
    st_ref = copy.deepcopy(st)
    status, dx_ref, P_ref = _dense_reference_update(st_ref, upd, feats)
    assert set(status.values()) == {"used"}
    upd.update(st, feats)
    assert upd.last_stats["used"] == 6
    # tolerances as in test_slam_update_matches_dense_numpy_ekf (the same conditioning)
    scale = np.abs(st_ref.Cov).max()
    assert np.abs(P_ref - st_ref.Cov).max() > 1e4 * 1e-7 * scale
    np.testing.assert_allclose(st.Cov, P_ref, rtol=0, atol=1e-7 * scale)
    dx = dense.applied_correction(st_ref, st)
    np.testing.assert_allclose(dx, dx_ref, rtol=0, atol=1e-5 * np.abs(dx_ref).max())
