"""Online camera calibration (extrinsics, intrinsics, time offset) end to end.

- the MSCKF Jacobian built by UpdateWindow vs finite differences on the State's own variables
  (through ``Type.update``), radtan and equidistant cameras, with the calibration columns;
- the time-offset dependence added to a clone's covariance vs the actual change of the clone
  when the propagator integrates to ``t_cam + t_d`` with a different ``t_d``;
- the camera objects used for undistortion follow the intrinsics after an update;
- the runner waits for the IMU readings the CURRENT offset estimate needs;
- 30 s simulated runs: a perturbed calibration converges and ends inside 3 sigma, the
  calibration std columns are positive; a config wrong in the other direction (the offset
  estimate must grow) converges without IMU end-point holds.
"""
import copy
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from openvins_py.cli.common import parse_overrides
from openvins_py.cli.run_simulation import build_simulation, run_estimator_on_simulation
from openvins_py.runs.streams import frames_after_imu
from openvins_py.state import Propagator, State, StateHelper
from openvins_py.state.options import StateOptions
from openvins_py.update import representations as rp
from openvins_py.update.updater_helper import UpdateWindow
from openvins_py.utils.quat_ops import exp_so3, log_so3, quat_2_rot, rot_2_quat
from openvins_py.utils.sensor_calib import ImuNoises

from _state_test_helpers import project_feature, two_camera_rig, window_feature_jacobian

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
# The acceptance case (benchmarks/acceptance_calib.py), first 30 s: udel_gore excites every
# calibration direction within 30 s (the shipped handheld walk barely moves the extrinsic
# position in that time).
CONFIG = DATA / "openvins_configs" / "rpng_sim" / "estimator_config.yaml"
TRAJ = DATA / "trajectories" / "udel_gore.txt"
CASE = ["max_cameras=1", "use_stereo=false", "calib_imu_intrinsics=false",
        "calib_imu_g_sensitivity=false", "max_slam=0", "max_msckf_in_update=40"]
CALIB_ON = CASE + ["calib_cam_extrinsics=true", "calib_cam_intrinsics=true",
                   "calib_cam_timeoffset=true"]
needs_data = pytest.mark.skipif(not (CONFIG.is_file() and TRAJ.is_file()),
                                reason=f"workspace data not found in {DATA}")


def _rot(v):
    return Rotation.from_rotvec(v).as_matrix()


# ------------------------------------------------------------------------ stacked Jacobian
def _calib_state(rng, n_clones=5):
    opts = StateOptions(max_clone_size=n_clones, do_calib_camera_pose=True,
                        do_calib_camera_intrinsics=True, do_calib_camera_timeoffset=True,
                        num_cameras=2)
    cams = two_camera_rig()
    st = State(opts, cams, 0.004)
    for k in range(n_clones):
        R = _rot(rng.normal(0, 0.05, 3))
        x = np.concatenate([rot_2_quat(R), [0.12 * k, 0.03 * k, 0.01 * k], np.zeros(9)])
        st.imu.set_value(x)
        st.imu.set_fej(x)
        st.timestamp = 0.1 * (k + 1)
        StateHelper.augment_clone(st, rng.normal(0, 0.3, 3))
    return st


def _measure(st, p_FinG, obs, rng):
    """Feature seen at ``obs = [(clone index, cam id), ...]``: projected with the State, + noise,
    with its true position and anchor (first observation) set."""
    times = np.array(sorted(st.clones_IMU))
    f = project_feature(st, 17, p_FinG, obs, rng)
    f.p_FinG = np.array(p_FinG, dtype=np.float64)
    f.anchor_cam_id = obs[0][1]
    f.anchor_clone_timestamp = float(times[obs[0][0]])
    return f


def _residuals(st, feats, rep, lams):
    """Stacked residuals with each feature's representation parameters held at ``lams``."""
    window = UpdateWindow(st)
    out = []
    for f, (lam, bearing) in zip(feats, lams):
        g = copy.copy(f)
        if rp.is_anchored(rep):
            a = window.clone_index(f.anchor_clone_timestamp)
            c = window.cam_index[f.anchor_cam_id]
            g.p_FinG = rp.global_from_lambda(rep, lam, window.R_GtoI[a], window.p_IinG[a],
                                             window.R_ItoC[c], window.p_IinC[c], bearing)
        out.append(window_feature_jacobian(window, g, rep)[0])
    return np.concatenate(out)


