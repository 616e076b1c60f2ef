"""Measurement recordings: write/read round trip and rejection of malformed files."""
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from openvins_py.datasets.recording import (RecordingError, load_recording, parse_calibration_yaml,
                                            write_recording)
from openvins_py.utils.sensor_calib import CameraCalib

REPO = Path(__file__).resolve().parents[2]


def _camera(k, model="radtan"):
    q = Rotation.from_rotvec([0.1 * k, -0.2, 1.5]).as_quat()
    return CameraCalib(cam_id=k, model=model, intrinsics=np.array([400.0 + k, 401.0, 320.5, 240.25]),
                       distortion=np.array([-0.1, 0.01, 1e-4, -2e-4]), resolution=(640, 480),
                       q_ItoC=q, p_IinC=np.array([0.05 * k, -0.01, 0.02]))


def _write_small(folder, n_imu=60, n_frames=6, t0=1403715273.262142):
    rng = np.random.default_rng(4)
    imu_t = t0 + np.arange(n_imu) / 200.0
    w = rng.normal(size=(n_imu, 3))
    a = rng.normal(size=(n_imu, 3)) + [0, 0, 9.81]
    map_ids = np.arange(30)
    pts = rng.normal(size=(30, 3)) * 5
    dt = 0.0125
    frame_t = t0 + np.arange(n_frames) / 20.0 - dt
    tracks = []
    for k in range(2):
        ids = [np.sort(rng.choice(30, 12, replace=False)) for _ in range(n_frames)]
        uvs = [rng.uniform(0, 480, (12, 2)) for _ in range(n_frames)]  # inside the 640x480 images
        tracks.append((frame_t, ids, uvs))
    q = Rotation.from_rotvec(rng.normal(size=(n_imu, 3))).as_quat()
    gt = np.column_stack([imu_t, q, rng.normal(size=(n_imu, 12))])
    cams = [_camera(0), _camera(1, "equidistant")]
    pert = [c.copy() for c in cams]
    pert[0].intrinsics = pert[0].intrinsics + 0.5
    write_recording(folder, imu_t, w, a, tracks, map_ids, pts, gt, (cams, dt), (pert, dt + 0.01),
                    {"note": "unit test"})
    return dict(imu_t=imu_t, w=w, a=a, tracks=tracks, map_ids=map_ids, pts=pts, gt=gt,
                cams=cams, pert=pert, dt=dt)


def test_round_trip(tmp_path):
    src = _write_small(tmp_path)
    rec = load_recording(tmp_path)
    assert np.array_equal(rec.imu_ns, np.round(src["imu_t"] * 1e9).astype(np.int64))
    assert np.abs(rec.imu_t - src["imu_t"]).max() < 1e-6   # float64 resolution at Unix times
    assert np.array_equal(rec.imu_w, src["w"]) and np.array_equal(rec.imu_a, src["a"])
    assert np.array_equal(rec.map_ids, src["map_ids"]) and np.array_equal(rec.map_points, src["pts"])
    assert rec.num_cameras == 2
    for k, tr in enumerate(rec.tracks):
        frame_t, ids, uvs = src["tracks"][k]
        assert len(tr) == len(frame_t)
        for f, (t, fid, uv) in enumerate(tr):
            assert t == pytest.approx(frame_t[f], abs=1e-6)
            assert np.array_equal(fid, ids[f]) and np.array_equal(uv, uvs[f])
    gt = src["gt"]
    assert np.array_equal(rec.gt_q_GtoI, gt[:, 1:5])
    assert np.array_equal(rec.gt_p, gt[:, 5:8]) and np.array_equal(rec.gt_ba, gt[:, 14:17])
    assert np.array_equal(rec.gt_states[:, 1:], gt[:, 1:])
    assert rec.calib_true_dt == src["dt"] and rec.calib_perturbed_dt == src["dt"] + 0.01
    for got, want in zip(rec.calib_true + rec.calib_perturbed, src["cams"] + src["pert"]):
        assert got.model == want.model
        assert np.allclose(got.intrinsics, want.intrinsics, rtol=0, atol=1e-12)
        assert np.allclose(got.distortion, want.distortion, rtol=0, atol=1e-15)
        assert np.allclose(got.p_IinC, want.p_IinC, rtol=0, atol=1e-12)
        assert min(np.abs(got.q_ItoC - want.q_ItoC).max(), np.abs(got.q_ItoC + want.q_ItoC).max()) < 1e-12
        assert tuple(got.resolution) == tuple(want.resolution)
    assert rec.info["note"] == "unit test"
    # Header lines and the EuRoC ground-truth column order (q_w before q_x).
    assert (tmp_path / "imu.csv").read_text().startswith("#timestamp [ns],w_RS_S_x")
    header = (tmp_path / "groundtruth.csv").read_text().splitlines()[0].split(",")
    assert header[4].startswith("q_RS_w") and header[8].startswith("v_RS_R_x") and len(header) == 17
    # The calibration files are Kalibr imucam chains.
    cams, dt = parse_calibration_yaml(tmp_path / "calibration_true.yaml")
    assert len(cams) == 2 and dt == src["dt"]


