"""Every bad input is refused with exit status 2 and one line naming the file, line and key.

The tools run in-process (``main(argv)`` with capsys): a bad input must be refused before any
estimation starts, so each case takes well under a second.
"""
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from openvins_py.cli import run_recording, run_simulation

REPO = Path(__file__).resolve().parents[2]
SIM_CONFIG = REPO / "configs" / "sim_default"
TRAJ = REPO / "data" / "trajectories" / "handheld_walk.txt"


def _copy_config(tmp_path, name="cfg"):
    dst = tmp_path / name
    shutil.copytree(SIM_CONFIG, dst)
    return dst


def _line_of(path, fragment):
    for i, line in enumerate(Path(path).read_text().splitlines(), start=1):
        if fragment in line:
            return i
    raise AssertionError(f"{fragment!r} not in {path}")


def _replace(path, old, new):
    text = Path(path).read_text()
    assert old in text, (old, path)
    Path(path).write_text(text.replace(old, new, 1))


def _refused(capsys, rc, path, line, key=None):
    """Exit 2, one stderr line naming the file and line (and key), no traceback."""
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert str(path) in lines[0], err
    assert re.search(rf"(line {line}\b|:{line}:)", lines[0]), err
    if key is not None:
        assert key in lines[0], err
    return lines[0]


def _sim(cfg, tmp_path, *extra):
    return run_simulation.main([str(cfg / "estimator_config.yaml"), "--out", str(tmp_path / "out"),
                                "--init", "groundtruth", "--duration", "2", *extra])


# ------------------------------------------------------------------------- config and Kalibr
T_IMU_CAM_P = "-0.0216401454975]"


@pytest.mark.parametrize("file, old, new, key", [
    # a translation of T_imu_cam that is not finite
    # (a matrix error names the line of its key)
    ("kalibr_imucam_chain.yaml", T_IMU_CAM_P, ".inf]", "T_imu_cam:"),
    # a focal length no camera has (relative to the 752x480 image)
    ("kalibr_imucam_chain.yaml", "intrinsics: [458.654,", "intrinsics: [1e300,", "intrinsics"),
    ("kalibr_imucam_chain.yaml", "timeshift_cam_imu: 0.0", "timeshift_cam_imu: .nan", "timeshift_cam_imu"),
    ("kalibr_imucam_chain.yaml", "distortion_coeffs: [-0.28340811,", "distortion_coeffs: [.nan,",
     "distortion_coeffs"),
    ("kalibr_imu_chain.yaml", "accelerometer_noise_density:", "accelerometer_noise_density: .inf #", 
     "accelerometer_noise_density"),
    # .inf passes a "> 0" test: every number must also be finite
    ("estimator_config.yaml", "up_msckf_chi2_multipler:", "up_msckf_chi2_multipler: .inf #",
     "up_msckf_chi2_multipler"),
    ("estimator_config.yaml", "gravity_mag:", "gravity_mag: .nan #", "gravity_mag"),
])
def test_bad_config_value_is_refused(tmp_path, capsys, file, old, new, key):
    cfg = _copy_config(tmp_path)
    path = cfg / file
    _replace(path, old, new)
    line = _line_of(path, key if key.endswith(":") else new.split("#")[0].strip())
    key = key.rstrip(":")
    rc = _sim(cfg, tmp_path)
    _refused(capsys, rc, path, line, key)
    # summary.json is written on this exit path too, with the error
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == 2 and key in summary["error"]


def test_new_imu_range_keys_are_checked(tmp_path, capsys):
    cfg = _copy_config(tmp_path)
    rc = _sim(cfg, tmp_path, "--set", "imu_max_gyro=-1")
    err = capsys.readouterr().err
    assert rc == 2 and "imu_max_gyro" in err and "overrides" in err


def test_bad_set_argument(tmp_path, capsys):
    cfg = _copy_config(tmp_path)
    rc = _sim(cfg, tmp_path, "--set", "max_clones")
    err = capsys.readouterr().err
    assert rc == 2 and "--set expects KEY=VALUE" in err and "Traceback" not in err


