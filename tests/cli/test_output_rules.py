"""Output rules: no number is written for a time the filter is not at, a run's folder holds only
its own files, summary.json on every exit path, clean interrupts, byte-identical reruns."""
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from openvins_py.cli import run_simulation
from openvins_py.datasets.recording import load_recording
from openvins_py.runs.run_loop import run_stream
from openvins_py.runs.simulation_run import build_simulation, run_estimator_on_simulation
from openvins_py.runs.streams import merge_stream, ns_time
from openvins_py.runs.writers import RunWriter, clear_run_outputs
from openvins_py.utils.cli_guard import run_guarded

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "sim_default" / "estimator_config.yaml"
TRAJ = REPO / "data" / "trajectories" / "handheld_walk.txt"


def _rows(path):
    return np.loadtxt(path, comments="#", ndmin=2)


# ------------------------------------------------------------------------- IMU coverage
def test_frames_outside_the_imu_are_not_written(tmp_path, caplog):
    """The IMU starts 1.5 s after the first frame and ends 1 s before the last: the frames
    'not newer than the state' and those past the last reading are not written."""
    est, sim = build_simulation(str(CONFIG), str(TRAJ), seed=2, duration=6.0)
    t, w, a = sim.generate_imu()
    t = ns_time(t)
    keep = (t >= t[0] + 1.5) & (t <= t[-1] - 1.0)
    t, w, a = t[keep], w[keep], a[keep]

    def frames():
        for k in range(sim.num_frames):
            tc, _, per_cam = sim.camera_frame(k)
            yield float(ns_time(tc)), [0], [np.column_stack([ids.astype(float), uv]) for ids, uv in per_cam]

    with caplog.at_level(logging.WARNING, logger="openvins_py"):
        summary = run_stream(est, merge_stream(t, w, a, frames(), est.calib_camimu_dt), sim.get_state,
                             (sim.true_calib_dt, sim.true_cameras), str(tmp_path),
                             init_state=sim.get_state(float(t[0])))
    assert summary.error == ""
    est_rows = _rows(tmp_path / "estimate.txt")
    assert est_rows.shape[0] == summary.frames > 20
    # every row at a time the IMU covers (writer times are IMU-clock), strictly increasing
    assert est_rows[0, 0] >= t[0] - 1e-9 and est_rows[-1, 0] <= t[-1] + 1e-9
    assert np.all(np.diff(est_rows[:, 0]) > 0)
    for name in ("state_estimate.txt", "state_std.txt", "groundtruth.txt", "timing.csv"):
        n = sum(1 for ln in (tmp_path / name).read_text().splitlines() if ln and not ln.startswith(("#", "timestamp")))
        assert n == summary.frames, name
    # the true pose at each written time: a skipped frame would carry the pose of another time
    gt_rows = _rows(tmp_path / "groundtruth.txt")
    assert np.abs(est_rows[:, 1:4] - gt_rows[:, 1:4]).max() < 0.2
    assert summary.extra["frames_without_imu"] >= 9   # 1 s at 10 Hz past the last reading
    assert "not estimated, not written" in caplog.text and "skipped" in caplog.text


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    root = tmp_path_factory.mktemp("rec")
    rc = run_simulation.main([str(CONFIG), "--traj", str(TRAJ), "--duration", "3",
                              "--export", str(root / "rec"), "--no-estimate"])
    assert rc == 0
    return root / "rec"


def test_recording_whose_imu_starts_late_is_trimmed_with_a_warning(recording, tmp_path, caplog):
    rec = tmp_path / "rec"
    shutil.copytree(recording, rec)
    lines = (rec / "imu.csv").read_text().splitlines()
    (rec / "imu.csv").write_text("\n".join([lines[0]] + lines[1 + 400:]) + "\n")   # 1 s at 400 Hz
    with caplog.at_level(logging.WARNING, logger="openvins_py"):
        r = load_recording(rec)
    full = load_recording(recording)
    assert len(r.tracks[0]) == len(full.tracks[0]) - 10   # 1 s of 10 Hz frames
    assert r.tracks[0].times[0] + r.calib_true_dt >= r.imu_t[0] - 1e-9
    assert "10 frame(s)" in caplog.text and "before the first IMU reading" in caplog.text
    assert "dropped" in caplog.text


def test_recording_without_overlap_is_refused(recording, tmp_path):
    from openvins_py.datasets.recording import RecordingError
    rec = tmp_path / "rec"
    shutil.copytree(recording, rec)
    lines = (rec / "imu.csv").read_text().splitlines()
    shifted = [lines[0]] + [str(int(ln.split(",")[0]) + 10 ** 11) + ln[ln.index(","):] for ln in lines[1:]]
    (rec / "imu.csv").write_text("\n".join(shifted) + "\n")
    with pytest.raises(RecordingError, match=r"tracks_cam0\.csv: no frame lies within the IMU readings"):
        load_recording(rec)


# ------------------------------------------------------------------------- the folder's files
def test_writer_removes_an_earlier_runs_files(tmp_path):
    for name in ("groundtruth.txt", "state_groundtruth.txt", "estimate.txt"):
        (tmp_path / name).write_text("stale\n")
    (tmp_path / "notes.txt").write_text("mine\n")
    with RunWriter(str(tmp_path), 1, ["tracking"], with_groundtruth=False):
        pass
    assert not (tmp_path / "groundtruth.txt").exists() and not (tmp_path / "state_groundtruth.txt").exists()
    assert (tmp_path / "estimate.txt").read_text().startswith("#")
    assert (tmp_path / "notes.txt").read_text() == "mine\n"   # not a run file: kept
    (tmp_path / "config").mkdir()
    (tmp_path / "config" / "estimator_config.yaml").write_text("old: 1\n")
    (tmp_path / "summary.json").write_text("{}")
    removed = clear_run_outputs(str(tmp_path))
    assert (tmp_path / "notes.txt").exists() and not (tmp_path / "summary.json").exists()
    assert not (tmp_path / "config" / "estimator_config.yaml").exists() and len(removed) >= 3


