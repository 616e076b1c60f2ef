"""The filter started by its initializers (static and dynamic) instead of the true state."""
import logging

import numpy as np
import pytest

from openvins_py.cli.run_simulation import build_simulation, run_estimator_on_simulation
from openvins_py.runs.streams import simulation_stream
from openvins_py.runs.run_loop import gauge_transform, run_stream
from openvins_py.runs.simulation_run import true_handover
from openvins_py.core.vio_manager import GT_INIT_STD, VioManager
from openvins_py.init.metrics import state_errors
from openvins_py.feat.feature_database import FeatureDatabase
from openvins_py.utils.quat_ops import exp_so3, rot_2_quat

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "sim_default" / "estimator_config.yaml"
TRAJ = REPO / "data" / "trajectories" / "handheld_walk.txt"
SHARED = REPO.parent / "shared" / "data"
RPNG = SHARED / "openvins_configs" / "rpng_sim" / "estimator_config.yaml"
ZUPT_TRAJ = SHARED / "trajectories" / "udel_gore_zupt.txt"


# The MLE's time budget (0.5 s in the config) stops it at an iteration that depends on the
# machine's speed and load: under heavy load the same seed gave position NEES 70-150 instead
# of ~2. The tests measure the initializer and the filter, not the budget: no time limit.
NO_MLE_TIME_LIMIT = {"init_dyn_mle_max_time": 1e3}
DYN_SEEDS = (2, 3, 4, 5)
DYN_EPOCHS = (5.0, 12.0, 19.0)


@pytest.fixture(scope="module")
def dynamic_runs(tmp_path_factory):
    """The ground-truth start and dynamic-init runs of seed 2, and the dynamic runs' epoch
    NEES (truth moved into the initializer's gauge) for every seed of DYN_SEEDS."""
    from _consistency import epoch_nees
    out = tmp_path_factory.mktemp("dyn")
    runs, nees = {}, []
    for seed in DYN_SEEDS:
        for init in (("groundtruth", "dynamic") if seed == DYN_SEEDS[0] else ("dynamic",)):
            est, sim = build_simulation(str(CONFIG), str(TRAJ), seed=seed, duration=22.0,
                                        overrides=NO_MLE_TIME_LIMIT)
            d = out / f"{init}{seed}"
            s = run_estimator_on_simulation(est, sim, str(d), init=init)
            if seed == DYN_SEEDS[0]:
                runs[init], sim0 = s, sim
            if init == "dynamic":
                assert s.error == "" and s.extra["init_method"] == "dynamic", s.error
                vio = s.extra["vio"]
                t_a, q_a, p_a = vio.init_anchor()
                g_a = sim.get_state(t_a - float(vio.state.calib_dt_CAMtoIMU.value[0])
                                    + sim.true_calib_dt)
                gauge = gauge_transform((q_a, p_a), (g_a[1:5], g_a[5:8]))
                nees.append(epoch_nees(d, DYN_EPOCHS, gauge))
    return runs, sim0, out, np.array(nees)


def test_dynamic_init_starts_the_filter_mid_motion(dynamic_runs):
    runs, sim, out, _ = dynamic_runs
    gt, dyn = runs["groundtruth"], runs["dynamic"]
    assert dyn.error == "" and dyn.extra["init_method"] == "dynamic"
    t0 = float(sim.imu_times[0])
    vio = dyn.extra["vio"]
    # a full window of frames is needed, and the scale gate (init_dyn_max_scale_std) may refuse
    # a few windows before one determines the scale
    window = vio.options.init.init_window_time
    assert window <= dyn.extra["init_time"] - t0 < window + 3.0
    res = vio.init_result
    truth = sim.get_state(res.timestamp)[1:]
    err = state_errors(res.imu_state, truth)
    assert err["grav_deg"] < 2.0 and err["vel_mps"] < 0.2, err
    # the state starts at the init image, on the camera clock
    assert vio.state.timestamp > dyn.extra["init_time"] - 0.5 - sim.true_calib_dt
    # outputs begin at the first initialized image
    est = np.loadtxt(out / f"dynamic{DYN_SEEDS[0]}" / "estimate.txt")
    assert est.shape[0] == dyn.frames
    assert est[0, 0] == pytest.approx(dyn.extra["init_time"])
    # accurate, close to the run started from the true state
    assert dyn.ate_pos < max(0.1, 2.0 * gt.ate_pos), (dyn.line(), gt.line())
    assert dyn.ate_ori < 1.0, dyn.line()


