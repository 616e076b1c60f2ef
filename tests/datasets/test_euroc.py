"""EurocDataset on the real snippet and on broken temporary folders."""
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from openvins_py.datasets.euroc import EurocDataset, EurocError, read_sensor_yaml

EUROC = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "euroc_micro"

CAM_YAML = """%YAML:1.0
sensor_type: camera
T_BS:
  cols: 4
  rows: 4
  data: [1.0, 0.0, 0.0, 0.05, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
rate_hz: 20
resolution: [64, 48]
camera_model: pinhole
intrinsics: [50.0, 50.0, 32.0, 24.0]
distortion_model: radial-tangential
distortion_coefficients: [0.0, 0.0, 0.0, 0.0]
"""
IMU_YAML = """%YAML:1.0
sensor_type: imu
rate_hz: 200
gyroscope_noise_density: 1.6968e-04
"""
T0 = 1_000_000_000_000_000_000


def _make(root, n_imu=200, n_img=5, cams=(0, 1), gt=True):
    """A small valid ASL folder: 1 s of 200 Hz IMU, 20 Hz stereo images of 64x48."""
    mav0 = root / "mav0"
    (mav0 / "imu0").mkdir(parents=True)
    (mav0 / "imu0" / "sensor.yaml").write_text(IMU_YAML)
    rows = ["#timestamp [ns],w_x,w_y,w_z,a_x,a_y,a_z"]
    for k in range(n_imu):
        rows.append(f"{T0 + k * 5_000_000},0.01,0.02,0.03,0.1,0.2,9.81")
    (mav0 / "imu0" / "data.csv").write_text("\n".join(rows) + "\n")
    img = (np.arange(64 * 48) % 251).astype(np.uint8).reshape(48, 64)
    for c in cams:
        folder = mav0 / f"cam{c}"
        (folder / "data").mkdir(parents=True)
        (folder / "sensor.yaml").write_text(CAM_YAML)
        rows = ["#timestamp [ns],filename"]
        for k in range(n_img):
            t = T0 + k * 50_000_000
            cv2.imwrite(str(folder / "data" / f"{t}.png"), img)
            rows.append(f"{t},{t}.png")
        (folder / "data.csv").write_text("\n".join(rows) + "\n")
    if gt:
        folder = mav0 / "state_groundtruth_estimate0"
        folder.mkdir()
        rows = ["#time(ns),px,py,pz,qw,qx,qy,qz,vx,vy,vz,bwx,bwy,bwz,bax,bay,baz"]
        for k in range(20):
            rows.append(f"{T0 + k * 50_000_000},{0.1 * k},0,1,1,0,0,0,0.1,0,0,0,0,0,0,0,0")
        (folder / "data.csv").write_text("\n".join(rows) + "\n")
    return mav0


def _edit_line(path, line_no, new_text):
    lines = path.read_text().splitlines()
    lines[line_no - 1] = new_text
    path.write_text("\n".join(lines) + "\n")


# ------------------------------------------------------------------------------ synthetic
def test_valid_folder_loads(tmp_path):
    mav0 = _make(tmp_path)
    ds = EurocDataset(tmp_path)
    assert EurocDataset(mav0).imu.shape == (200, 7)     # root or mav0 both work
    np.testing.assert_allclose(ds.imu[1, 0] - ds.imu[0, 0], 0.005, atol=1e-6)
    np.testing.assert_array_equal(ds.imu[0, 1:], [0.01, 0.02, 0.03, 0.1, 0.2, 9.81])
    assert ds.cam_ids == [0, 1] and ds.imu_rate_hz == 200.0
    cam = ds.cameras[0]
    assert cam.resolution == (64, 48) and cam.model == "radtan"
    np.testing.assert_allclose(cam.T_BS[0, 3], 0.05)
    assert ds.load_image(1, 2).shape == (48, 64)
    t, i0, i1 = ds.stereo_pairs()
    assert t.size == 5 and np.all(i0 == i1)
    gt = ds.groundtruth
    assert len(gt) == 20 and gt.q_xyzw[0].tolist() == [0, 0, 0, 1]
    assert gt.as_tum().shape == (20, 8)
    assert ds.make_camera(0).fx == 50.0


