"""Progress output off a terminal, per-run plots and trajectory metrics."""
import io

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from openvins_py.runs.plots import plot_ate_bars, trajectory_metrics, write_run_plots
from openvins_py.runs.progress import Progress, format_eta


def test_progress_lines_when_not_a_terminal():
    buf = io.StringIO()        # isatty() is False: one line per 10 %
    p = Progress(40, desc="seq", unit="frame", file=buf)
    for k in range(40):
        p.update(1, "waiting: no IMU excitation yet" if k < 15 else "running")
    p.close()
    lines = buf.getvalue().splitlines()
    assert len(lines) == 10, lines
    assert lines[0].startswith("seq:  10% (4/40 frames)") and "waiting: no IMU excitation" in lines[0]
    assert lines[-1].startswith("seq: 100% (40/40 frames)") and lines[-1].endswith("| running")
    assert all("frames/s" in ln and "ETA" in ln for ln in lines)


def test_progress_stopped_early_and_quiet():
    buf = io.StringIO()
    p = Progress(100, desc="x", file=buf)
    for _ in range(5):
        p.update()
    p.close("stopped")
    lines = buf.getvalue().splitlines()   # no 10 % reached: one closing line
    assert len(lines) == 1 and "(5/100 frames)" in lines[0] and lines[0].endswith("| stopped")
    quiet = io.StringIO()
    with Progress(10, file=quiet, quiet=True) as q:
        for _ in range(10):
            q.update()
    assert quiet.getvalue() == ""
    assert format_eta(3725) == "1:02:05" and format_eta(65) == "1:05" and format_eta(None) == "?"


def _write_tum(path, t, p, q_xyzw):
    np.savetxt(path, np.column_stack([t, p, q_xyzw]), fmt="%.9f", header="t x y z qx qy qz qw")


def _run_folder(tmp_path, yaw_deg=30.0, shift=(1.0, -2.0, 0.5), noise=0.0):
    """A run folder: ground truth on a circle, the estimate = truth moved by a yaw and a shift
    (the 4 dofs a VIO cannot observe) plus noise."""
    n = 200
    t = 1000.0 + 0.05 * np.arange(n)
    a = np.linspace(0, 2 * np.pi, n)
    p_gt = np.column_stack([5 * np.cos(a), 5 * np.sin(a), 1 + 0.2 * np.sin(3 * a)])
    R_gt = Rotation.from_euler("zyx", np.column_stack([a + np.pi / 2, 0.1 * np.sin(a), 0.05 * a]))
    Rz = Rotation.from_euler("z", yaw_deg, degrees=True)
    rng = np.random.default_rng(1)
    p_est = Rz.apply(p_gt) + np.asarray(shift) + noise * rng.normal(size=p_gt.shape)
    R_est = Rz * R_gt
    _write_tum(tmp_path / "groundtruth.txt", t, p_gt, R_gt.as_quat())
    _write_tum(tmp_path / "estimate.txt", t, p_est, R_est.as_quat())
    with open(tmp_path / "timing.csv", "w") as f:
        f.write("timestamp,tracking,propagation,total\n")
        for tk in t:
            f.write(f"{tk:.6f},0.004,0.001,0.005\n")
    return p_gt


def test_trajectory_metrics_remove_the_unobservable_dofs(tmp_path):
    p_gt = _run_folder(tmp_path)
    m = trajectory_metrics(tmp_path)
    # yaw + translation only: both alignments recover them exactly (rounding of the %.9f files)
    assert m["ate_posyaw"]["pos"] < 1e-6 and m["ate_se3"]["pos"] < 1e-6
    assert m["ate_posyaw"]["ori"] < 1e-4
    length = np.sum(np.linalg.norm(np.diff(p_gt, axis=0), axis=1))
    assert m["length_m"] == pytest.approx(length, rel=1e-9)
    assert set(m["rpe"]) == {8.0, 16.0, 24.0}          # the circle is ~31.5 m long
    assert all(v["pos"] < 1e-6 for v in m["rpe"].values())
    # a roll offset is not a VIO gauge: posyaw keeps it, SE(3) removes it
    est = np.loadtxt(tmp_path / "estimate.txt")
    R = Rotation.from_euler("x", 5, degrees=True)
    est[:, 4:8] = (R * Rotation.from_quat(est[:, 4:8])).as_quat()
    est[:, 1:4] = R.apply(est[:, 1:4])
    np.savetxt(tmp_path / "estimate.txt", est, fmt="%.9f")
    m = trajectory_metrics(tmp_path)
    assert m["ate_posyaw"]["ori"] > 4.0 and m["ate_se3"]["ori"] < 1e-3


def test_run_plots_are_written(tmp_path):
    _run_folder(tmp_path, noise=0.01)
    paths = write_run_plots(tmp_path)
    names = sorted(p.name for p in paths)
    assert names == ["error_ori.png", "error_pos.png", "timing.png", "trajectory.png"]
    for p in paths:
        assert p.parent == tmp_path / "plots" and p.stat().st_size > 5000
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bar = plot_ate_bars([("V1_01_easy", 0.5, 0.05), ("MH_01_easy", 1.2, 0.1),
                         ("V2_01_easy", None, None)], tmp_path / "plots")
    assert bar.name == "ate.png" and bar.is_file()
    assert plot_ate_bars([], tmp_path / "plots2") is None