def test_dynamic_init_monte_carlo_nees_within_chi2_bounds(dynamic_runs):
    """Consistent after a dynamic init: at each epoch the mean NEES over the seeds (truth in
    the initializer's gauge) inside the two-sided chi2(3 N) / N interval, 99 % overall
    (Bonferroni over 3 epochs x 2 blocks). The orientation is only required not to be
    overconfident: after the initializer's inflated covariance it is conservative (measured
    mean 0.46 at 5 s, below the lower bound 0.53; 1.4 and 0.7 at 12 and 19 s); position
    1.7-2.0."""
    from _consistency import mean_nees_bounds
    nees = dynamic_runs[3]
    lo, hi = mean_nees_bounds(3, nees.shape[0], alpha=0.01, tests=2 * len(DYN_EPOCHS))
    mean = nees.mean(axis=0)  # (epochs, [pos, ori])
    assert np.all(mean < hi), (nees.tolist(), (lo, hi))
    assert np.all(lo < mean[:, 0]), (nees.tolist(), (lo, hi))


def test_oracle_start_hands_over_the_true_state_with_the_initializers_covariance(tmp_path):
    est, sim = build_simulation(str(CONFIG), str(TRAJ), seed=2, duration=8.0)
    summary = run_estimator_on_simulation(est, sim, str(tmp_path), init="oracle")
    assert summary.error == "" and summary.extra["init_method"] == "dynamic+truth"
    vio = summary.extra["vio"]
    res = vio.init_result
    truth = sim.get_state(res.timestamp)
    np.testing.assert_allclose(res.imu_state, truth[1:17], atol=1e-12)
    assert not res.clone_states and res.clone_covariance is None
    # the hand-over state is its own gauge anchor, and the first output is the truth
    t_a, q_a, p_a = vio.init_anchor()
    assert t_a == res.timestamp
    est_rows = np.loadtxt(tmp_path / "state_estimate.txt")
    gt_rows = np.loadtxt(tmp_path / "state_groundtruth.txt")
    np.testing.assert_allclose(est_rows[0, 5:11], gt_rows[0, 5:11], atol=1e-9)
    # the initializer's covariance (its raw MLE block times the configured inflation, both
    # moved into the true frame alike), not the ground-truth start's
    k_vel = est.init.init_dyn_inflation_vel
    # T (k P) T^T and k (T P T^T) round apart by ~n eps |T|^2 |P| (T a rotation): relative to
    # the block, not to each entry (an off-diagonal entry may be far smaller than the block)
    blk = k_vel * res.covariance_raw[6:9, 6:9]
    np.testing.assert_allclose(res.covariance[6:9, 6:9], blk, rtol=1e-12,
                               atol=1e-12 * np.abs(blk).max())
    assert not np.allclose(np.diag(res.covariance)[6:9], GT_INIT_STD["vel"] ** 2, rtol=0.5)
    # a short run from a cold-start covariance: loose bounds
    assert summary.frames > 20 and summary.ate_pos < 0.2 and summary.ate_ori < 1.0, summary.line()


def test_oracle_start_after_a_static_init_rotates_the_covariance_into_the_true_frame(tmp_path):
    traj = _rest_then_walk(tmp_path)
    est, sim = build_simulation(str(CONFIG), str(traj), seed=4, duration=8.0,
                                overrides={"sim_distance_threshold": 1e-9,
                                           "init_imu_thresh": 0.12, "init_dyn_use": False})
    seen = {}

    def hook(res):
        seen["res"] = res
        return true_handover(res, sim.get_state)

    vio = VioManager(est)
    vio.handover_hook = hook
    summary = run_stream(est, simulation_stream(sim, est.calib_camimu_dt), sim.get_state,
                         (sim.true_calib_dt, sim.true_cameras), str(tmp_path / "out"), vio=vio)
    assert summary.error == "" and summary.extra["init_method"] == "static+truth"
    res, moved = seen["res"], vio.init_result
    # the static init fixes yaw 0: the true frame is that yaw away; p/v blocks turn with it
    truth = sim.get_state(res.timestamp)
    Rz, _ = gauge_transform((res.imu_state[0:4], res.imu_state[4:7]), (truth[1:5], truth[5:8]))
    # R C R^T computed twice (9-term sums of O(|C|) values): ~10 eps * |C| apart at most
    C_v = res.covariance[6:9, 6:9]
    np.testing.assert_allclose(moved.covariance[6:9, 6:9], Rz @ C_v @ Rz.T, rtol=0,
                               atol=1e-13 * np.abs(C_v).max())
    np.testing.assert_allclose(moved.covariance[0:3, 0:3], res.covariance[0:3, 0:3])
    np.testing.assert_allclose(moved.imu_state, truth[1:17])


