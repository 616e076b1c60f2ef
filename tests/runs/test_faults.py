"""Faults survived on a short simulated recording (issue 15): each fault injected by
``openvins_py.sim.faults`` into one clean 18 s recording of the shipped ``sim_default`` case,
the estimator run from the ground-truth start. Bounds are ratios to the clean run's ATE (the
issue's criteria: bias steps and outliers within 3x, IMU dropouts within 2x); the monitor must
not fire on the clean run and must name the cause of a bias step. The full-length matrix with
every fault and magnitude is ``benchmarks/faults.py``."""
import logging
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import least_squares

from openvins_py.core.config import load_config
from openvins_py.datasets.recording import RecordingError, load_recording
from openvins_py.runs.recording_run import prepare_recording_options, run_on_recording
from openvins_py.runs.simulation_run import build_simulation
from openvins_py.sim import faults as F
from openvins_py.utils.quat_ops import quat_2_rot

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "sim_default" / "estimator_config.yaml"
DURATION = 18.0


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    root = tmp_path_factory.mktemp("faults")
    _, sim = build_simulation(str(CONFIG), None, None, DURATION, {})
    sim.write_recording(root / "clean")
    return load_recording(root / "clean"), root


def _run(rec, out, **robust):
    opts = load_config(str(CONFIG))
    for k, v in robust.items():
        setattr(opts.robust, k, v)
    prepare_recording_options(opts, rec)
    s = run_on_recording(opts, rec, str(out))
    assert not s.error, s.error
    assert np.isfinite(s.ate_pos) and np.isfinite(s.nees_pos)
    return s


@pytest.fixture(scope="module")
def clean_run(clean):
    rec, root = clean
    return _run(rec, root / "run_clean")


def test_clean_run_no_false_alarm(clean_run):
    m = clean_run.extra["monitor"]
    assert m["enabled"] and m["updates"] > 100
    assert m["alarms"] == 0, m
    assert m["imu_gaps"] == 0


# (kind, magnitude, cause the monitor must name or None, check that the monitor-off run
# fails the bound): every bias step of the issue, each held to its 3x. The steps come 7 s
# into this short run; before the drift test had its short window the 0.3 m/s^2 step was
# detected 1.0 s after it and ended at 5.6x (the position error built up in that second
# stays). The monitor-off runs of the two middle steps diverge (19x and 86x of the clean
# ATE). The 0.005 rad/s step is not detected here (its drift statistics are learned as the
# run's level before they stand out, docs/faults.md) and ends at 1.9x without an alarm.
BIAS_BOUND = 3.0
BIAS_STEPS = [("accel", 0.1, "accel bias", False), ("accel", 0.3, "accel bias", True),
              ("accel", 1.0, "accel bias", False), ("gyro", 0.005, None, False),
              ("gyro", 0.02, "gyro bias", True), ("gyro", 0.05, "gyro bias", False)]


@pytest.mark.parametrize("kind,mag,cause,check_off", BIAS_STEPS)
def test_bias_step_detected_and_recovered(clean, clean_run, caplog, kind, mag, cause, check_off):
    """A bias step mid-run: the monitor warns naming the bias, inflates, and the run ends
    within 3x the clean ATE with finite estimates; with the monitor off the same step ends
    worse than the bound (the bound can fail; checked on the two middle steps)."""
    rec, root = clean
    t = F.default_fault_time(rec)
    step = F.accel_bias_step if kind == "accel" else F.gyro_bias_step
    bad = step(rec, t, mag)
    caplog.set_level(logging.WARNING, logger="openvins_py")
    s = _run(bad, root / f"run_{kind}_{mag}")
    m = s.extra["monitor"]
    if cause is not None:
        assert m["alarms"] >= 1 and m["first_alarm_t"] >= t - rec.calib_true_dt - 0.2, m
        assert m["causes"].get(cause, 0) >= 1, m
        assert any("innovation monitor" in r.getMessage() and f"likely cause: {cause}" in r.getMessage()
                   for r in caplog.records)
    est = np.loadtxt(root / f"run_{kind}_{mag}" / "state_estimate.txt")
    assert est.shape[0] > 100 and np.all(np.isfinite(est))
    assert s.ate_pos <= BIAS_BOUND * clean_run.ate_pos, (s.ate_pos, clean_run.ate_pos)
    if check_off:
        off = _run(bad, root / f"run_{kind}_{mag}_off", monitor_enabled=False)
        assert off.extra["monitor"]["alarms"] == 0
        assert off.ate_pos > BIAS_BOUND * clean_run.ate_pos, (off.ate_pos, clean_run.ate_pos)


