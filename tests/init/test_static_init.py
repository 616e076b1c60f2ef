"""Static initializer on an analytic stationary-then-moving trajectory and on real EuRoC IMU."""
from pathlib import Path

import numpy as np
import pytest

from openvins_py.datasets.euroc import EurocDataset
from openvins_py.init.options import InitializerOptions
from openvins_py.init.static_init import StaticInitializer
from openvins_py.init.synthetic import AnalyticTrajectory, make_scenario
from openvins_py.utils.quat_ops import quat_2_rot
from openvins_py.utils.sensor_calib import ImuNoises

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
EUROC = DATA / "euroc_micro" / "mav0"


def _tilt_deg(R_est, R_true):
    c = np.clip(R_est[:, 2] @ R_true[:, 2], -1.0, 1.0)
    return np.degrees(np.arccos(c))


def _still_then_moving(seed=0, t_still=3.0):
    traj = AnalyticTrajectory(t_still=t_still, t_blend=0.3)
    bg = np.array([0.004, -0.003, 0.002])
    # along gravity at rest: the part of the bias a static init can observe
    ba = 0.05 * traj.pose(0.0)[0][:, 2]
    sc = make_scenario(t_end=t_still + 1.5, imu_rate=200.0, cam_rate=10.0, n_landmarks=5,
                       seed=seed, bias_g=bg, bias_a=ba, imu_noises=ImuNoises(),
                       trajectory=traj)
    return sc, traj


def test_static_init_waits_for_the_jerk_then_aligns_gravity():
    t_still = 3.0
    sc, traj = _still_then_moving(t_still=t_still)
    opt = InitializerOptions(init_window_time=2.0, init_imu_thresh=1.0)
    init = StaticInitializer(opt)
    assert init.initialize(sc.imu[:100]) is None and "waiting for IMU" in init.reason
    res = None
    for k in range(420, sc.imu.shape[0], 2):
        res = init.initialize(sc.imu[:k])
        if res is not None:
            break
        if sc.imu[k - 1, 0] < t_still:
            assert "no IMU excitation" in init.reason
    assert res is not None, init.reason
    t_detect = sc.imu[k - 1, 0]
    assert t_still < t_detect < t_still + 0.5
    assert res.timestamp <= t_still + 1e-9  # the state is from the still window
    R_true = sc.truth(res.timestamp)[0]
    R_est = quat_2_rot(res.imu_state[:4])
    assert _tilt_deg(R_est, R_true) < 0.05
    np.testing.assert_allclose(res.imu_state[4:10], 0.0)
    # 1 s mean of a gyro with 1.7e-4 rad/s/sqrt(Hz) white noise: 3.5 sigma
    win = (sc.imu[:, 0] > res.timestamp - 1.0) & (sc.imu[:, 0] <= res.timestamp)
    np.testing.assert_allclose(res.imu_state[10:13], sc.bias_g_t[win].mean(0), atol=6e-4)
    # bias along gravity is recovered (the 1 s mean of 2e-3 m/s^2/sqrt(Hz) noise: 2.5 sigma)
    ba_true_along = sc.bias_a_t[win].mean(0) @ R_true[:, 2]
    assert res.imu_state[13:16] @ R_est[:, 2] == pytest.approx(ba_true_along, abs=5e-3)
    # yaw zero: the IMU x axis projects onto the global x axis
    x_in_G = R_est.T @ np.array([1.0, 0.0, 0.0])
    assert abs(x_in_G[1]) < 1e-9 and x_in_G[0] > 0
    P = res.covariance
    assert P.shape == (15, 15) and np.all(np.linalg.eigvalsh(P) > 0)


def test_static_init_without_jerk_and_the_reasons():
    sc, _ = _still_then_moving(t_still=3.0)
    opt = InitializerOptions(init_window_time=2.0, init_imu_thresh=1.0, init_max_disparity=1.5)
    init = StaticInitializer(opt)
    still = sc.imu[sc.imu[:, 0] <= 2.9]
    res = init.initialize(still, wait_for_jerk=False)
    assert res is not None and res.timestamp == pytest.approx(still[-1, 0])
    assert init.initialize(still, disparity=4.0, wait_for_jerk=False) is None
    assert "disparity" in init.reason
    moving = sc.imu[sc.imu[:, 0] <= 4.4]
    assert init.initialize(moving, wait_for_jerk=False) is None
    assert "too much IMU excitation" in init.reason
    # started while moving: the older half window is excited too
    assert init.initialize(sc.imu[sc.imu[:, 0] >= 3.5], wait_for_jerk=True) is None
    with pytest.raises(ValueError, match=r"\(N, 7\)"):
        init.initialize(np.zeros((10, 6)))


def _load_euroc():
    """The first 15 s of IMU and the ground truth of the snippet (package reader, cam0 only)."""
    d = EurocDataset(EUROC, cameras=[0])
    return d.imu[:3000], d.groundtruth


@pytest.mark.skipif(not EUROC.exists(), reason="workspace EuRoC snippet not available")
def test_static_init_on_real_euroc_imu():
    """EuRoC V1_01 at rest, then the take-off: the initializer fires at the take-off; biases
    and roll/pitch against the ground-truth file.

    The horizontal accelerometer bias is not separable from roll/pitch at rest, so the tilt
    error may exceed the part that bias explains (atan(|b_a,horizontal| / g)) by 0.25 deg at
    most; the gyro bias and the bias component along gravity must match the ground truth."""
    imu, gt = _load_euroc()
    opt = InitializerOptions(init_window_time=2.0, init_imu_thresh=1.5)
    init = StaticInitializer(opt)
    res = None
    for k in range(400, imu.shape[0]):
        res = init.initialize(imu[:k], wait_for_jerk=True)
        if res is not None:
            break
    assert res is not None, init.reason
    # it fires at the take-off: the jerk precedes the motion the ground truth shows (V1_01:
    # speed above 0.05 m/s 5.20 s after the first IMU reading; fired at 5.015 s here), and the
    # returned state is from the still older half window
    fired = imu[k - 1, 0]
    onset = gt.t[int(np.argmax(np.linalg.norm(gt.v, axis=1) > 0.05))]
    assert onset - 0.5 < fired < onset + 0.2, (fired - imu[0, 0], onset - imu[0, 0])
    assert res.timestamp <= onset - 0.5 * opt.init_window_time + 1e-9
    i = int(np.argmin(np.abs(gt.t - res.timestamp)))
    R_true = quat_2_rot(gt.q_xyzw[i])  # Hamilton body->world == JPL q_GtoI
    R_est = quat_2_rot(res.imu_state[:4])
    bw_gt, ba_gt = gt.bg[i], gt.ba[i]
    g_dir = R_true[:, 2]
    ba_h = ba_gt - g_dir * (ba_gt @ g_dir)
    tilt = _tilt_deg(R_est, R_true)
    assert tilt < np.degrees(np.arctan(np.linalg.norm(ba_h) / 9.81)) + 0.25
    assert tilt < 1.0
    np.testing.assert_allclose(res.imu_state[10:13], bw_gt, atol=2e-3)
    # the platform vibrates at rest (accel std ~0.6 m/s^2): 1 s means agree to ~0.02 m/s^2
    assert res.imu_state[13:16] @ R_est[:, 2] == pytest.approx(ba_gt @ g_dir, abs=0.02)
