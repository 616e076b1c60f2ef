"""The yaw gauge of the initialization metrics works for any body attitude."""
import numpy as np

from openvins_py.init.metrics import gauge_yaw, ori_vel_error, rot_z
from openvins_py.utils.quat_ops import exp_so3, rot_2_quat


def test_gauge_yaw_recovers_a_global_yaw_for_an_x_up_body():
    rng = np.random.default_rng(4)
    # IMU x axis pointing up (as the shipped handheld trajectory): the heading of x is undefined.
    R_ItoG_est = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]]).T
    R_ItoG_est = R_ItoG_est @ exp_so3(np.array([0.01, 0.0, 0.0]))
    for psi in rng.uniform(-3.0, 3.0, size=20):
        R_ItoG_true = rot_z(psi) @ R_ItoG_est
        assert abs(np.angle(np.exp(1j * (gauge_yaw(R_ItoG_true.T, R_ItoG_est.T) - psi)))) < 1e-12


def test_ori_vel_error_is_zero_when_the_truth_differs_by_the_gauge_only():
    R_ItoG = exp_so3(np.array([1.4, 0.2, -0.3]))  # tilted far from z-up
    v = np.array([0.5, -0.2, 0.1])
    Rz = rot_z(0.7)

    def state(R_ItoG_, v_):
        x = np.zeros(16)
        x[0:4] = rot_2_quat(np.ascontiguousarray(R_ItoG_.T))
        x[7:10] = v_
        return x
    est, truth = state(R_ItoG, v), state(Rz @ R_ItoG, Rz @ v)
    np.testing.assert_allclose(ori_vel_error(est, truth, est, truth), np.zeros(6), atol=1e-12)
