"""TUM-VI reader: mocap0 poses moved into the IMU frame (a small folder written by the test)."""
import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from openvins_py.datasets.euroc import EurocError
from openvins_py.datasets.tumvi import TumViDataset, is_tumvi


def _T(R, p):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def _sensor_yaml(path, T, extra=""):
    path.write_text("%YAML:1.0\nT_BS:\n  cols: 4\n  rows: 4\n  data: "
                    + str(np.asarray(T).ravel().tolist()) + "\n" + extra)


def _folder(tmp_path, T_BS_mocap, n_mocap=50):
    mav0 = tmp_path / "dataset-room1_512_16" / "mav0"
    t0 = 1520530308199447626
    for c in (0, 1):
        cam = mav0 / f"cam{c}"
        (cam / "data").mkdir(parents=True)
        rows = []
        for k in range(3):
            ns = t0 + k * 50_000_000
            cv2.imwrite(str(cam / "data" / f"{ns}.png"), np.full((32, 32), 100 + k, np.uint8))
            rows.append(f"{ns},{ns}.png")
        (cam / "data.csv").write_text("#timestamp [ns],filename\n" + "\n".join(rows) + "\n")
        _sensor_yaml(cam / "sensor.yaml", np.eye(4),
                     "resolution: [32, 32]\ncamera_model: pinhole\nintrinsics: [190.9, 190.9, 16, 16]\n"
                     "distortion_model: equidistant\ndistortion_coefficients: [0.003, 0.0007, -0.002, 0.0002]\n"
                     "rate_hz: 20\n")
    imu = mav0 / "imu0"
    imu.mkdir()
    t_imu = t0 - 100_000_000 + 5_000_000 * np.arange(100)
    (imu / "data.csv").write_text("#timestamp [ns],w_RS_S_x,w_RS_S_y,w_RS_S_z,a_RS_S_x,a_RS_S_y,a_RS_S_z\n"
                                  + "\n".join(f"{t},0.01,0.02,0.03,0.1,0.2,9.8" for t in t_imu) + "\n")
    _sensor_yaml(imu / "sensor.yaml", np.eye(4), "rate_hz: 200\n")
    mocap = mav0 / "mocap0"
    mocap.mkdir()
    t_m = t0 + 8_333_333 * np.arange(n_mocap)
    rng = np.random.default_rng(5)
    R_WS = Rotation.random(n_mocap, random_state=2)
    p_WS = np.cumsum(0.01 * rng.normal(size=(n_mocap, 3)), axis=0)
    q = R_WS.as_quat()[:, [3, 0, 1, 2]]      # wxyz, as the csv
    (mocap / "data.csv").write_text(
        "#timestamp [ns], p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []\n"
        + "\n".join(",".join([str(t)] + [f"{x:.12f}" for x in np.r_[p, qq]])
                    for t, p, qq in zip(t_m, p_WS, q)) + "\n")
    if T_BS_mocap is not None:
        _sensor_yaml(mocap / "sensor.yaml", T_BS_mocap)
    return mav0.parent, t_m, R_WS, p_WS


def test_mocap_moved_into_the_imu_frame(tmp_path):
    T_BS = _T(Rotation.from_rotvec([0.2, -0.1, 0.4]).as_matrix(), [0.03, -0.05, 0.08])
    root, t_m, R_WS, p_WS = _folder(tmp_path, T_BS)
    assert is_tumvi(root)
    ds = TumViDataset(root, cameras=[0, 1])
    gt = ds.groundtruth
    np.testing.assert_array_equal(gt.timestamps_ns, t_m)
    T_SI = np.linalg.inv(T_BS)                 # imu0 T_BS is identity: the body is the IMU
    for k in range(len(t_m)):
        T_WI = _T(R_WS[k].as_matrix(), p_WS[k]) @ T_SI
        np.testing.assert_allclose(gt.p[k], T_WI[:3, 3], atol=1e-9)
        R = Rotation.from_quat(gt.q_xyzw[k]).as_matrix()
        np.testing.assert_allclose(R, T_WI[:3, :3], atol=1e-9)
        assert gt.q_wxyz[k, 0] >= 0
    # velocities: central differences of the IMU positions (np.gradient is the reference)
    np.testing.assert_allclose(gt.v, np.gradient(gt.p, t_m * 1e-9, axis=0), atol=1e-9)
    assert np.all(gt.bg == 0) and np.all(gt.ba == 0)


