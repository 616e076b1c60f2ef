"""run_euroc on the real EuRoC snippet (95 stereo frames of V1_01_easy, platform at rest)."""
import json
import time
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from openvins_py.cli.run_euroc import main
from openvins_py.runs.dataset_run import (EurocRunError, auto_init_available, euroc_truth,
                                           open_euroc)
from openvins_py.core.config import load_config
from openvins_py.datasets.euroc import EurocError, EurocGroundTruth

REPO = Path(__file__).resolve().parents[2]
DATA = REPO.parent / "shared" / "data" / "euroc_micro"
CONFIG = REPO / "configs" / "euroc_mav" / "estimator_config.yaml"
needs_data = pytest.mark.skipif(not (DATA / "mav0").is_dir(), reason="workspace EuRoC snippet not available")


def _run(tmp_path, *extra, name="run"):
    out = tmp_path / name
    js = tmp_path / f"{name}.json"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main([str(CONFIG), str(DATA), "--out", str(out), "--json", str(js), *extra])
    summary = json.loads(js.read_text()) if js.exists() else None
    return rc, out, summary


def _tum(path):
    rows = np.loadtxt(path, comments="#", ndmin=2)
    assert rows.shape[1] == 8
    return rows


def _errors(est, gt):
    np.testing.assert_allclose(est[:, 0], gt[:, 0], atol=1e-9)
    e_pos = np.linalg.norm(est[:, 1:4] - gt[:, 1:4], axis=1)
    e_ori = np.degrees((Rotation.from_quat(est[:, 4:8]) * Rotation.from_quat(gt[:, 4:8]).inv()).magnitude())
    return e_pos, e_ori


@needs_data
def test_stereo_klt_from_groundtruth_stays_at_rest(tmp_path, capsys):
    rc, out, summary = _run(tmp_path)
    printed = capsys.readouterr().out
    assert rc == 0, printed
    assert "ATE pos" in printed and "ms/frame" in printed
    assert summary["tracker"] == "TrackKLT" and summary["stereo"] and summary["cameras"] == 2
    assert summary["frames"] == 95 and summary["frames_tracked"] == 95

    est, gt = _tum(out / "estimate.txt"), _tum(out / "groundtruth.txt")
    assert est.shape == (95, 8) and np.all(np.isfinite(est))
    assert np.all(np.diff(est[:, 0]) > 0)
    np.testing.assert_allclose(np.linalg.norm(est[:, 4:8], axis=1), 1.0, atol=1e-9)
    # Ground truth: EuRoC's body (= IMU) state at the image times, q_wxyz -> TUM qx qy qz qw.
    ref = np.loadtxt(DATA / "mav0" / "state_groundtruth_estimate0" / "data.csv", delimiter=",",
                     skiprows=1, max_rows=200)
    k = np.argmin(np.abs(ref[:, 0] * 1e-9 - gt[0, 0]))
    np.testing.assert_allclose(gt[0, 1:4], ref[k, 1:4], atol=1e-6)
    np.testing.assert_allclose(gt[0, 4:8], ref[k, [5, 6, 7, 4]] / np.linalg.norm(ref[k, 4:8]), atol=1e-6)
    # Starts exactly at the truth; the platform is at rest: the estimate must hold within a few cm.
    np.testing.assert_allclose(est[0, 1:8], gt[0, 1:8], atol=1e-6)
    e_pos, e_ori = _errors(est, gt)
    assert e_pos.max() < 0.03, e_pos.max()
    assert e_ori.max() < 1.0, e_ori.max()
    assert summary["ate_pos"] < 0.02 and summary["ate_ori"] < 1.0
    assert summary["ate_align"] == "se3single"   # static: an SE(3) fit is undetermined
    # the initial biases come from the ground-truth columns
    st = np.loadtxt(out / "state_estimate.txt", comments="#", ndmin=2)
    np.testing.assert_allclose(st[0, 11:17], ref[k, 11:17], atol=1e-6)

    with open(out / "timing.csv") as f:
        header = f.readline().strip().split(",")
    timing = np.loadtxt(out / "timing.csv", delimiter=",", skiprows=1, ndmin=2)
    assert header[0] == "timestamp" and "tracking" in header and header[-1] == "total"
    assert timing.shape == (95, len(header))
    col = header.index("tracking")
    assert np.all(timing[:, col] > 0)
    np.testing.assert_allclose(timing[:, -1], timing[:, 1:-1].sum(axis=1), atol=1e-6)
    for name in ("state_estimate.txt", "state_std.txt", "state_groundtruth.txt"):
        rows = np.loadtxt(out / name, comments="#", ndmin=2)
        assert rows.shape[0] == 95 and np.all(np.isfinite(rows)), name
    assert (out / "config" / "estimator_config.yaml").is_file()