@pytest.mark.parametrize("rep", [rp.GLOBAL_3D, rp.ANCHORED_MSCKF_INVERSE_DEPTH])
def test_update_window_jacobian_matches_state_finite_differences(rep):
    rng = np.random.default_rng(4)
    st = _calib_state(rng)
    feats = [_measure(st, np.array([0.4, -0.3, 5.0]), [(0, 0), (1, 0), (2, 1), (3, 0), (4, 1)], rng),
             _measure(st, np.array([-0.6, 0.2, 4.0]), [(1, 1), (2, 0), (3, 1), (4, 0)], rng)]
    window = UpdateWindow(st)
    # the calibration variables are in the layout, in the State's id order per camera
    names = [st.variable_name(v) for v in window.H_order]
    assert names[5:] == ["calib_IMUtoCAM[0]", "cam_intrinsics[0]",
                         "calib_IMUtoCAM[1]", "cam_intrinsics[1]"]
    lams, H_rows = [], []
    for f in feats:
        a = window.clone_index(f.anchor_clone_timestamp)
        lams.append(window.representation_params(rep, f.p_FinG, a, window.cam_index[f.anchor_cam_id]))
        r, H_f, H_x = window_feature_jacobian(window, f, rep)
        assert H_x.shape == (r.size, window.num_cols)
        H_rows.append(H_x)
    H = np.vstack(H_rows)
    r0 = _residuals(st, feats, rep, lams)
    eps = 1e-6
    col = 0
    for i, var in enumerate(window.H_order):
        for j in range(var.size):
            d = []
            for sgn in (1.0, -1.0):
                sc = copy.deepcopy(st)
                dx = np.zeros(var.size)
                dx[j] = sgn * eps
                UpdateWindow(sc).H_order[i].update(dx)
                d.append(_residuals(sc, feats, rep, lams))
            num = -(d[0] - d[1]) / (2 * eps)      # r = z - h(x): H = dh/dx = -dr/dx
            scale = max(1.0, np.abs(num).max())
            assert np.abs(H[:, col] - num).max() < 2e-5 * scale, (names[i], j)
            col += 1
    # every calibration block is exercised
    for i in range(5, len(window.H_order)):
        start = sum(v.size for v in window.H_order[:i])
        assert np.abs(H[:, start:start + window.H_order[i].size]).max() > 1e-2, names[i]
    assert np.all(np.isfinite(r0))


# ------------------------------------------------------------------------ time offset
def _imu_problem(rng):
    st = State(StateOptions(do_calib_camera_timeoffset=True), None, 0.01)
    q = rot_2_quat(exp_so3(rng.normal(size=3)))
    x = np.concatenate([q, rng.normal(size=3), [0.8, -0.4, 0.3], 0.01 * rng.normal(size=3),
                        0.05 * rng.normal(size=3)])
    st.imu.set_value(x)
    st.imu.set_fej(x)
    n = st.max_covariance_size()
    A = rng.normal(size=(n, n))
    st.Cov = 1e-3 * (A @ A.T / n + 0.1 * np.eye(n))
    st.timestamp = 0.0
    prop = Propagator(ImuNoises(), 9.81, "rk4", True)
    ts = np.arange(0.0, 0.5, 0.005)
    wms = np.array([0.8, -0.5, 1.2]) + 0.3 * np.sin(ts[:, None] * np.array([20.0, 30.0, 40.0]))
    ams = np.array([0.5, 0.2, 9.81]) + np.cos(ts[:, None] * np.array([10.0, 25.0, 35.0]))
    prop.feed_imu_batch(ts, wms, ams)
    prop.last_prop_time_offset = 0.01   # the state is at IMU time 0.01
    return st, prop