def test_measurements_order_and_window(tmp_path):
    _make(tmp_path)
    ds = EurocDataset(tmp_path)
    msgs = list(ds.measurements())
    times = [m[1] for m in msgs]
    assert times == sorted(times)
    kinds = [m[0] for m in msgs]
    assert kinds.count("imu") == 200 and kinds.count("cam") == 5
    # at equal times (t0 and every 50 ms) the IMU sample comes first
    k = kinds.index("cam")
    assert kinds[k - 1] == "imu" and msgs[k - 1][1] == msgs[k][1]
    cam_msg = msgs[k]
    assert set(cam_msg[2]) == {0, 1} and cam_msg[2][0].dtype == np.uint8
    w, a = msgs[0][2], msgs[0][3]
    assert w.shape == (3,) and a.shape == (3,)
    t_start, t_end = T0 * 1e-9 + 0.05, T0 * 1e-9 + 0.15
    sub = list(ds.measurements(t_start, t_end, cam_ids=[0], load_images=False))
    assert all(t_start <= m[1] <= t_end for m in sub)
    cams = [m for m in sub if m[0] == "cam"]
    assert len(cams) == 3 and all(set(m[2]) == {0} for m in cams)
    assert isinstance(cams[0][2][0], Path)


def test_frames_unpaired_timestamps(tmp_path):
    mav0 = _make(tmp_path)
    csv = mav0 / "cam1" / "data.csv"
    (mav0 / "cam1" / "data" / f"{T0 + 200_000_000}.png").rename(mav0 / "cam1" / "data" / f"{T0 + 210_000_000}.png")
    _edit_line(csv, 6, f"{T0 + 210_000_000},{T0 + 210_000_000}.png")
    ds = EurocDataset(tmp_path)
    frames = ds.frames()
    assert len(frames) == 6 and frames[4][1] == {0: 4} and frames[5][1] == {1: 4}
    assert len(ds.frames(require_all=True)) == 4
    assert ds.stereo_pairs()[0].size == 4


@pytest.mark.parametrize("line, text, match", [
    (4, f"{T0},0.01,0.02,0.03,0.1,0.2,9.81", r"imu0/data.csv:4: decreasing timestamp"),
    (3, f"{T0},0.01,0.02,0.03,0.1,0.2,9.81", r"imu0/data.csv:3: duplicated timestamp"),
    (10, f"{T0 + 8 * 5_000_000},nan,0.02,0.03,0.1,0.2,9.81", r"imu0/data.csv:10: NaN or infinite"),
    (11, f"{T0 + 9 * 5_000_000},0.01,inf,0.03,0.1,0.2,9.81", r"imu0/data.csv:11: NaN or infinite"),
    (12, f"{T0 + 10 * 5_000_000},0.01,0.03,0.1,0.2,9.81", r"imu0/data.csv:12: expected 7"),
    (13, f"{T0 + 11 * 5_000_000},0.01,abc,0.03,0.1,0.2,9.81", r"imu0/data.csv:13: non-numeric"),
    (14, f"1.5e18,0.01,0.02,0.03,0.1,0.2,9.81", r"imu0/data.csv:14: timestamp '1.5e18' is not an integer"),
    # physical ranges (imu_max_accel 160 m/s^2, imu_max_gyro 35 rad/s by default)
    (15, f"{T0 + 13 * 5_000_000},0.01,0.02,0.03,1e30,0.2,9.81", r"imu0/data.csv:15: acceleration a_x = 1e\+30"),
    (16, f"{T0 + 14 * 5_000_000},0.01,-40,0.03,0.1,0.2,9.81", r"imu0/data.csv:16: angular rate w_y = -40"),
])
def test_bad_imu_rows(tmp_path, line, text, match):
    mav0 = _make(tmp_path)
    _edit_line(mav0 / "imu0" / "data.csv", line, text)
    with pytest.raises(EurocError, match=match):
        EurocDataset(tmp_path)