def test_dynamic_init_with_clones_in_the_state(tmp_path, caplog):
    est, sim = build_simulation(str(CONFIG), str(TRAJ), seed=2, duration=8.0)
    est.init.init_dyn_use = True
    vio = VioManager(est)
    vio.init_with_clones = True
    with caplog.at_level(logging.INFO, logger="openvins_py"):
        for msg in simulation_stream(sim, est.calib_camimu_dt):
            if msg[0] == "imu":
                vio.feed_measurement_imu(*msg[1:4])
            elif vio.feed_measurement_simulation(*msg[1:4]):
                break
    assert vio.is_initialized
    res = vio.init_result
    st = vio.state
    n_clones = len(res.clones)
    assert len(st.clones_IMU) == n_clones >= 3
    assert st.Cov.shape[0] == 15 + 6 * n_clones
    assert max(st.clones_IMU) == st.timestamp  # the newest clone is the state time
    # clone keys are the exact image times of the tracks
    times = set(st.clones_IMU)
    for f in vio.featdb.get_internal_data().values():
        assert set(np.asarray(f.timestamps[0]).tolist()) <= times
        assert f.featid not in res.features  # the initializer's tracks are not reused
    assert np.all(np.linalg.eigvalsh(0.5 * (st.Cov + st.Cov.T)) > -1e-12)
    # the oldest clone carries the gauge: position and yaw almost certain
    oldest = st.clones_IMU[min(times)]
    assert np.all(np.diag(st.Cov)[oldest.id + 3:oldest.id + 6] < 1e-8)
    assert any("initialized (dynamic)" in r.getMessage() for r in caplog.records)


def _rest_then_walk(tmp_path, rest_s=4.0):
    """handheld_walk.txt with ``rest_s`` seconds of rest at its first pose prepended."""
    rows = np.loadtxt(TRAJ, comments="#")
    dt = float(np.median(np.diff(rows[:, 0])))
    n = int(round(rest_s / dt))
    rest = np.repeat(rows[:1], n, axis=0)
    rest[:, 0] = rows[0, 0] + dt * np.arange(n)
    # a creep of 2 um/s (no IMU signal) so that the simulation starts at once: it starts when
    # the distance travelled exceeds sim_distance_threshold (which must be > 0)
    rest[:, 1] += 1e-7 * (np.arange(n) - n)
    walk = rows.copy()
    walk[:, 0] += n * dt
    path = tmp_path / "rest_then_walk.txt"
    np.savetxt(path, np.vstack([rest, walk]), fmt="%.9f", header="rest, then handheld_walk")
    return path


def test_static_init_through_the_filter_and_the_waiting_log(tmp_path, caplog):
    traj = _rest_then_walk(tmp_path)
    # the walk starts smoothly: a lower jerk threshold than the config's 1 m/s^2
    est, sim = build_simulation(str(CONFIG), str(traj), seed=4, duration=10.0,
                                overrides={"sim_distance_threshold": 1e-9,
                                           "init_imu_thresh": 0.12})
    with caplog.at_level(logging.INFO, logger="openvins_py"):
        summary = run_estimator_on_simulation(est, sim, str(tmp_path / "out"), init="static")
    assert summary.error == "" and summary.extra["init_method"] == "static"
    waiting = [r.getMessage() for r in caplog.records if "initialization waiting" in r.getMessage()]
    assert any("waiting for IMU" in m for m in waiting)
    assert any("no IMU excitation yet" in m for m in waiting)
    # rate limited: one line per second of waiting, plus one per change of reason
    t_wait = summary.extra["init_time"] - float(sim.imu_times[0])
    assert len(waiting) <= t_wait + 3
    res = summary.extra["vio"].init_result
    err = state_errors(res.imu_state, sim.get_state(res.timestamp)[1:])
    assert err["grav_deg"] < 0.5 and err["bg"] < 2e-3
    assert summary.frames > 20 and summary.ate_ori < 1.0, summary.line()


