"""make euroc-table: sequences found by name, one missing, one failing, the table still built."""
import json
from pathlib import Path

import pytest

from openvins_py.experiments.euroc_table import EUROC_SEQUENCES, bag_groundtruth, find_sequences, main

REPO = Path(__file__).resolve().parents[2]
DATA = REPO.parent / "shared" / "data" / "euroc_micro"
needs_data = pytest.mark.skipif(not (DATA / "mav0").is_dir(), reason="workspace EuRoC snippet not available")


def _fake_root(tmp_path):
    root = tmp_path / "euroc"
    good = root / "V1_01_easy" / "mav0"           # the snippet under its published name
    good.mkdir(parents=True)
    for name in ("cam0", "cam1", "imu0", "state_groundtruth_estimate0"):
        (good / name).symlink_to(DATA / "mav0" / name, target_is_directory=True)
    bad = root / "nested" / "MH_01_easy" / "mav0"  # found one level down; no camera: fails
    bad.mkdir(parents=True)
    (bad / "imu0").symlink_to(DATA / "mav0" / "imu0", target_is_directory=True)
    (root / "not_a_sequence").mkdir()
    return root


def test_find_sequences_by_published_name(tmp_path):
    root = tmp_path / "r"
    (root / "V2_01_easy" / "V2_01_easy" / "mav0").mkdir(parents=True)
    (root / "MH_03_medium" / "mav0").mkdir(parents=True)
    (root / "V1_02_medium").mkdir(parents=True)            # no mav0: not a sequence
    (root / "bags").mkdir()
    (root / "bags" / "MH_05_difficult.bag").write_bytes(b"")   # a bag (ROS1 file)
    (root / "bags" / "MH_05_difficult.csv").write_text("#t\n")
    (root / "V2_02_medium").mkdir()
    (root / "V2_02_medium" / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    found, missing = find_sequences(root)
    assert set(found) == {"V2_01_easy", "MH_03_medium", "MH_05_difficult", "V2_02_medium"}
    assert bag_groundtruth(found["MH_05_difficult"]).endswith("bags/MH_05_difficult.csv")
    assert bag_groundtruth(found["V2_02_medium"]) is None
    assert found["V2_01_easy"].endswith("V2_01_easy/V2_01_easy")
    assert "V1_02_medium" in missing and len(found) + len(missing) == len(EUROC_SEQUENCES)


@needs_data
def test_table_with_a_failing_and_missing_sequences(tmp_path, capsys):
    root = _fake_root(tmp_path)
    out = tmp_path / "table"
    rc = main([str(root), "--mode", "mono", "--init", "groundtruth", "--workers", "1",
               "--out", str(out), "--quiet"])
    printed = capsys.readouterr().out
    assert rc == 1, printed                              # one sequence failed, the table is there
    table = json.loads((out / "table.json").read_text())
    rows = {r["sequence"]: r for r in table["rows"]}
    assert set(rows) == {"V1_01_easy", "MH_01_easy"}
    ok, bad = rows["V1_01_easy"], rows["MH_01_easy"]
    assert ok["status"] == "ok" and bad["status"] == "failed"
    assert "cam0" in bad["error"]
    assert 0 < ok["ate_posyaw"]["pos"] < 0.5 and 0 < ok["ate_se3"]["pos"] < 0.5
    assert ok["ms_per_frame"] > 0 and ok["rpe"] == {}   # a static snippet: no 8 m segment
    assert set(table["not_found"]) == set(EUROC_SEQUENCES) - {"V1_01_easy", "MH_01_easy"}
    md = (out / "table.md").read_text()
    assert "| V1_01_easy |" in md and "FAILED" in md and "Not found: MH_02_easy" in md
    # the published OpenVINS figure beside ours, from the data file that names its source
    assert ok["published"] == {"ate_ori_deg": 0.699, "ate_pos_m": 0.058}
    assert bad["published"] is None and "ov_eval error_comparison" in table["published_source"]
    assert "| 0.699 / 0.058 |" in md and "Published figures: OpenVINS documentation" in md
    tex = (out / "table.tex").read_text()
    assert r"V1\_01\_easy" in tex and r"\end{tabular}" in tex
    assert (out / "plots" / "ate.png").is_file()
    run = out / "runs" / "openvins_py" / "V1_01_easy" / "run0"
    assert (run / "plots" / "trajectory.png").is_file() and (run / "plots" / "timing.png").is_file()
    assert "not found under" in printed and "V2_03_difficult" in printed