# ------------------------------------------------------------------------- --traj
def _traj(tmp_path, rows):
    path = tmp_path / "traj.txt"
    path.write_text("# timestamp tx ty tz qx qy qz qw\n" + "".join(r + "\n" for r in rows))
    return path


GOOD = [f"{t:.1f} {t:.1f} 0 0 0 0 0 1" for t in range(6)]


@pytest.mark.parametrize("bad_row, index, what", [
    ("2.0 nan 0 0 0 0 0 1", 2, "NaN"),
    ("1.0 2.0 0 0 0 0 0 1", 2, "duplicated"),
    ("0.5 2.0 0 0 0 0 0 1", 2, "non-monotonic"),
    ("2.0 2.0 0 0 0 0 0 3", 2, "quaternion norm"),
    ("2.0 1e9 0 0 0 0 0 1", 2, "from the origin"),
])
def test_bad_trajectory_is_refused(tmp_path, capsys, bad_row, index, what):
    rows = list(GOOD)
    rows[index] = bad_row
    path = _traj(tmp_path, rows)
    rc = _sim(SIM_CONFIG, tmp_path, "--traj", str(path))
    msg = _refused(capsys, rc, path, index + 2)   # + the header line, 1-based
    assert what in msg


def test_empty_trajectory_is_refused(tmp_path, capsys):
    path = _traj(tmp_path, [])
    rc = _sim(SIM_CONFIG, tmp_path, "--traj", str(path))
    err = capsys.readouterr().err
    assert rc == 2 and str(path) in err and "0 pose(s)" in err and "Traceback" not in err