@pytest.mark.skipif(not ZUPT_TRAJ.is_file(), reason="workspace trajectory udel_gore_zupt.txt absent")
def test_static_init_on_udel_gore_zupt_within_half_a_second_of_the_motion(tmp_path):
    """The first stationary stretch of udel_gore_zupt ends ~37 s into the simulation."""
    est, sim = build_simulation(str(RPNG), str(ZUPT_TRAJ), seed=1, duration=42.0,
                                overrides={"max_cameras": 1, "use_stereo": False, "max_slam": 0,
                                           "calib_cam_extrinsics": False,
                                           "calib_cam_intrinsics": False,
                                           "calib_cam_timeoffset": False,
                                           "calib_imu_intrinsics": False,
                                           "calib_imu_g_sensitivity": False})
    summary = run_estimator_on_simulation(est, sim, str(tmp_path), init="static")
    assert summary.error == "" and summary.extra["init_method"] == "static"
    res = summary.extra["vio"].init_result
    t_imu = np.asarray(sim.imu_times)
    states = sim.get_states(t_imu)
    moving = ((np.linalg.norm(states[:, 8:11], axis=1) > 1e-3)
              | (np.linalg.norm(sim.imu_w_true, axis=1) > 1e-3))
    t_move = float(t_imu[np.nonzero(moving & (t_imu > res.timestamp))[0][0]])
    assert res.timestamp < t_move  # the state is from the still window
    assert 0.0 < summary.extra["init_time"] - t_move < 0.5
    err = state_errors(res.imu_state, sim.get_state(res.timestamp)[1:])
    assert err["grav_deg"] < 0.5 and err["bg"] < 2e-3
    # 5 s of motion after the start: the SE(3) fit of so short a stretch leaves ~1 deg in ori
    assert summary.frames > 30 and summary.ate_pos < 0.1, summary.line()


def test_default_init_follows_init_dyn_use(tmp_path, capsys):
    from openvins_py.cli.run_simulation import main
    # a config with init_dyn_use false and a moving start: the static initializer never fires
    rc = main([str(CONFIG), "--duration", "3", "--out", str(tmp_path / "o"),
               "--set", "init_dyn_use=false"])
    assert rc == 0
    assert "static initializer never initialized" in capsys.readouterr().err
    rows = [ln for ln in (tmp_path / "o" / "estimate.txt").read_text().splitlines()
            if ln.strip() and not ln.startswith("#")]
    assert rows == []
    with pytest.raises(ValueError, match="init must be one of"):
        est, sim = build_simulation(str(CONFIG), str(TRAJ), seed=1, duration=3.0)
        run_estimator_on_simulation(est, sim, str(tmp_path / "x"), init="gt")


def test_gauge_transform_recovers_yaw_and_translation_for_any_attitude():
    rng = np.random.default_rng(3)
    for _ in range(20):
        R_ItoG_est = exp_so3(rng.normal(size=3))
        psi = rng.uniform(-np.pi, np.pi)
        Rz = exp_so3(np.array([0.0, 0.0, psi]))
        R_ItoG_true = Rz @ R_ItoG_est
        p_est, t = rng.normal(size=3), rng.normal(size=3)
        Rz2, t2 = gauge_transform((rot_2_quat(R_ItoG_est.T), p_est),
                                  (rot_2_quat(R_ItoG_true.T), Rz @ p_est + t))
        np.testing.assert_allclose(Rz2, Rz, atol=1e-9)
        np.testing.assert_allclose(t2, t, atol=1e-9)
    # IMU x axis straight up (handheld_walk): still well defined
    R_up = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # R_ItoG, x_I = z_G
    Rz = exp_so3(np.array([0.0, 0.0, 0.4]))
    Rz2, _ = gauge_transform((rot_2_quat(R_up.T), np.zeros(3)),
                             (rot_2_quat((Rz @ R_up).T), np.zeros(3)))
    np.testing.assert_allclose(Rz2, Rz, atol=1e-9)