def test_imu_gap_names_line(tmp_path):
    mav0 = _make(tmp_path)
    csv = mav0 / "imu0" / "data.csv"
    lines = csv.read_text().splitlines()
    del lines[51:58]     # 7 samples missing: a 40 ms gap (> 5 x 5 ms) before data row 57
    csv.write_text("\n".join(lines) + "\n")
    # a gap up to imu_max_gap (default 0.5 s) is accepted (a WARNING; the propagator runs
    # through it); over imu_max_gap it is refused with the line and the time
    assert EurocDataset(tmp_path).imu_gaps[0][1] == pytest.approx(0.04)
    with pytest.raises(EurocError, match=r"imu0/data.csv:52: IMU gap of 0.0400 s before the "
                                         r"reading at t=\d+\.\d+ \(longer than imu_max_gap 0.03 s"):
        EurocDataset(tmp_path, imu_max_gap=0.03)
    # a looser factor accepts it; 4 missing samples (a 25 ms gap = 5 periods) are accepted
    assert EurocDataset(tmp_path, gap_factor=10).imu.shape[0] == 193
    mav0 = _make(tmp_path / "b")
    csv = mav0 / "imu0" / "data.csv"
    lines = csv.read_text().splitlines()
    del lines[51:55]
    csv.write_text("\n".join(lines) + "\n")
    assert EurocDataset(tmp_path / "b").imu.shape[0] == 196


def test_bad_camera_and_groundtruth(tmp_path):
    mav0 = _make(tmp_path / "a")
    _edit_line(mav0 / "cam0" / "data.csv", 4, f"{T0 + 50_000_000},{T0 + 50_000_000}.png")
    with pytest.raises(EurocError, match=r"cam0/data.csv:4: duplicated timestamp"):
        EurocDataset(tmp_path / "a")

    mav0 = _make(tmp_path / "b")
    _edit_line(mav0 / "state_groundtruth_estimate0" / "data.csv", 5,
               f"{T0 + 3 * 50_000_000},0,0,inf,1,0,0,0,0,0,0,0,0,0,0,0,0")
    with pytest.raises(EurocError, match=r"state_groundtruth_estimate0/data.csv:5: NaN or infinite"):
        EurocDataset(tmp_path / "b")

    mav0 = _make(tmp_path / "c")
    _edit_line(mav0 / "state_groundtruth_estimate0" / "data.csv", 3,
               f"{T0 + 50_000_000},0,0,0,0.5,0,0,0,0,0,0,0,0,0,0,0,0")
    with pytest.raises(EurocError, match=r"data.csv:3: quaternion norm 0.5000"):
        EurocDataset(tmp_path / "c")

    mav0 = _make(tmp_path / "d")
    (mav0 / "cam1" / "sensor.yaml").write_text(CAM_YAML.replace("intrinsics: [50.0, 50.0, 32.0, 24.0]",
                                                                "intrinsics: [50.0, 50.0]"))
    with pytest.raises(EurocError, match=r"cam1/sensor.yaml: key 'intrinsics' must hold 4 numbers"):
        EurocDataset(tmp_path / "d")

    mav0 = _make(tmp_path / "e")
    cv2.imwrite(str(mav0 / "cam0" / "data" / f"{T0}.png"), np.zeros((10, 10), np.uint8))
    ds = EurocDataset(tmp_path / "e")
    with pytest.raises(EurocError, match=r"is 10x10, .*sensor.yaml says 64x48"):
        ds.load_image(0, 0)


def test_missing_files_named(tmp_path):
    mav0 = _make(tmp_path / "a")
    (mav0 / "imu0" / "data.csv").unlink()
    with pytest.raises(EurocError, match=r"missing data file: .*imu0/data.csv"):
        EurocDataset(tmp_path / "a")
    mav0 = _make(tmp_path / "b")
    (mav0 / "cam0" / "sensor.yaml").unlink()
    with pytest.raises(EurocError, match=r"missing sensor file: .*cam0/sensor.yaml"):
        EurocDataset(tmp_path / "b")
    with pytest.raises(EurocError, match=r"missing folder: .*nowhere/mav0"):
        EurocDataset(tmp_path / "nowhere")
    # an image missing in the middle of the list is an error; at the tail it is dropped
    mav0 = _make(tmp_path / "c")
    (mav0 / "cam1" / "data" / f"{T0 + 100_000_000}.png").unlink()
    with pytest.raises(EurocError, match=rf"cam1/data.csv:4: missing image .*{T0 + 100_000_000}.png"):
        EurocDataset(tmp_path / "c")
    with pytest.warns(UserWarning, match="missing image"):
        assert len(EurocDataset(tmp_path / "c", missing_images="drop").cameras[1].filenames) == 4
    mav0 = _make(tmp_path / "d")
    (mav0 / "cam1" / "data" / f"{T0 + 200_000_000}.png").unlink()
    with pytest.warns(UserWarning, match="missing image"):
        ds = EurocDataset(tmp_path / "d")
    assert ds.cameras[1].timestamps_ns.size == 4
    with pytest.raises(EurocError, match="missing image"):
        EurocDataset(tmp_path / "d", missing_images="error")
    # ground truth is optional
    mav0 = _make(tmp_path / "e", gt=False)
    assert EurocDataset(tmp_path / "e").groundtruth is None