@needs_data
def test_mono_window_and_downsampling(tmp_path, capsys, monkeypatch):
    import openvins_py.runs.dataset_run as euroc_runner
    make_tracker = euroc_runner.make_tracker
    slow_s = 0.02

    def slow_tracker(*args, **kwargs):
        tracker = make_tracker(*args, **kwargs)
        feed = tracker.feed_monocular

        def slow_feed(*a, **k):
            time.sleep(slow_s)
            return feed(*a, **k)
        tracker.feed_monocular = slow_feed
        return tracker
    # a front-end known to take >= 20 ms per image: its time must be in the 'tracking' column
    monkeypatch.setattr(euroc_runner, "make_tracker", slow_tracker)
    rc, out, summary = _run(tmp_path, "--set", "max_cameras=1", "--start", "0.5", "--end", "1.5",
                            "--set", "downsample_cameras=true", name="mono")
    assert rc == 0, capsys.readouterr()
    with open(out / "timing.csv") as f:
        col = f.readline().strip().split(",").index("tracking")
    timing = np.loadtxt(out / "timing.csv", delimiter=",", skiprows=1, ndmin=2)
    assert np.all(timing[:, col] >= slow_s)
    assert summary["ms_components"]["tracking"] >= 1e3 * slow_s
    assert summary["ms_per_frame"] >= 1e3 * slow_s
    assert not summary["stereo"] and summary["cameras"] == 1
    est = _tum(out / "estimate.txt")
    assert est.shape[0] == 21   # 0.5 .. 1.5 s after the first image at 20 Hz
    assert est[0, 0] == pytest.approx(1403715273.262142976 + 0.5, abs=1e-3)
    e_pos, _ = _errors(est, _tum(out / "groundtruth.txt"))
    assert e_pos.max() < 0.05
    state = np.loadtxt(out / "state_estimate.txt", comments="#", ndmin=2)
    assert state[0, 18] == 1          # num_cams
    assert state[0, 19] == pytest.approx(458.654 / 2, abs=1.0)   # halved focal length


@needs_data
def test_auto_init_static(tmp_path, capsys):
    if not auto_init_available():
        rc, _, _ = _run(tmp_path, "--init", "auto")
        assert rc == 2 and "cannot initialize itself" in capsys.readouterr().err
        return
    # At rest the static initializer needs the zero-velocity updater (no jerk to wait for).
    rc, out, summary = _run(tmp_path, "--init", "auto", "--set", "try_zupt=true", name="auto")
    assert rc == 0, capsys.readouterr()
    assert 0 < summary["frames"] < 95          # the first init_window_time seconds are waited
    assert summary["ate_pos"] < 0.05 and summary["ate_ori"] < 2.0