def test_clone_time_offset_dependence_matches_propagation():
    """The clone's covariance coupling to t_d equals d clone / d t_d of the propagation itself
    (the propagator integrates to t_cam + the CURRENT t_d, starting where the state is)."""
    st, prop = _imu_problem(np.random.default_rng(2))
    t_cam, eps = 0.1, 1e-5
    clones = []
    for td in (0.01 + eps, 0.01 - eps):
        s, p = copy.deepcopy(st), copy.deepcopy(prop)
        s.calib_dt_CAMtoIMU.set_value([td])
        p.propagate_and_clone(s, t_cam)
        assert p.last_prop_time_offset == td
        clones.append(s.clones_IMU[t_cam])
    R_a, R_b = clones[0].Rot(), clones[1].Rot()
    # left error R = exp(-dtheta) R_hat
    num = np.concatenate([-log_so3(np.ascontiguousarray(R_a @ R_b.T)),
                          clones[0].pos() - clones[1].pos()]) / (2 * eps)
    s, p = copy.deepcopy(st), copy.deepcopy(prop)
    p.propagate_and_clone(s, t_cam)
    clone, tid = s.clones_IMU[t_cam], s.calib_dt_CAMtoIMU.id
    P = s.Cov
    # clone = imu pose + J dt_d: P[clone, td] = P[pose, td] + J P[td, td]
    J_cov = (P[clone.id:clone.id + 6, tid] - P[0:6, tid]) / P[tid, tid]
    np.testing.assert_allclose(J_cov, num, rtol=1e-4, atol=1e-6)
    assert np.linalg.norm(num[0:3]) > 0.5 and np.linalg.norm(num[3:6]) > 0.5
    # the next propagation starts at the IMU time the state is at, even after t_d changed
    s.calib_dt_CAMtoIMU.set_value([0.013])
    x_before = s.imu.value.copy()
    p2 = copy.deepcopy(p)
    p2.propagate(s, 0.2)
    ref, pr = copy.deepcopy(st), copy.deepcopy(prop)
    ref.imu.set_value(x_before)
    ref.imu.set_fej(x_before)
    ref.timestamp = 0.1
    pr.last_prop_time_offset = 0.01
    ref.calib_dt_CAMtoIMU.set_value([0.013])
    pr.propagate(ref, 0.2)    # IMU interval [0.1 + 0.01, 0.2 + 0.013]
    np.testing.assert_allclose(s.imu.value, ref.imu.value, atol=1e-12)


def test_camera_objects_follow_intrinsics_updates():
    rng = np.random.default_rng(6)
    st = _calib_state(rng)
    uv = np.array([[100.0, 120.0], [400.0, 300.0]])
    before = st.cam_intrinsics_cameras[1].undistort(uv)
    intr = st.cam_intrinsics[1]
    H = np.zeros((4, 8))
    H[0:4, 0:4] = np.eye(4)
    StateHelper.EKFUpdate(st, [intr], H, np.array([2.0, -2.0, 1.5, 1.0]), 1e-2 * np.eye(4))
    for cid in (0, 1):
        np.testing.assert_array_equal(st.cam_intrinsics_cameras[cid].calib,
                                      st.cam_intrinsics[cid].value)
    assert np.abs(st.cam_intrinsics[1].value[0:4] - [190.0, 191.0, 254.0, 256.0]).max() > 0.3
    assert np.abs(st.cam_intrinsics_cameras[1].undistort(uv) - before).max() > 1e-4


# ------------------------------------------------------------------------ runner
def test_frames_wait_for_the_imu_the_current_offset_needs():
    offset = {"v": 0.0}

    def stream():
        for k in range(6):
            yield "imu", 0.1 * k, None, None
            if k == 2:
                yield "cam", 0.2, [0], []    # merge_stream with offset 0: right after imu 0.2
    order = []
    for msg in frames_after_imu(stream(), lambda: offset["v"]):
        order.append((msg[0], round(msg[1], 3)))
        if msg[0] == "imu" and msg[1] == 0.0:
            offset["v"] = 0.15           # the estimate moved: the frame needs IMU up to 0.35
    assert order.index(("cam", 0.2)) == order.index(("imu", 0.4)) + 1
    offset["v"] = 0.0
    same = [(m[0], round(m[1], 3)) for m in frames_after_imu(stream(), lambda: offset["v"])]
    assert same == [(m[0], round(m[1], 3)) for m in stream()]
    offset["v"] = 5.0                    # never covered: flushed at the end
    late = [m[0] for m in frames_after_imu(stream(), lambda: offset["v"])]
    assert late[-1] == "cam" and len(late) == 7


# ------------------------------------------------------------------------ end to end
def _calib_errors(run_dir, row):
    E = np.loadtxt(run_dir / "state_estimate.txt")[row]
    G = np.loadtxt(run_dir / "state_groundtruth.txt")[row]
    S = np.loadtxt(run_dir / "state_std.txt")[row]
    R_e, R_t = (quat_2_rot(np.ascontiguousarray(x[27:31])) for x in (E, G))
    err = {"dt": np.array([E[17] - G[17]]), "focal": E[19:21] - G[19:21],
           "center": E[21:23] - G[21:23], "rot": log_so3(np.ascontiguousarray(R_t @ R_e.T)),
           "pos": E[31:34] - G[31:34]}
    std = {"dt": S[16:17], "focal": S[18:20], "center": S[20:22], "rot": S[26:29],
           "pos": S[29:32]}
    return err, std, S


