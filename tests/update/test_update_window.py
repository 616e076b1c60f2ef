"""UpdateWindow.refresh after an EKF update: the stacked arrays are the state's new values."""
import numpy as np
import pytest

from openvins_py.state import StateHelper
from openvins_py.update.updater_helper import UpdateWindow
from test_updater_slam import _make_state


@pytest.mark.parametrize("do_fej,current", [(True, False), (True, True), (False, False)])
def test_refresh_reads_the_updated_estimates(do_fej, current):
    rng = np.random.default_rng(4)
    st = _make_state(rng, calib_ext=True)
    st.options.do_fej = do_fej
    window = UpdateWindow(st, current_jacobians=current)
    fej_before = (window.R_GtoI_lin.copy(), window.p_IinG_lin.copy())
    H = rng.normal(size=(6, window.num_cols))
    StateHelper.EKFUpdate(st, window.H_order, H, rng.normal(size=6), 1e-4 * np.eye(6))
    window.refresh()
    clones = list(st.clones_IMU.values())
    np.testing.assert_array_equal(window.R_GtoI, np.stack([c.Rot() for c in clones]))
    np.testing.assert_array_equal(window.p_IinG, np.stack([c.pos() for c in clones]))
    ext = st.calib_IMUtoCAM[0]
    np.testing.assert_array_equal(window.R_ItoC[0], ext.Rot())
    np.testing.assert_array_equal(window.p_IinC[0], ext.pos())
    np.testing.assert_array_equal(window.calib8[0], st.cam_intrinsics[0].value)
    # Linearization points: the first estimates (unchanged by the update) with FEJ, else the
    # new current estimates.
    if do_fej and not current:
        np.testing.assert_array_equal(window.R_GtoI_lin, fej_before[0])
        np.testing.assert_array_equal(window.p_IinG_lin, fej_before[1])
    else:
        assert window.R_GtoI_lin is window.R_GtoI and window.p_IinG_lin is window.p_IinG
        assert not np.array_equal(window.p_IinG, fej_before[1])


def test_stacked_clones_are_the_camera_poses_of_every_clone():
    """``stacked_clones`` (batched products) against the per-clone composition
    ``R_GtoC = R_ItoC R_GtoI``, ``p_CinG = p_IinG - R_GtoC^T p_IinC`` fed to the
    ``StackedClones`` constructor, two cameras, clones inserted out of time order."""
    from scipy.spatial.transform import Rotation

    from openvins_py.feat.feature_initializer import StackedClones
    from openvins_py.state import State
    from openvins_py.state.options import StateOptions
    from openvins_py.utils.sensor_calib import CameraCalib
    rng = np.random.default_rng(8)
    cams = [CameraCalib(cam_id=c, q_ItoC=Rotation.random(random_state=c).as_quat(),
                        p_IinC=rng.normal(0, 0.1, 3)) for c in (0, 1)]
    st = State(StateOptions(max_clone_size=6, num_cameras=2), cams, 0.0)
    for t in (0.3, 0.1, 0.5, 0.2, 0.4):
        x = np.concatenate([Rotation.random(random_state=int(10 * t)).as_quat(),
                            rng.normal(0, 2, 3), np.zeros(9)])
        st.imu.set_value(x)
        st.imu.set_fej(x)
        st.timestamp = t
        StateHelper.augment_clone(st, np.zeros(3))
    sc = UpdateWindow(st).stacked_clones()
    ref = {}
    for c in (0, 1):
        ext = st.calib_IMUtoCAM[c]
        ref[c] = {}
        for t, clone in st.clones_IMU.items():
            R_GtoC = ext.Rot() @ clone.Rot()
            ref[c][t] = (R_GtoC, clone.pos() - R_GtoC.T @ ext.pos())
    want = StackedClones(ref)
    assert sc.offsets == want.offsets
    for c in (0, 1):
        np.testing.assert_array_equal(sc.times[c], want.times[c])
    eps = np.finfo(float).eps
    np.testing.assert_allclose(sc.R_GtoC, want.R_GtoC, rtol=0, atol=16 * eps)
    np.testing.assert_allclose(sc.p_CinG, want.p_CinG, rtol=0,
                               atol=16 * eps * (1 + np.abs(want.p_CinG).max()))
