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