def test_missing_folder_is_a_clear_error(tmp_path, capsys):
    missing = tmp_path / "no_such_sequence"
    rc = main([str(CONFIG), str(missing), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2
    assert str(missing / "mav0") in err and "missing folder" in err
    with pytest.raises(EurocError, match="missing folder"):
        open_euroc(missing, load_config(CONFIG))


@needs_data
def test_empty_time_range_is_a_clear_error(tmp_path, capsys):
    rc, _, _ = _run(tmp_path, "--start", "10")
    err = capsys.readouterr().err
    assert rc == 2 and "no image in" in err and "4.700 s of images" in err
    assert issubclass(EurocRunError, ValueError)


def _T(R, p):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def test_groundtruth_moved_into_the_imu_frame(tmp_path):
    """Sensor frame S of the ground truth != IMU: pose and velocity follow T_SI = T_BS^-1 T_BI."""
    rng = np.random.default_rng(3)
    n = 5
    t_ns = (np.arange(n) * 5_000_000 + 10**18).astype(np.int64)
    R_WS = Rotation.random(n, random_state=4)
    q_wxyz = R_WS.as_quat()[:, [3, 0, 1, 2]]
    p, v = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    bg, ba = 0.01 * rng.normal(size=(n, 3)), 0.1 * rng.normal(size=(n, 3))
    gt = EurocGroundTruth(t_ns, p, q_wxyz, v, bg, ba)
    T_BS = _T(Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix(), [0.05, -0.02, 0.1])
    T_BI = _T(Rotation.from_rotvec([-0.3, 0.1, 0.2]).as_matrix(), [-0.1, 0.04, 0.02])
    folder = tmp_path / "state_groundtruth_estimate0"
    folder.mkdir()
    (folder / "sensor.yaml").write_text("%YAML:1.0\nT_BS:\n  cols: 4\n  rows: 4\n  data: "
                                        + str(T_BS.ravel().tolist()) + "\n")
    w_I = rng.normal(size=(n, 3))
    imu = np.column_stack([t_ns * 1e-9, w_I, np.zeros((n, 3))])
    ds = SimpleNamespace(groundtruth=gt, root=tmp_path, imu=imu,
                         imu_sensor={"T_BS": {"rows": 4, "cols": 4, "data": T_BI.ravel().tolist()}})
    states = euroc_truth(ds)
    T_SI = np.linalg.inv(T_BS) @ T_BI
    for k in range(n):
        T_WI = _T(R_WS[k].as_matrix(), p[k]) @ T_SI
        # TUM/Hamilton body-in-world components == JPL q_GtoI components
        q = states[k, 1:5]
        assert min(np.abs(q - Rotation.from_matrix(T_WI[:3, :3]).as_quat()).max(),
                   np.abs(q + Rotation.from_matrix(T_WI[:3, :3]).as_quat()).max()) < 1e-9
        np.testing.assert_allclose(states[k, 5:8], T_WI[:3, 3], atol=1e-12)
        omega_W = R_WS[k].as_matrix() @ T_SI[:3, :3] @ (w_I[k] - T_SI[:3, :3].T @ bg[k])
        lever_W = R_WS[k].as_matrix() @ T_SI[:3, 3]
        np.testing.assert_allclose(states[k, 8:11], v[k] + np.cross(omega_W, lever_W), atol=1e-12)
        np.testing.assert_allclose(states[k, 11:14], T_SI[:3, :3].T @ bg[k], atol=1e-12)
    # identity frames (EuRoC): the columns are taken as they are
    (folder / "sensor.yaml").write_text("T_BS: " + str(np.eye(4).ravel().tolist()) + "\n")
    ds.imu_sensor = {"T_BS": np.eye(4).ravel().tolist()}
    states = euroc_truth(ds)
    np.testing.assert_array_equal(states[:, 5:8], p)
    np.testing.assert_array_equal(states[:, 1:5], q_wxyz[:, [1, 2, 3, 0]])


@needs_data
def test_sequence_without_groundtruth(tmp_path, capsys):
    """A sequence without state_groundtruth_estimate0: no ground-truth start, no ground-truth
    files, no ATE (symlinks to the snippet's sensors, in the test's temporary folder)."""
    mav0 = tmp_path / "seq" / "mav0"
    mav0.mkdir(parents=True)
    for name in ("cam0", "cam1", "imu0"):
        (mav0 / name).symlink_to(DATA / "mav0" / name, target_is_directory=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main([str(CONFIG), str(tmp_path / "seq"), "--out", str(tmp_path / "gt")])
    assert rc == 2 and "needs state_groundtruth_estimate0" in capsys.readouterr().err
    if not auto_init_available():
        return
    out = tmp_path / "auto"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main([str(CONFIG), str(tmp_path / "seq"), "--out", str(out), "--init", "auto",
                   "--set", "try_zupt=true", "--end", "2.6"])
    printed = capsys.readouterr().out
    assert rc == 0 and "ATE" not in printed and "ms/frame" in printed
    est = _tum(out / "estimate.txt")
    assert 3 <= est.shape[0] <= 13 and np.all(np.isfinite(est))
    assert not (out / "groundtruth.txt").exists() and not (out / "state_groundtruth.txt").exists()
    assert np.loadtxt(out / "timing.csv", delimiter=",", skiprows=1, ndmin=2).shape[0] == est.shape[0]
