"""An ArUco corner kept out of view whose re-anchoring fails becomes a GLOBAL_3D point:
same point, covariance transformed by the representation's Jacobian (finite differences)."""
import numpy as np
import pytest

from openvins_py.update import representations as rp
from openvins_py.update.updater_slam import UpdaterSLAM

from test_updater_slam import _feature, _make_state, _updater  # noqa: E402  (same folder)


@pytest.mark.parametrize("rep", [rp.ANCHORED_3D, rp.ANCHORED_FULL_INVERSE_DEPTH,
                                 rp.ANCHORED_MSCKF_INVERSE_DEPTH])
def test_convert_to_global_keeps_the_point_and_transforms_the_covariance(rep):
    rng = np.random.default_rng(70 + rep)
    st = _make_state(rng, calib_ext=True)
    st.options.feat_rep_slam = rp.REP_NAMES[rep]
    upd = _updater()
    assert len(upd.delayed_init(st, [_feature(st, rng, 11, [-0.3, 0.2, 4.5])])) == 1
    lm = st.features_SLAM[11]
    clone = st.clones_IMU[lm.anchor_clone_timestamp]
    ext = st.calib_IMUtoCAM[lm.anchor_cam_id]
    lam = np.array(lm.value)

    def point(x):
        return rp.global_from_lambda(rep, np.asarray(x, float), clone.Rot(), clone.pos(), ext.Rot(),
                                     ext.pos(), np.zeros(3))
    p_before = point(lam)
    # central differences of the point w.r.t. the parameters (well conditioned: O(1) values)
    h = 1e-6
    F = np.column_stack([(point(lam + h * e) - point(lam - h * e)) / (2 * h) for e in np.eye(3)])
    _, F_an, A, E = rp.representation_jacobians(rep, lam, clone.Rot(), clone.pos(), ext.Rot(),
                                                ext.pos(), np.zeros(3))
    np.testing.assert_allclose(F_an, F, rtol=1e-6, atol=1e-7)
    P = st.Cov.copy()
    n = P.shape[0]
    Phi = np.eye(n)
    rows = np.arange(lm.id, lm.id + 3)
    Phi[rows, :] = 0.0
    Phi[np.ix_(rows, rows)] = F
    Phi[np.ix_(rows, np.arange(clone.id, clone.id + 6))] = A
    Phi[np.ix_(rows, np.arange(ext.id, ext.id + 6))] = E
    assert UpdaterSLAM.convert_to_global(st, lm)
    assert lm.feat_representation == "GLOBAL_3D"
    np.testing.assert_allclose(lm.value, p_before, atol=1e-12)
    # F from differences carries ~1e-7 relative error: the covariance to ~1e-6 of its scale
    np.testing.assert_allclose(st.Cov, Phi @ P @ Phi.T, atol=1e-6 * np.abs(P).max())
    # a global landmark is not converted again
    assert not UpdaterSLAM.convert_to_global(st, lm)