def _corrupt(tmp_path, name, lineno, new_line):
    """Copy a good recording and replace line ``lineno`` (1-based; 1 = header) of ``name``;
    ``new_line(lines)`` gets the 0-based list of lines."""
    good = tmp_path / "good"
    if not good.exists():
        _write_small(good)
    bad = tmp_path / f"bad_{name}_{lineno}"
    if bad.exists():
        shutil.rmtree(bad)
    shutil.copytree(good, bad)
    lines = (bad / name).read_text().splitlines()
    lines[lineno - 1] = new_line(lines) if callable(new_line) else new_line
    (bad / name).write_text("\n".join(lines) + "\n")
    return bad


def _field(lines, lineno, col, value):
    parts = lines[lineno - 1].split(",")
    parts[col] = value
    return ",".join(parts)


@pytest.mark.parametrize("name,idx,col,value,pattern", [
    ("imu.csv", 5, 0, None, r"imu\.csv:5: non-monotonic timestamp"),       # earlier than line 4
    ("imu.csv", 5, 0, "dup", r"imu\.csv:5: duplicated timestamp"),
    ("imu.csv", 7, 3, "nan", r"imu\.csv:7: NaN or infinite"),
    ("imu.csv", 7, 6, "inf", r"imu\.csv:7: NaN or infinite"),
    ("imu.csv", 7, 2, "x1.0", r"imu\.csv:7: column 3 must be a number"),
    ("imu.csv", 7, 0, "12.5", r"imu\.csv:7: column 1 must be an integer"),
    ("groundtruth.csv", 9, 0, "dup", r"groundtruth\.csv:9: duplicated timestamp"),
    ("groundtruth.csv", 9, 2, "nan", r"groundtruth\.csv:9: NaN"),
    ("groundtruth.csv", 9, 4, "0.3", r"groundtruth\.csv:9: quaternion norm"),
    ("map.csv", 3, 0, "0", r"map\.csv:3: duplicated feature id 0"),
    ("map.csv", 3, 1, "inf", r"map\.csv:3: NaN"),
    ("tracks_cam1.csv", 20, 0, "0", r"tracks_cam1\.csv:20: non-monotonic timestamp"),
    ("tracks_cam0.csv", 3, 2, "nan", r"tracks_cam0\.csv:3: NaN"),
    ("tracks_cam0.csv", 3, 1, "-4", r"tracks_cam0\.csv:3: negative feature id"),
    ("tracks_cam0.csv", 3, 1, "999", r"tracks_cam0\.csv: feature 999 is not in map\.csv"),
])
def test_malformed_files_are_rejected(tmp_path, name, idx, col, value, pattern):
    def edit(lines):
        if name in ("imu.csv", "groundtruth.csv") and col == 0 and value in (None, "dup"):
            prev = int(lines[idx - 2].split(",")[0])
            return _field(lines, idx, 0, str(prev if value == "dup" else prev - 1000))
        return _field(lines, idx, col, value)
    bad = _corrupt(tmp_path, name, idx, edit)
    with pytest.raises(RecordingError, match=pattern):
        load_recording(bad)


def test_duplicate_feature_in_frame_and_bad_structure(tmp_path):
    bad = _corrupt(tmp_path, "tracks_cam0.csv", 3, lambda lines: lines[1])
    with pytest.raises(RecordingError, match=r"tracks_cam0\.csv:3: feature \d+ appears twice"):
        load_recording(bad)
    bad = _corrupt(tmp_path, "imu.csv", 4, lambda lines: lines[3] + ",1.0")
    with pytest.raises(RecordingError, match=r"imu\.csv:4: expected 7 comma-separated values, got 8"):
        load_recording(bad)
    bad = _corrupt(tmp_path, "groundtruth.csv", 1, lambda lines: lines[0])
    (bad / "tracks_cam1.csv").unlink()
    with pytest.raises(RecordingError, match=r"calibration_true\.yaml: 2 cameras but 1 track files"):
        load_recording(bad)
    (bad / "map.csv").unlink()
    with pytest.raises(RecordingError, match=r"map\.csv: file missing"):
        load_recording(bad)
    with pytest.raises(RecordingError, match="recording folder not found"):
        load_recording(tmp_path / "nowhere")


def test_bad_calibration_yaml(tmp_path):
    bad = _corrupt(tmp_path, "calibration_true.yaml", 1, lambda lines: lines[0])
    text = (bad / "calibration_true.yaml").read_text().replace("intrinsics:", "intrinsix:", 1)
    (bad / "calibration_true.yaml").write_text(text)
    with pytest.raises(RecordingError, match=r"calibration_true\.yaml: cam0: missing key 'intrinsics'"):
        load_recording(bad)
    text = text.replace("intrinsix:", "intrinsics:").replace("distortion_model: radtan", "distortion_model: pinhole", 1)
    (bad / "calibration_true.yaml").write_text(text)
    with pytest.raises(RecordingError, match=r"cam0: unknown 'distortion_model'"):
        load_recording(bad)


def test_imu_gap_is_rejected(tmp_path):
    bad = _corrupt(tmp_path, "imu.csv", 5, lambda lines: lines[4])  # an unchanged copy
    lines = (bad / "imu.csv").read_text().splitlines()
    del lines[10:40]  # 30 readings missing: a gap of 31 periods before the new line 11
    (bad / "imu.csv").write_text("\n".join(lines) + "\n")
    load_recording(bad)  # up to imu_max_gap (0.5 s): accepted with a WARNING
    with pytest.raises(RecordingError, match=r"imu\.csv:11: IMU gap of .* \(longer than imu_max_gap"):
        load_recording(bad, imu_max_gap=1e-6)