def test_read_sensor_yaml_accepts_opencv_header(tmp_path):
    p = tmp_path / "sensor.yaml"
    p.write_text(IMU_YAML)
    assert read_sensor_yaml(p)["rate_hz"] == 200
    p.write_text("%YAML:1.0\nrate_hz: [1, 2\n")
    with pytest.raises(EurocError, match="invalid YAML"):
        read_sensor_yaml(p)


# ------------------------------------------------------------------------------ real data
@pytest.fixture(scope="module")
def real():
    if not (EUROC / "mav0").is_dir():
        pytest.skip(f"EuRoC snippet not found at {EUROC}")
    with pytest.warns(UserWarning, match=r"cam1/data.csv:97: missing image"):
        return EurocDataset(EUROC)


def test_real_snippet_loads(real):
    ds = real
    assert ds.imu.shape == (29120, 7) and ds.imu_rate_hz == 200.0
    assert np.all(np.diff(ds.imu_timestamps_ns) > 0)
    dt = np.diff(ds.imu[:, 0])
    assert abs(np.median(dt) - 0.005) < 1e-6 and dt.max() < 5 * 0.005
    # at rest at the start: accelerometer magnitude ~ gravity, gyro ~ bias
    first = ds.imu[ds.imu[:, 0] < ds.imu[0, 0] + 4.0]
    assert abs(np.linalg.norm(first[:, 4:7].mean(axis=0)) - 9.81) < 0.2
    assert np.abs(first[:, 1:4].mean(axis=0)).max() < 0.1
    for c in (0, 1):
        cam = ds.cameras[c]
        assert cam.timestamps_ns.size == 95 and np.all(np.diff(cam.timestamps_ns) > 0)
        assert cam.resolution == (752, 480) and cam.model == "radtan"
        assert np.allclose(np.diff(cam.times), 0.05, atol=1e-3)
    np.testing.assert_allclose(ds.cameras[0].intrinsics, [458.654, 457.296, 367.215, 248.375])
    t, i0, i1 = ds.stereo_pairs()
    assert t.size == 95
    img = ds.load_image(0, 0)
    assert img.shape == (480, 752) and img.dtype == np.uint8
    gt = ds.groundtruth
    assert len(gt) == 2895 and np.all(np.diff(gt.timestamps_ns) > 0)
    np.testing.assert_allclose(np.linalg.norm(gt.q_wxyz, axis=1), 1.0, atol=1e-9)
    assert gt.t[0] <= ds.image_times(0)[0] and gt.t[-1] > ds.image_times(0)[-1]
    # at rest: ground-truth speed is small over the image span
    span = (gt.t >= ds.image_times(0)[0]) & (gt.t <= ds.image_times(0)[-1])
    assert np.linalg.norm(gt.v[span], axis=1).max() < 0.05


def test_real_measurements_stream(real):
    t_img = real.image_times(0)
    msgs = list(real.measurements(end=t_img[4], load_images=False))
    cams = [m for m in msgs if m[0] == "cam"]
    imus = [m for m in msgs if m[0] == "imu"]
    assert len(cams) == 5 and all(set(m[2]) == {0, 1} for m in cams)
    assert len(imus) == 1 + int(round((t_img[4] - real.imu[0, 0]) / 0.005))
    assert [m[1] for m in msgs] == sorted(m[1] for m in msgs)
