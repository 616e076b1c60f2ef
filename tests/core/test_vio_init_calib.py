"""Hand-over of the dynamic initializer's refined calibration (``init_dyn_mle_opt_calib``) to
the filter: values always, covariance where the filter estimates the calibration."""
from pathlib import Path

import numpy as np
import pytest

from openvins_py.core.config import load_config
from openvins_py.core.vio_manager import VioManager
from openvins_py.init.result import InitResult
from openvins_py.utils.quat_ops import exp_so3, quat_2_rot, rot_2_quat

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "sim_default" / "estimator_config.yaml"
CALIB_ON = {"calib_cam_extrinsics": True, "calib_cam_intrinsics": True,
            "calib_cam_timeoffset": True, "init_dyn_mle_opt_calib": True}


def _result(vio, rng, dt_new=0.004):
    """A dynamic-init-like result for cam0: IMU at t = 10 + dt_new (IMU clock), two clones,
    refined calibration, and a random positive definite joint covariance in the result's
    block order."""
    st = vio.state
    cam = st.cameras[0]
    R_ItoC = exp_so3(np.array([0.003, -0.002, 0.001])) @ quat_2_rot(np.asarray(cam.q_ItoC, float))
    cal = {"cameras": {0: {"q_ItoC": rot_2_quat(R_ItoC),
                           "p_IinC": np.asarray(cam.p_IinC, float) + 0.01,
                           "calib8": cam.calib8 + np.r_[0.5, -0.5, 0.3, 0.2, 1e-3, -1e-3, 0, 0]}},
           "timeoffset": dt_new}
    t = 10.0 + dt_new
    q = rot_2_quat(exp_so3(np.array([0.1, 0.2, 0.3])))
    imu_state = np.r_[q, 1.0, 2.0, 3.0, 0.5, 0.0, 0.0, np.zeros(6)]
    order = [("imu", t), ("clone", t - 0.5), ("clone", t), ("extrinsics", 0), ("intrinsics", 0),
             ("timeoffset", 0)]
    n = 15 + 12 + 6 + 8 + 1
    A = rng.normal(size=(n, n)) * 1e-2
    P = A @ A.T + 1e-4 * np.eye(n)
    clones = {t - 0.5: (q, imu_state[4:7] - 0.25), t: (q, imu_state[4:7])}
    return InitResult(timestamp=t, imu_state=imu_state, covariance=P[0:15, 0:15].copy(),
                      clones=clones, clone_covariance=P, clone_covariance_order=order,
                      clone_states={}, method="dynamic", calibration=cal)


@pytest.mark.parametrize("init_with_clones", [False, True])
def test_refined_calibration_and_its_covariance_are_handed_over(init_with_clones):
    vio = VioManager(load_config(CONFIG, CALIB_ON))
    vio.init_with_clones = init_with_clones
    st = vio.state
    res = _result(vio, np.random.default_rng(0))
    vio.initialize_from_result(res)
    cal = res.calibration["cameras"][0]
    ext, intr, dt = st.calib_IMUtoCAM[0], st.cam_intrinsics[0], st.calib_dt_CAMtoIMU
    np.testing.assert_allclose(ext.value, np.r_[cal["q_ItoC"], cal["p_IinC"]], atol=1e-15)
    np.testing.assert_array_equal(intr.value, cal["calib8"])
    np.testing.assert_array_equal(intr.fej, cal["calib8"])
    np.testing.assert_array_equal(st.cam_intrinsics_cameras[0].calib, cal["calib8"])
    assert dt.value[0] == res.calibration["timeoffset"]
    # the state time is the image time on the camera clock with the refined offset
    assert st.timestamp == pytest.approx(10.0, abs=1e-12)
    assert vio.propagator.last_prop_time_offset == res.calibration["timeoffset"]
    sl = res.covariance_slices()
    P = res.clone_covariance
    blocks = [(st.imu.id, 15, sl[("imu", res.timestamp)]), (ext.id, 6, sl[("extrinsics", 0)]),
              (intr.id, 8, sl[("intrinsics", 0)]), (dt.id, 1, sl[("timeoffset", 0)])]
    if init_with_clones:
        for k, t in enumerate(sorted(res.clones)):
            blocks.append((st.clones_IMU[t - res.calibration["timeoffset"]].id, 6, sl[("clone", t)]))
    for ia, na, sa in blocks:
        for ib, nb, sb in blocks:
            got = st.Cov[ia:ia + na, ib:ib + nb]
            want = P[sa, sb]
            if init_with_clones and sa.start >= 15 and sa == sb and sa.stop <= 27:
                continue   # the clone orientation blocks are inflated (tested in test_vio_init)
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-18,
                                       err_msg=f"block {ia}x{ib}")
    assert np.all(np.linalg.eigvalsh(st.Cov) > 0)