def test_moving_outliers_follow_their_moving_point(clean):
    """The ``moving`` outlier kind: with its point held still, the true projection used by the
    injection reproduces the recorded pixels to the simulator's noise (so time, pose and
    calibration conventions agree), and the injected track is that projection of the moving
    point plus the same noise (checked against an independent pinhole + radtan projection)."""
    rec, _ = clean
    fast = F.outlier_tracks(rec, 0.2, seed=3, kinds=("moving",), speed_mps=(0.5, 0.5))
    point_of = {int(i): p for i, p in zip(rec.map_ids, rec.map_points)}
    tr, tr_bad = rec.tracks[0], fast.tracks[0]
    calib = rec.calib_true[0]
    R_ItoC = quat_2_rot(np.asarray(calib.q_ItoC, float))
    fx, fy, cx, cy = calib.intrinsics
    k1, k2, p1, p2 = calib.distortion
    gt_t = rec.gt_t

    def pixel(t_imu, p_G):           # plain pinhole + radtan at the nearest truth row
        j = int(np.argmin(np.abs(gt_t - t_imu)))
        assert abs(gt_t[j] - t_imu) < 1e-6            # frames fall on truth rows here
        p_C = R_ItoC @ (quat_2_rot(rec.gt_q_GtoI[j]) @ (p_G - rec.gt_p[j])) + calib.p_IinC
        x, y = p_C[0] / p_C[2], p_C[1] / p_C[2]
        r2 = x * x + y * y
        rad = 1 + k1 * r2 + k2 * r2 * r2
        xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.array([fx * xd + cx, fy * yd + cy])

    still_err = []
    track_of, displaced = {}, set()   # id -> [(t_imu, injected pixel minus recorded noise)]
    for k in range(len(tr)):
        t_cam, ids, uv = tr.frame(k)
        _, ids_b, uv_b = tr_bad.frame(k)
        assert np.array_equal(ids, ids_b)
        t_imu = t_cam + rec.calib_true_dt
        for i, u, ub in zip(ids, uv, uv_b):
            still = pixel(t_imu, point_of[int(i)])
            still_err.append(np.linalg.norm(still - u))
            # injected = recorded + (moved - still): remove the recorded noise
            track_of.setdefault(int(i), []).append((t_imu, ub - u + still))
            if not np.array_equal(u, ub):
                displaced.add(int(i))
    sigma = 1.0   # sim_default's pixel noise
    # the median of the 2-D error norm of N(0, sigma^2 I) is sigma*sqrt(2 ln 2) = 1.18 sigma
    assert 0.9 * sigma < np.median(still_err) < 1.45 * sigma, np.median(still_err)
    # each displaced track is the projection of one point moving at 0.5 m/s in a straight line
    # from its map point: fit the velocity (3 unknowns) to the track and check the fit is exact
    long_tracks = [i for i in sorted(displaced) if len(track_of[i]) >= 5]
    checked = 0
    for i in long_tracks[:20]:
        obs = track_of[i]
        t0 = obs[0][0]   # first sight (mono recording): the point starts moving there
        res = lambda v: np.concatenate([pixel(t, point_of[i] + v * (t - t0)) - m for t, m in obs])
        fit = least_squares(res, x0=np.zeros(3), xtol=1e-14, ftol=1e-14, gtol=1e-14)
        # clipping at the image border breaks the model: tracks that touch it are skipped
        if any(m[0] <= 0 or m[1] <= 0 or m[0] >= calib.resolution[0] - 1 or m[1] >= calib.resolution[1] - 1
               for _, m in obs):
            continue
        assert np.max(np.abs(fit.fun)) < 1e-6, np.max(np.abs(fit.fun))
        assert abs(np.linalg.norm(fit.x) - 0.5) < 1e-4, np.linalg.norm(fit.x)
        checked += 1
    assert checked >= 5, checked


@pytest.mark.parametrize("fraction", [0.1, 0.2, 0.3])
def test_outlier_tracks_are_gated(clean, clean_run, fraction):
    """10, 20, 30 % of the tracks outliers (jumps, slides and points on moving objects): the
    reprojection check refuses tracks before the chi2 gate, the ATE stays within 3x the clean
    one."""
    rec, root = clean
    s = _run(F.outlier_tracks(rec, fraction, seed=1), root / f"run_outliers_{fraction}")
    m = s.extra["monitor"]
    assert m["msckf_reproj_rejected"] > 0
    assert s.ate_pos <= 3.0 * clean_run.ate_pos, (s.ate_pos, clean_run.ate_pos)


def test_imu_dropout_propagated_through(clean, clean_run, tmp_path):
    """IMU dropouts of 0.1 and 0.3 s: the loader accepts them (WARNING), the propagator runs
    through with inflated noise, the ATE stays within 2x; a 1 s dropout is refused by the
    loader with the file, line and time."""
    rec, root = clean
    t = F.default_fault_time(rec)
    for length in (0.1, 0.3):
        d = F.write_faulty_recording(F.imu_dropout(rec, t, length), tmp_path / f"d{length}",
                                     source_dir=root / "clean")
        s = _run(load_recording(d), root / f"run_dropout_{length}")
        assert s.extra["monitor"]["imu_gaps"] == 1
        assert length - 0.01 <= s.extra["monitor"]["imu_gap_max_s"] <= length + 0.01
        assert s.ate_pos <= 2.0 * clean_run.ate_pos, (length, s.ate_pos, clean_run.ate_pos)
    d1 = F.write_faulty_recording(F.imu_dropout(rec, t, 1.0), tmp_path / "d1", source_dir=root / "clean")
    with pytest.raises(RecordingError, match=r"imu\.csv:\d+: IMU gap of 1\.00\d\d s before the "
                                             r"reading at t=\d+\.\d+ \(longer than imu_max_gap 0\.5 s"):
        load_recording(d1)
