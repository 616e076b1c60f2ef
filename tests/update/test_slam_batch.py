"""SLAM landmark update kernel (``kernels.slam_landmarks_stack``) against the per-landmark
path (``UpdaterSLAM.landmark_system`` + a dense chi2 on the full covariance)."""
import numpy as np
import pytest

from openvins_py.feat.feature import Feature
from openvins_py.update import kernels as uk
from openvins_py.update import representations as rp
from openvins_py.update.chi2 import chi2_threshold
from openvins_py.update.updater_helper import UpdateWindow
from test_updater_slam import _feature, _make_state, _updater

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


def _reference(upd, st, window, cand):
    """Dense per-landmark reference: ``(H, res, R_diag, status)``."""
    nw = window.num_cols
    idx_w = np.concatenate([np.arange(v.id, v.id + v.size) for v in window.H_order])
    status, blocks = [], []
    for f, lm in cand:
        sysm = upd.landmark_system(window, lm, f)
        if sysm is None or sysm[0].size == 0:
            status.append(uk.FEATURE_SKIPPED)
            continue
        r, H_xf = sysm
        idx = np.r_[idx_w, np.arange(lm.id, lm.id + lm.size)]
        P = st.Cov[np.ix_(idx, idx)]
        S = H_xf @ P @ H_xf.T + upd.options.sigma_pix_sq * np.eye(r.size)
        chi2 = float(r @ np.linalg.solve(S, r))
        if not chi2 < upd.options.chi2_multipler * chi2_threshold(int(r.size)):
            status.append(uk.FEATURE_CHI2_REJECTED)
            continue
        status.append(uk.FEATURE_USED)
        blocks.append((lm, r, H_xf))
    m = sum(b[1].size for b in blocks)
    H = np.zeros((m, nw + sum(b[0].size for b in blocks)))
    res = np.zeros(m)
    row, col = 0, nw
    for lm, r, H_xf in blocks:
        H[row:row + r.size, :nw] = H_xf[:, :nw]
        H[row:row + r.size, col:col + lm.size] = H_xf[:, nw:]
        res[row:row + r.size] = r
        row += r.size
        col += lm.size
    return H, res, np.full(m, upd.options.sigma_pix_sq), np.array(status)


@pytest.mark.parametrize("calib_ext,do_fej", [(False, True), (True, True), (True, False)])
def test_slam_stack_matches_per_landmark_path(calib_ext, do_fej):
    rng = np.random.default_rng(7 + calib_ext + 2 * do_fej)
    st, upd = _slam_state(rng, calib_ext)
    st.options.do_fej = do_fej
    # new measurements: good ones, one outlier track (chi2), one outside the window (skipped)
    feats = {fid: _feature(st, rng, fid, p, sigma_px=0.3) for fid, p in
             zip(range(10, 16), POINTS)}
    feats[13] = _feature(st, rng, 13, POINTS[3], sigma_px=40.0)
    window = UpdateWindow(st)
    away = Feature(15)
    away.set_measurements(0, window.times + 0.05, np.full((len(window.times), 2), 300.0),
                          np.zeros((len(window.times), 2)))
    feats[15] = away
    for f in feats.values():
        f.clean_old_measurements(list(st.clones_IMU))
    cand = [(feats[fid], st.features_SLAM[fid]) for fid in range(10, 16)]
    got = upd._stack_landmarks(st, window, cand)
    want = _reference(upd, st, window, cand)
    np.testing.assert_array_equal(got[3], want[3])
    assert list(want[3]).count(uk.FEATURE_USED) == 4
    assert want[3][3] == uk.FEATURE_CHI2_REJECTED and want[3][5] == uk.FEATURE_SKIPPED
    for g, w in zip(got[:3], want[:3]):
        assert g.shape == w.shape
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12 * np.abs(w).max())


def test_slam_update_counts_failures_and_spends_measurements():
    rng = np.random.default_rng(3)
    st, upd = _slam_state(rng, calib_ext=False)
    feats = [_feature(st, rng, fid, p, sigma_px=0.3) for fid, p in zip(range(10, 16), POINTS)]
    feats[2] = _feature(st, rng, 12, POINTS[2], sigma_px=40.0)
    before = st.Cov.copy()
    upd.update(st, feats)
    assert upd.last_stats["used"] == 5 and upd.last_stats["chi2_rejected"] == 1
    assert [st.features_SLAM[fid].update_fail_count for fid in range(10, 16)] == [0, 0, 1, 0, 0, 0]
    assert all(f.to_delete for f in feats)
    assert np.trace(st.Cov) < np.trace(before)
