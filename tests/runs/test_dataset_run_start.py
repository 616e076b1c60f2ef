"""run_euroc --init auto on the snippet without ZUPT: it waits for a take-off that never comes,
says why while it waits (progress lines off a terminal) and ends with a clear message, exit 1."""
import warnings
from pathlib import Path

import pytest

from openvins_py.cli.run_euroc import main

REPO = Path(__file__).resolve().parents[2]
DATA = REPO.parent / "shared" / "data" / "euroc_micro"
CONFIG = REPO / "configs" / "euroc_mav" / "estimator_config.yaml"
needs_data = pytest.mark.skipif(not (DATA / "mav0").is_dir(), reason="workspace EuRoC snippet not available")


@needs_data
def test_never_initialized_run_says_why_and_exits_1(tmp_path, capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main([str(CONFIG), str(DATA), "--out", str(tmp_path / "o"), "--init", "auto",
                   "--set", "max_cameras=1", "--end", "2.5"])
    cap = capsys.readouterr()
    assert rc == 1
    assert "never initialized over 51 frames" in cap.err
    assert "no IMU excitation yet" in cap.err and "init_imu_thresh" in cap.err
    progress = [ln for ln in cap.err.splitlines() if ln.startswith("euroc_micro:")]
    assert len(progress) == 10, cap.err             # one line per 10 % (stderr is not a terminal)
    assert progress[-1].startswith("euroc_micro: 100% (51/51 frames)")
    assert all("waiting:" in ln and "ETA" in ln for ln in progress)
    assert "nan" not in cap.out                      # no figures for a run that never started


@needs_data
def test_quiet_run_prints_no_progress(tmp_path, capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main([str(CONFIG), str(DATA), "--out", str(tmp_path / "q"), "--quiet",
                   "--set", "max_cameras=1", "--end", "0.5"])
    cap = capsys.readouterr()
    assert rc == 0 and "ATE pos" in cap.out
    assert not any(ln.startswith("euroc_micro:") for ln in cap.err.splitlines())