def test_export_removes_an_earlier_recordings_files(recording, tmp_path):
    exp = tmp_path / "exp"
    shutil.copytree(recording, exp)
    shutil.copy(exp / "tracks_cam0.csv", exp / "tracks_cam1.csv")   # a stereo export before
    (exp / "README.txt").write_text("mine\n")
    rc = run_simulation.main([str(CONFIG), "--traj", str(TRAJ), "--duration", "2", "--export", str(exp),
                              "--no-estimate"])
    assert rc == 0 and not (exp / "tracks_cam1.csv").exists() and (exp / "README.txt").exists()
    assert load_recording(exp).num_cameras == 1


def test_summary_json_on_success_and_json_agree(tmp_path, capsys):
    out, js = tmp_path / "out", tmp_path / "s.json"
    (out).mkdir()
    (out / "groundtruth.txt").write_text("stale\n")
    rc = run_simulation.main([str(CONFIG), "--duration", "3", "--out", str(out), "--init", "groundtruth",
                              "--json", str(js)])
    assert rc == 0
    a, b = json.loads((out / "summary.json").read_text()), json.loads(js.read_text())
    assert a == b and a["status"] == 0 and a["error"] == "" and a["frames"] > 10
    assert _rows(out / "groundtruth.txt").shape[0] == a["frames"]


# ------------------------------------------------------------------------- interrupts
@pytest.mark.parametrize("sig, status, word", [(signal.SIGINT, 130, "SIGINT"), (signal.SIGTERM, 143, "SIGTERM")])
def test_signals_give_one_line_and_their_status(capsys, sig, status, word):
    written = {}

    def body(argv):
        os.kill(os.getpid(), sig)
        time.sleep(5)   # the signal arrives before this ends
        return 0
    rc = run_guarded("tool", body, [], on_exit=lambda s, e: written.update(status=s, error=e))
    err = capsys.readouterr().err
    assert rc == status and err.count("\n") == 1 and word in err and "Traceback" not in err
    assert written == {"status": status, "error": f"{'interrupted' if status == 130 else 'terminated'} ({word})"}


def test_sigint_during_a_run_flushes_and_exits_130(tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, str(REPO / "scripts" / "run_simulation.py"), str(CONFIG), "--duration", "60",
           "--init", "groundtruth", "--out", str(out)]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.time() + 240
        est = out / "estimate.txt"
        while time.time() < deadline and proc.poll() is None:
            if est.is_file() and est.read_text().count("\n") > 20:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted (SIGINT)" in err and "Traceback" not in err and "KeyboardInterrupt" not in err
    rows = _rows(out / "estimate.txt")             # every row complete (flushed row by row)
    assert rows.shape[1] == 8 and rows.shape[0] >= 20   # header + 20 rows seen before the signal
    assert json.loads((out / "summary.json").read_text())["status"] == 130


# ------------------------------------------------------------------------- determinism
def _dynamic_run(out):
    # a tiny MLE time budget: ignored unless init_dyn_mle_time_budget, so it cannot matter;
    # no scale gate, so that the first full window initializes in this short run
    est, sim = build_simulation(str(CONFIG), str(TRAJ), seed=4, duration=8.0,
                                overrides={"init_dyn_mle_max_time": 1e-4,
                                           "init_dyn_max_scale_std": 0.0})
    summary = run_estimator_on_simulation(est, sim, str(out), init="dynamic")
    assert summary.error == "" and summary.frames > 20 and summary.extra.get("init_method") == "dynamic"
    mle = summary.extra["vio"].init_result.linear_result["mle"]
    # bounded by iterations: with the 1e-4 s wall-clock budget it would stop on "max_time"
    assert mle["status"] != "max_time" and mle["iterations"] >= 1, mle
    return mle


def test_outputs_are_byte_identical_under_load(tmp_path):
    mle_a = _dynamic_run(tmp_path / "a")
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        mle_b = _dynamic_run(tmp_path / "b")
    finally:
        busy.kill()
        busy.wait()
    assert mle_a["iterations"] == mle_b["iterations"] and mle_a["cost"] == mle_b["cost"]
    # timing.csv holds wall-clock measurements; every estimated number must be identical
    for name in ("estimate.txt", "groundtruth.txt", "state_estimate.txt", "state_std.txt",
                 "state_groundtruth.txt"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # the swallowed one
def test_a_sigint_swallowed_by_a_finalizer_still_ends_the_run(capsys):
    """Python drops an exception raised inside ``__del__``: a Ctrl-C landing there (seen in
    llvmlite's finalizers during compilation) must still stop the run with status 130."""
    import gc
    import os as _os
    import signal as _signal
    from openvins_py.utils import cli_guard

    class Finalized:
        def __del__(self):
            _os.kill(_os.getpid(), _signal.SIGINT)   # the handler raises here: swallowed
            for _ in range(10000):                   # give the handler a bytecode boundary
                pass

    def body(argv):
        Finalized()
        gc.collect()
        return 0
    rc = cli_guard.run_guarded("tool", body, [])
    err = capsys.readouterr().err
    assert rc == 130 and "interrupted (SIGINT)" in err
    assert cli_guard._pending is None                 # nothing leaks into the next run
