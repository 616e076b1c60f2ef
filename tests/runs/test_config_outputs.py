"""The output keys of an OpenVINS config act (issue 17 item 3): ``record_timing_information`` /
``record_timing_filepath`` write OpenVINS's timing CSV there, ``save_total_state`` /
``filepath_est`` / ``filepath_std`` / ``filepath_gt`` write the full-state files there, and the
run owns those files like its --out files (no stale content, no stale ground truth)."""
import logging
from pathlib import Path

import numpy as np
import pytest

from openvins_py.cli import run_simulation
from openvins_py.core.config import VioManagerOptions
from openvins_py.eval.loaders import load_timing
from openvins_py.runs.run_loop import apply_verbosity
from openvins_py.runs.writers import RunWriter, config_output_paths

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "sim_default" / "estimator_config.yaml"
OV_COLUMNS = ["tracking", "propagation", "msckf update", "slam update", "slam delayed", "re-tri & marg",
              "total"]


def test_simulation_writes_the_config_output_files(tmp_path):
    out, ext = tmp_path / "out", tmp_path / "ext" / "deeper"   # folders created by the run
    ext.mkdir(parents=True)
    paths = {"filepath_est": ext / "est.txt", "filepath_std": ext / "std.txt",
             "filepath_gt": ext / "gt.txt", "record_timing_filepath": ext / "timing.txt"}
    for p in paths.values():
        p.write_text("stale 1 2 3\n" * 500)   # longer than the new files: truncated, not kept
    sets = ["save_total_state=true", "record_timing_information=true", "max_slam=10"]
    sets += [f"{k}={v}" for k, v in paths.items()]
    argv = [str(CONFIG), "--duration", "3", "--out", str(out), "--init", "groundtruth", "--quiet"]
    for s in sets:
        argv += ["--set", s]
    assert run_simulation.main(argv) == 0
    for key, name in (("filepath_est", "state_estimate.txt"), ("filepath_std", "state_std.txt"),
                      ("filepath_gt", "state_groundtruth.txt")):
        assert paths[key].read_bytes() == (out / name).read_bytes()
    assert "stale" not in paths["record_timing_filepath"].read_text()
    assert paths["record_timing_filepath"].read_text().startswith("# timestamp (sec),tracking,propagation,")
    ov, ours = load_timing(paths["record_timing_filepath"]), load_timing(out / "timing.csv")
    assert ov.names == OV_COLUMNS
    np.testing.assert_array_equal(ov.timestamps, ours.timestamps)
    # the same seconds, printed with 9 decimals in both files: totals agree to the last digit
    np.testing.assert_allclose(ov.values[:, -1], ours.values[:, -1], rtol=0, atol=2e-9)
    col = ours.names.index("msckf_update")
    np.testing.assert_allclose(ov.values[:, 2], ours.values[:, col], rtol=0, atol=2e-9)


def test_without_groundtruth_the_gt_file_is_removed_and_slam_columns_follow(tmp_path):
    gt, est, tim = tmp_path / "gt.txt", tmp_path / "est.txt", tmp_path / "t.csv"
    gt.write_text("stale\n")
    extra = {"state_groundtruth": str(gt), "state_estimate": str(est), "ov_timing": str(tim)}
    with RunWriter(str(tmp_path / "out"), 1, ["tracking", "zupt"], with_groundtruth=False,
                   extra_paths=extra, with_slam=False) as w:
        w.write_full_state("state_estimate", 1.0, np.arange(3.0))
        w.write_timing(1.0, {"tracking": 0.25, "zupt": 0.5})
    assert not gt.exists()   # an earlier run's truth is never left beside this run's estimate
    assert est.read_text().splitlines()[1] == "1.000000000 0.000000000 1.000000000 2.000000000"
    lines = tim.read_text().splitlines()
    assert lines[0] == "# timestamp (sec),tracking,propagation,msckf update,re-tri & marg,total"
    assert lines[1] == "1.000000000,0.250000000,0.000000000,0.000000000,0.000000000,0.750000000"


def test_paths_resolve_against_the_config_folder_and_only_when_enabled(tmp_path):
    o = VioManagerOptions()
    o.config_path = str(tmp_path / "cfg" / "estimator_config.yaml")
    o.filepath_est, o.filepath_std, o.filepath_gt = "a/est.txt", "/abs/std.txt", "gt.txt"
    o.record_timing_filepath = "../t.csv"
    assert config_output_paths(o) == {}
    o.save_total_state = o.record_timing_information = True
    assert config_output_paths(o) == {"ov_timing": str(tmp_path / "t.csv"),
                                      "state_estimate": str(tmp_path / "cfg" / "a" / "est.txt"),
                                      "state_std": "/abs/std.txt",
                                      "state_groundtruth": str(tmp_path / "cfg" / "gt.txt")}


def test_a_run_stopped_before_the_estimator_leaves_no_config_named_file(tmp_path, capsys):
    est, tim = tmp_path / "est.txt", tmp_path / "t.csv"
    est.write_text("stale\n")
    tim.write_text("stale\n")
    argv = [str(CONFIG), "--duration", "3", "--out", str(tmp_path / "out"), "--quiet",
            "--traj", str(tmp_path / "missing_trajectory.txt"),   # refused after the config is read
            "--set", "save_total_state=true", "--set", f"filepath_est={est}",
            "--set", f"filepath_std={tmp_path / 's.txt'}", "--set", f"filepath_gt={tmp_path / 'g.txt'}",
            "--set", "record_timing_information=true", "--set", f"record_timing_filepath={tim}"]
    assert run_simulation.main(argv) == 2
    assert not est.exists() and not tim.exists()


@pytest.mark.parametrize("verbosity, level", [("SILENT", 100), ("WARNING", logging.WARNING), ("ALL", 1)])
def test_verbosity_sets_the_log_level(verbosity, level, monkeypatch):
    logger = logging.getLogger("openvins_py")
    monkeypatch.setattr(logger, "level", logger.level)   # restored after the test
    monkeypatch.setattr(logging.getLogger(), "level", logging.INFO)
    apply_verbosity(verbosity)
    assert logger.level == level
    logging.getLogger().level = logging.DEBUG   # --verbose: everything is shown
    apply_verbosity(verbosity)
    assert logger.level == min(level, logging.DEBUG)