def _run(tmp_path, sets, edit=None):
    est, sim = build_simulation(str(CONFIG), str(TRAJ), seed=1, duration=30.0,
                                overrides=parse_overrides(sets))
    if edit is not None:
        edit(est)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        summary = run_estimator_on_simulation(est, sim, str(tmp_path))
    holds = sum("does not cover" in str(w.message) for w in caught)
    return summary, holds, est, sim


def _check_converged(tmp_path, summary, reduce_to):
    assert summary.error == "", summary.error
    e0, _, _ = _calib_errors(tmp_path, 0)
    e1, s1, S = _calib_errors(tmp_path, -1)
    for key in e0:
        n0, n1 = np.linalg.norm(e0[key]), np.linalg.norm(e1[key])
        assert n1 < reduce_to * n0, (key, n0, n1)
        assert np.all(np.abs(e1[key]) < 3 * s1[key]), (key, e1[key], s1[key])
    # every calibration std column is reported and positive
    raw = np.loadtxt(tmp_path / "state_std.txt")
    assert np.all(raw[:, 16] > 0) and np.all(raw[:, 18:32] > 0)
    vio = summary.extra["vio"]
    np.testing.assert_array_equal(vio.state.cam_intrinsics_cameras[0].calib,
                                  vio.state.cam_intrinsics[0].value)
    return e0, e1


@needs_data
def test_perturbed_calibration_converges_inside_three_sigma(tmp_path):
    summary, holds, est, sim = _run(tmp_path, CALIB_ON + ["sim_do_perturbation=true",
                                                          "sim_seed_preturb=1"])
    e0, e1 = _check_converged(tmp_path, summary, 0.5)
    # state_groundtruth carries the true calibration; the first estimate row the perturbed one
    def calib_cols(cam, dt):
        return np.concatenate([[dt, 1.0], cam.calib8, cam.q_ItoC, cam.p_IinC])
    G = np.loadtxt(tmp_path / "state_groundtruth.txt")
    E = np.loadtxt(tmp_path / "state_estimate.txt")
    np.testing.assert_allclose(G[:, 17:34], np.tile(calib_cols(sim.true_cameras[0],
                                                               sim.true_calib_dt), (len(G), 1)),
                               atol=1e-8)
    np.testing.assert_allclose(E[0, 17:34], calib_cols(sim.perturbed_cameras[0],
                                                       sim.perturbed_calib_dt), atol=1e-8)
    assert abs(e0["dt"][0]) > 2e-3 and abs(e1["dt"][0]) < 5e-4
    assert summary.ate_pos < 0.1, summary.line()


@needs_data
def test_wrong_config_offset_that_must_grow_converges_without_imu_holds(tmp_path):
    """The initial offset is 15 ms too early: the estimate grows, and frames must then wait for
    IMU readings later than the initial offset needed (no zero-order holds)."""
    def wrong(est):
        est.calib_camimu_dt -= 0.015
        cam = est.cameras[0]
        cam.timeshift_cam_imu = est.calib_camimu_dt
        cam.intrinsics = np.asarray(cam.intrinsics, float) + [1.5, -1.5, 1.5, -1.5]
        R = exp_so3(np.radians(0.4) * np.array([0.6, -0.6, 0.529150262])) @ quat_2_rot(cam.q_ItoC)
        cam.q_ItoC = rot_2_quat(np.ascontiguousarray(R))
        cam.p_IinC = np.asarray(cam.p_IinC, float) + [0.012, -0.012, 0.010]
        st = est.state
        st.prior_std_ext_ori, st.prior_std_ext_pos = 0.01, 0.03
        st.prior_std_focal_center, st.prior_std_timeoffset = 2.0, 0.02
    summary, holds, _, _ = _run(tmp_path, CALIB_ON + ["sim_do_perturbation=false"], wrong)
    assert holds == 0
    e0, e1 = _check_converged(tmp_path, summary, 0.35)
    assert math.isclose(e0["dt"][0], -0.015, abs_tol=1e-9)
    assert abs(e1["dt"][0]) < 1e-3