def test_without_mocap_sensor_yaml_the_marker_is_the_imu(tmp_path):
    root, t_m, R_WS, p_WS = _folder(tmp_path, None)
    gt = TumViDataset(root).groundtruth
    np.testing.assert_allclose(gt.p, p_WS, atol=1e-9)
    d = (Rotation.from_quat(gt.q_xyzw) * R_WS.inv()).magnitude()
    assert d.max() < 1e-9


def test_bad_mocap_is_a_clear_error(tmp_path):
    root, *_ = _folder(tmp_path, np.eye(4))
    csv = root / "mav0" / "mocap0" / "data.csv"
    lines = csv.read_text().splitlines()
    lines[3] = lines[3].rsplit(",", 4)[0] + ",2.0,0,0,0"
    csv.write_text("\n".join(lines) + "\n")
    with pytest.raises(EurocError, match=r"mocap0/data.csv:4: quaternion norm 2"):
        TumViDataset(root)


def test_run_on_a_tumvi_style_folder(tmp_path, capsys):
    """The EuRoC snippet's sensors with its ground truth written as TUM-VI mocap0 poses of a
    marker frame (known T_BS): run_euroc picks the TUM-VI reader and its ground truth is the
    EuRoC IMU pose again."""
    import warnings
    from pathlib import Path
    from openvins_py.cli.run_euroc import main
    repo = Path(__file__).resolve().parents[2]
    data = repo.parent / "shared" / "data" / "euroc_micro"
    if not (data / "mav0").is_dir():
        pytest.skip("workspace EuRoC snippet not available")
    mav0 = tmp_path / "dataset-snippet_512_16" / "mav0"
    mav0.mkdir(parents=True)
    for name in ("cam0", "cam1", "imu0"):
        (mav0 / name).symlink_to(data / "mav0" / name, target_is_directory=True)
    ref = np.loadtxt(data / "mav0" / "state_groundtruth_estimate0" / "data.csv", delimiter=",",
                     skiprows=1, max_rows=200)
    ref_ns = np.loadtxt(data / "mav0" / "state_groundtruth_estimate0" / "data.csv", delimiter=",",
                        skiprows=1, max_rows=200, usecols=0, dtype=np.int64)
    T_BS = _T(Rotation.from_rotvec([0.3, 0.2, -0.5]).as_matrix(), [0.1, -0.04, 0.07])
    R_WI = Rotation.from_quat(ref[:, [5, 6, 7, 4]])
    R_WS = R_WI * Rotation.from_matrix(T_BS[:3, :3])            # T_W_S = T_W_I T_BS
    p_WS = ref[:, 1:4] + R_WI.apply(T_BS[:3, 3])
    (mav0 / "mocap0").mkdir()
    q = R_WS.as_quat()[:, [3, 0, 1, 2]]
    (mav0 / "mocap0" / "data.csv").write_text(
        "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []\n"
        + "\n".join(",".join([str(t)] + [f"{x:.12f}" for x in np.r_[p, qq]])
                    for t, p, qq in zip(ref_ns, p_WS, q)) + "\n")
    _sensor_yaml(mav0 / "mocap0" / "sensor.yaml", T_BS)
    out = tmp_path / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main([str(repo / "configs" / "euroc_mav"), str(mav0.parent), "--out", str(out),
                   "--set", "max_cameras=1", "--end", "1.0", "--quiet"])
    assert rc == 0, capsys.readouterr()
    gt = np.loadtxt(out / "groundtruth.txt", comments="#", ndmin=2)
    k = np.searchsorted(ref_ns * 1e-9, gt[0, 0] - 1e-6)
    np.testing.assert_allclose(gt[0, 1:4], ref[k, 1:4], atol=1e-6)
    d = (Rotation.from_quat(gt[0, 4:8]) * R_WI[k].inv()).magnitude()
    assert d < 1e-6
    est = np.loadtxt(out / "estimate.txt", comments="#", ndmin=2)
    # mocap has no biases: the start takes them as zero while the snippet's gyro bias is
    # 0.077 rad/s about z (4 deg over the second), so the estimate only stays within ~0.1 m
    assert est.shape[0] == 21 and np.abs(est[:, 1:4] - gt[:, 1:4]).max() < 0.2