# ------------------------------------------------------------------------- recordings
@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A 3 s recording exported by the simulator (no estimation)."""
    root = tmp_path_factory.mktemp("rec")
    rc = run_simulation.main([str(SIM_CONFIG / "estimator_config.yaml"), "--traj", str(TRAJ),
                              "--duration", "3", "--export", str(root / "rec"), "--no-estimate"])
    assert rc == 0
    return root / "rec"


def _rec_copy(recording, tmp_path):
    dst = tmp_path / "rec"
    shutil.copytree(recording, dst)
    return dst


def _run_rec(rec, tmp_path):
    return run_recording.main([str(rec / "config" / "estimator_config.yaml"), str(rec),
                               "--out", str(tmp_path / "out")])


def test_accelerometer_sample_of_1e30_is_refused(recording, tmp_path, capsys):
    rec = _rec_copy(recording, tmp_path)
    csv = rec / "imu.csv"
    lines = csv.read_text().splitlines()
    k = 100
    parts = lines[k].split(",")
    parts[5] = "1e30"
    lines[k] = ",".join(parts)
    csv.write_text("\n".join(lines) + "\n")
    msg = _refused(capsys, _run_rec(rec, tmp_path), csv, k + 1)
    assert "imu_max_accel" in msg


def test_gyro_beyond_the_configured_range_is_refused(recording, tmp_path, capsys):
    rec = _rec_copy(recording, tmp_path)
    csv = rec / "imu.csv"
    lines = csv.read_text().splitlines()
    parts = lines[50].split(",")
    parts[1] = "3.0"   # a plausible 3 rad/s, beyond a configured 2 rad/s gyro
    lines[50] = ",".join(parts)
    csv.write_text("\n".join(lines) + "\n")
    rc = run_recording.main([str(rec / "config" / "estimator_config.yaml"), str(rec),
                             "--out", str(tmp_path / "out"), "--set", "imu_max_gyro=2.0"])
    msg = _refused(capsys, rc, csv, 51)
    assert "imu_max_gyro = 2" in msg


@pytest.mark.parametrize("content", ["", "#timestamp [ns],feature_id,u [px],v [px]\n"])
def test_header_only_or_empty_tracks_are_refused(recording, tmp_path, capsys, content):
    rec = _rec_copy(recording, tmp_path)
    (rec / "tracks_cam0.csv").write_text(content)
    rc = _run_rec(rec, tmp_path)
    err = capsys.readouterr().err
    assert rc == 2 and str(rec / "tracks_cam0.csv") in err and "no track rows" in err
    assert "Traceback" not in err


def test_track_pixel_outside_the_image_is_refused(recording, tmp_path, capsys):
    rec = _rec_copy(recording, tmp_path)
    csv = rec / "tracks_cam0.csv"
    lines = csv.read_text().splitlines()
    parts = lines[30].split(",")
    parts[2] = "1e30"
    lines[30] = ",".join(parts)
    csv.write_text("\n".join(lines) + "\n")
    msg = _refused(capsys, _run_rec(rec, tmp_path), csv, 31)
    assert "outside the 752x480 image" in msg


def test_recording_calibration_out_of_range_is_refused(recording, tmp_path, capsys):
    rec = _rec_copy(recording, tmp_path)
    path = rec / "calibration_perturbed.yaml"
    text = path.read_text()
    text = re.sub(r"timeshift_cam_imu: [^\n]+", "timeshift_cam_imu: .nan", text, count=1)
    path.write_text(text)
    rc = _run_rec(rec, tmp_path)
    err = capsys.readouterr().err
    assert rc == 2 and str(path) in err and "timeshift_cam_imu" in err and "Traceback" not in err


def test_debug_shows_the_traceback(tmp_path):
    cfg = _copy_config(tmp_path)
    _replace(cfg / "estimator_config.yaml", "gravity_mag:", "gravity_mag: .nan #")
    from openvins_py.core.config import ConfigError
    with pytest.raises(ConfigError):
        _sim(cfg, tmp_path, "--debug")


def test_internal_error_is_one_line_with_status_1(tmp_path, capsys, monkeypatch):
    import openvins_py.cli.run_simulation as rs

    def boom(*a, **k):
        raise RuntimeError("an internal fault")
    monkeypatch.setattr(rs, "build_simulation", boom)
    rc = _sim(SIM_CONFIG, tmp_path)
    err = capsys.readouterr().err
    assert rc == 1 and "internal error: RuntimeError: an internal fault" in err and "Traceback" not in err
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["status"] == 1


def test_euroc_and_eval_tools_refuse_with_status_2(tmp_path, capsys):
    from openvins_py.cli import run_euroc
    from openvins_py.eval.cli import error_singlerun
    rc = run_euroc.main([str(REPO / "configs" / "euroc_mav"), str(tmp_path / "nowhere"),
                         "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and "nowhere" in err and "Traceback" not in err
    bad = tmp_path / "est.txt"
    bad.write_text("0 0 0 0 0 0 0 1\n1 nan 0 0 0 0 0 1\n")
    rc = error_singlerun(["posyaw", str(bad), str(bad)])
    err = capsys.readouterr().err
    assert rc == 2 and str(bad) in err and "Traceback" not in err


def test_experiment_tool_refuses_with_status_2(tmp_path, capsys):
    from openvins_py.experiments.cli import main
    exp = tmp_path / "exp.yaml"
    exp.write_text("name: x\noutput: out\nalgorithms: {a: {config: nowhere.yaml}}\n"
                   "datasets: {d: {type: simulation, traj: nowhere.txt}}\n")
    rc = main([str(exp)])
    err = capsys.readouterr().err
    assert rc == 2 and str(exp) in err and "Traceback" not in err


def test_numbers_written_are_finite_when_inputs_pass(recording):
    """The loader's ranges hold for a real export (the checks refuse only bad data)."""
    from openvins_py.datasets.recording import load_recording
    rec = load_recording(recording)
    assert np.isfinite(rec.imu_a).all() and len(rec.tracks[0]) > 10


def test_set_values_are_read_as_the_config_files_read_them():
    """``--set`` values follow the config files' YAML rule: ``1e9`` (no dot) is a number, as
    OpenCV reads it (plain YAML 1.1 would give the string '1e9' and refuse the key)."""
    from openvins_py.cli.common import parse_overrides
    got = parse_overrides(["a=1e9", "b=-2.5e-3", "c=true", "d=[1, 2]", "e=fej"])
    assert got == {"a": 1e9, "b": -2.5e-3, "c": True, "d": [1, 2], "e": "fej"}
    assert isinstance(got["a"], float)