def test_without_calibration_states_the_refined_values_are_fixed():
    vio = VioManager(load_config(CONFIG, {"init_dyn_mle_opt_calib": True}))
    st = vio.state
    assert st.calib_IMUtoCAM[0].id < 0 and st.cam_intrinsics[0].id < 0
    n = st.Cov.shape[0]
    res = _result(vio, np.random.default_rng(1))
    vio.initialize_from_result(res)
    assert st.Cov.shape[0] == n
    np.testing.assert_array_equal(st.cam_intrinsics[0].value, res.calibration["cameras"][0]["calib8"])
    assert st.calib_dt_CAMtoIMU.value[0] == res.calibration["timeoffset"]
    np.testing.assert_array_equal(st.Cov[0:15, 0:15], res.covariance)


def test_dynamic_init_hands_its_refined_calibration_to_the_filter():
    """Through the filter: a simulation with a perturbed calibration (``sim_do_perturbation``),
    calibration states on and ``init_dyn_mle_opt_calib``; at the first initialized image the
    filter's calibration is the initializer's refined one, its covariance the MLE's, and the
    state time is the image time on the camera clock with the refined offset (the scale gate is
    off so that the short run initializes at its first window)."""
    from openvins_py.cli.run_simulation import build_simulation
    from openvins_py.runs.streams import simulation_stream
    traj = REPO / "data" / "trajectories" / "handheld_walk.txt"
    est, sim = build_simulation(str(CONFIG), str(traj), seed=1, duration=6.0,
                                overrides=dict(CALIB_ON, sim_do_perturbation=True,
                                               init_dyn_max_scale_std=0.0,
                                               init_dyn_mle_max_time=1e3))
    vio = VioManager(est)
    t_img = None
    for msg in simulation_stream(sim, est.calib_camimu_dt):
        if msg[0] == "imu":
            vio.feed_measurement_imu(*msg[1:4])
        elif vio.feed_measurement_simulation(*msg[1:4]):
            t_img = msg[1]
            break
    assert vio.is_initialized and vio.init_result.method == "dynamic"
    res, st = vio.init_result, vio.state
    cal = res.calibration
    assert cal is not None and cal["timeoffset"] != est.calib_camimu_dt
    np.testing.assert_array_equal(st.cam_intrinsics[0].value, cal["cameras"][0]["calib8"])
    assert st.calib_dt_CAMtoIMU.value[0] == cal["timeoffset"]
    assert st.timestamp == t_img
    sl = res.covariance_slices()
    s = sl[("timeoffset", 0)]
    i = st.calib_dt_CAMtoIMU.id
    assert st.Cov[i, i] == pytest.approx(res.clone_covariance[s, s][0, 0], rel=1e-12)
    assert st.Cov[i, i] < est.state.prior_std_timeoffset ** 2
    # closer to the truth than the perturbed value, in this well-excited window
    assert abs(cal["timeoffset"] - sim.true_calib_dt) < abs(est.calib_camimu_dt - sim.true_calib_dt)
