"""The MSCKF filter end to end on short simulated stretches (shipped configs and trajectories)."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from openvins_py.cli.run_simulation import build_simulation, run_estimator_on_simulation
from openvins_py.runs.streams import merge_stream, ns_time
from openvins_py.runs.run_loop import run_stream
from openvins_py.eval.loaders import load_state, load_state_std, load_timing, load_tum

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "sim_default" / "estimator_config.yaml"
TRAJ = REPO / "data" / "trajectories" / "handheld_walk.txt"


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    est, sim = build_simulation(str(CONFIG), str(TRAJ), seed=3, duration=30.0)
    summary = run_estimator_on_simulation(est, sim, str(out))
    return summary, out, sim


def test_short_run_is_accurate_and_consistent(short_run):
    summary, out, sim = short_run
    assert summary.error == ""
    assert summary.frames >= 290
    # 30 s of walking: centimetre-level drift, sub-degree orientation error.
    assert summary.ate_pos < 0.06, summary.line()
    assert summary.ate_ori < 0.5, summary.line()
    # (consistency: test_monte_carlo_nees_within_chi2_bounds)


MC_SEEDS = range(1, 7)
MC_EPOCHS = (8.0, 16.0, 24.0)


@pytest.fixture(scope="module")
def monte_carlo_nees(tmp_path_factory):
    """``(runs, epochs, 2)`` position/orientation NEES of 6 runs of 25 s, each started from
    the truth moved by a draw from the start covariance (GT_INIT_STD), with its own noise."""
    from openvins_py.core.vio_manager import GT_INIT_STD
    from openvins_py.runs.streams import simulation_stream
    from _consistency import epoch_nees, perturbed_start
    out = []
    for seed in MC_SEEDS:
        est, sim = build_simulation(str(CONFIG), str(TRAJ), seed=seed, duration=25.0)
        x0 = sim.get_state(float(sim.imu_times[0]))
        x0[0] = float(ns_time(sim.imu_times[0]))
        x0 = perturbed_start(x0, GT_INIT_STD, np.random.default_rng(1000 + seed))
        d = tmp_path_factory.mktemp(f"mc{seed}")
        s = run_stream(est, simulation_stream(sim, est.calib_camimu_dt), sim.get_state,
                       (sim.true_calib_dt, sim.true_cameras), str(d), init_state=x0)
        assert s.error == "", s.error
        out.append(epoch_nees(d, MC_EPOCHS))
    return np.array(out)


def test_monte_carlo_nees_within_chi2_bounds(monte_carlo_nees):
    """Mean NEES over the runs at each epoch inside the two-sided chi2(3 N) / N interval, 99 %
    overall (Bonferroni over 3 epochs x 2 blocks). Measured under load (6 runs): position
    3.5-6, orientation 0.5-2.6 per run and epoch."""
    from _consistency import mean_nees_bounds
    runs = monte_carlo_nees.shape[0]
    lo, hi = mean_nees_bounds(3, runs, alpha=0.01, tests=2 * len(MC_EPOCHS))
    mean = monte_carlo_nees.mean(axis=0)  # (epochs, [pos, ori])
    assert np.all((lo < mean) & (mean < hi)), (mean.tolist(), (lo, hi))


def test_outputs_have_documented_layout(short_run):
    summary, out, sim = short_run
    est = load_tum(out / "estimate.txt")
    gt = load_tum(out / "groundtruth.txt")
    assert len(est) == len(gt) == summary.frames
    np.testing.assert_array_equal(est.timestamps, gt.timestamps)
    st = load_state(out / "state_estimate.txt")
    sg = load_state(out / "state_groundtruth.txt")
    sd = load_state_std(out / "state_std.txt")
    assert len(st) == len(sg) == len(sd) == summary.frames
    raw = np.loadtxt(out / "state_estimate.txt")
    # ... camera blocks, then OpenVINS's IMU intrinsics: imu_model dw(6) da(6) tg(9) 2 x quat(4)
    assert raw.shape[1] == 1 + 4 + 3 + 3 + 3 + 3 + 1 + 1 + 15 * 1 + 30
    raw_std = np.loadtxt(out / "state_std.txt")
    assert raw_std.shape[1] == 1 + 15 + 1 + 1 + 14 * 1 + 28   # 3 per rotation
    assert np.all(raw_std[:, 1:16] > 0)
    # Calibration is not estimated here: its std is reported as zero (imu_model 0: kalibr).
    assert np.all(raw_std[:, 16] == 0) and np.all(raw_std[:, 18:] == 0)
    np.testing.assert_array_equal(raw[:, -30:], np.tile(np.r_[0, 1, 0, 0, 1, 0, 1, 1, 0, 0, 1, 0, 1,
                                                                  np.zeros(9), 0, 0, 0, 1, 0, 0, 0, 1], (len(raw), 1)))
    timing = load_timing(out / "timing.csv")
    assert timing.names[-1] == "total"
    np.testing.assert_allclose(timing.values[:, -1], timing.values[:, :-1].sum(axis=1), atol=1e-8)
    # The ground truth written is the simulator's at those times.
    k = len(gt) // 2
    np.testing.assert_allclose(gt.positions[k], sim.get_state(gt.timestamps[k])[5:8], atol=1e-6)


def test_filter_beats_dead_reckoning(short_run, tmp_path):
    """With camera updates disabled (no features), the same IMU drifts far more."""
    summary, out, sim = short_run
    est, sim2 = build_simulation(str(CONFIG), str(TRAJ), seed=3, duration=30.0)
    est.state.max_msckf_in_update = 0  # below the config's range on purpose: no feature update
    dead = run_estimator_on_simulation(est, sim2, str(tmp_path))
    assert dead.ate_pos > 3 * summary.ate_pos


def test_failure_part_way_leaves_flushed_outputs(tmp_path):
    est, sim = build_simulation(str(CONFIG), str(TRAJ), seed=1, duration=12.0)
    t, w, a = sim.generate_imu()
    t = ns_time(t)
    w = w.copy()
    w[int(0.6 * len(t))] = np.nan  # a corrupt gyro reading 60 % into the run

    def frames():
        for k in range(sim.num_frames):
            tc, _, per_cam = sim.camera_frame(k)
            yield float(ns_time(tc)), [0], [np.column_stack([ids.astype(float), uv]) for ids, uv in per_cam]

    summary = run_stream(est, merge_stream(t, w, a, frames(), est.calib_camimu_dt), sim.get_state,
                         (sim.true_calib_dt, sim.true_cameras), str(tmp_path),
                         init_state=sim.get_state(float(t[0])))
    assert "non-finite IMU reading" in summary.error
    est_rows = np.loadtxt(tmp_path / "estimate.txt")
    assert 40 < est_rows.shape[0] < sim.num_frames
    assert np.all(np.isfinite(est_rows))
    assert np.loadtxt(tmp_path / "state_std.txt").shape[0] == est_rows.shape[0]


def test_run_recording_reproduces_run_simulation(tmp_path):
    rec = tmp_path / "rec"
    cmd = [sys.executable, str(REPO / "scripts" / "run_simulation.py"), str(CONFIG), "--seed", "5",
           "--duration", "12", "--out", str(tmp_path / "sim"), "--export", str(rec),
           "--init", "groundtruth"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    cmd = [sys.executable, str(REPO / "scripts" / "run_recording.py"),
           str(rec / "config" / "estimator_config.yaml"), str(rec), "--out", str(tmp_path / "rec_run")]
    res = subprocess.run(cmd, check=True, capture_output=True, text=True)
    assert "ATE pos" in res.stdout
    a = np.loadtxt(tmp_path / "sim" / "estimate.txt")
    b = np.loadtxt(tmp_path / "rec_run" / "estimate.txt")
    assert a.shape == b.shape and a.shape[0] > 50
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)


def test_cli_reports_config_errors(tmp_path):
    cmd = [sys.executable, str(REPO / "scripts" / "run_simulation.py"), str(CONFIG),
           "--set", "max_clones=eleven", "--out", str(tmp_path), "--init", "groundtruth"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 2
    assert "max_clones" in res.stderr
