"""Simulator: IMU synthesis (integration, noise statistics), bearings (OpenCV projection),
visibility, calibration perturbation, time offset, seeds and determinism."""
import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from openvins_py.datasets.recording import load_recording
from openvins_py.sim import SimOptions, Simulator, SimulationError
from openvins_py.sim.simulator import PERTURB_STD, perturb_calibration, synthesize_imu
from openvins_py.utils.sensor_calib import CameraCalib, ImuNoises

REPO = Path(__file__).resolve().parents[2]
UDEL = REPO.parent / "shared" / "data" / "trajectories" / "udel_gore.txt"
HANDHELD = REPO / "data" / "trajectories" / "handheld_walk.txt"
DRONE = REPO / "data" / "trajectories" / "drone_figure8.txt"
SIM_DEFAULT = REPO / "configs" / "sim_default" / "estimator_config.yaml"

# EuRoC / rpng_sim cam0 and cam1: Kalibr T_imu_cam = [R_CtoI | p_CinI].
_T_IMU_CAM = [
    np.array([[0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
              [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
              [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
              [0.0, 0.0, 0.0, 1.0]]),
    np.array([[0.0125552670891, -0.999755099723, 0.0182237714554, -0.0198435579556],
              [0.999598781151, 0.0130119051815, 0.0251588363115, 0.0453689425024],
              [-0.0253898008918, 0.0179005838253, 0.999517347078, 0.00786212447038],
              [0.0, 0.0, 0.0, 1.0]])]
_RADTAN = [([458.654, 457.296, 367.215, 248.375], [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]),
           ([457.587, 456.134, 379.999, 255.238], [-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05])]
# TUM-VI cam0 intrinsics (equidistant), mounted like cam0.
_FISHEYE = ([190.978477, 190.973307, 254.931706, 256.897442],
            [0.003482389402, 0.000715034845, -0.002053236141, 0.000202936736])


def make_camera(k=0, model="radtan", dt=0.0):
    T = _T_IMU_CAM[k]
    R_ItoC = T[:3, :3].T
    intr, dist = _FISHEYE if model == "equidistant" else _RADTAN[k]
    res = (512, 512) if model == "equidistant" else (752, 480)
    # JPL q_ItoC has the components of the Hamilton quaternion of R_ItoC^T = R_CtoI.
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    return CameraCalib(cam_id=k, model=model, intrinsics=np.array(intr), distortion=np.array(dist),
                       resolution=res, q_ItoC=q if q[3] >= 0 else -q, p_IinC=-R_ItoC @ T[:3, 3],
                       timeshift_cam_imu=dt)


def make_options(traj=HANDHELD, cams=None, **kw):
    o = SimOptions(sim_traj_path=str(traj), cameras=cams or [make_camera(0)], num_pts=100,
                   max_cameras=len(cams or [0]), sim_max_feature_gen_dist=7.0)
    for key, val in kw.items():
        setattr(o, key, val)
    return o


ZERO_NOISE = ImuNoises(sigma_w=0.0, sigma_wb=0.0, sigma_a=0.0, sigma_ab=0.0)


# ------------------------------------------------------------------ IMU
def _rk4_integrate(t, w, a, R0, p0, v0, g):
    """Independent RK4 with step 2/f using the samples at t_k, t_{k+1} (midpoint), t_{k+2}."""
    R, p, v = R0.copy(), p0.copy(), v0.copy()

    def f(R, v, wk, ak):
        Wx = np.array([[0, -wk[2], wk[1]], [wk[2], 0, -wk[0]], [-wk[1], wk[0], 0]])
        return R @ Wx, v, R @ ak - g

    for k in range(0, t.size - 2, 2):
        h = t[k + 2] - t[k]
        k1 = f(R, v, w[k], a[k])
        k2 = f(R + 0.5 * h * k1[0], v + 0.5 * h * k1[2], w[k + 1], a[k + 1])
        k3 = f(R + 0.5 * h * k2[0], v + 0.5 * h * k2[2], w[k + 1], a[k + 1])
        k4 = f(R + h * k3[0], v + h * k3[2], w[k + 2], a[k + 2])
        R = R + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        p = p + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        v = v + h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        U, _, Vt = np.linalg.svd(R)
        R = U @ Vt
    return R, p, v, t[k + 2]


@pytest.mark.parametrize("traj", [UDEL, HANDHELD, DRONE], ids=lambda p: p.stem)
def test_noise_free_imu_integrates_to_spline(traj):
    if not traj.is_file():
        pytest.skip(f"{traj} absent")
    sim = Simulator(make_options(traj, imu_noises=ZERO_NOISE, sim_freq_imu=400.0), duration=10.0)
    t, wm, am = sim.generate_imu()
    assert t.size == 4001 and np.all(sim.imu_bg == 0) and np.all(sim.imu_ba == 0)
    x0 = sim.get_state(t[0])
    R0 = Rotation.from_quat(x0[1:5]).as_matrix()  # Hamilton of R_ItoG == JPL q_GtoI
    g = np.array([0.0, 0.0, 9.81])
    R, p, v, t_end = _rk4_integrate(t, wm, am, R0, x0[5:8], x0[8:11], g)
    x1 = sim.get_state(t_end)
    assert t_end - t[0] == pytest.approx(10.0, abs=1e-6)
    assert np.linalg.norm(p - x1[5:8]) < 0.01
    assert np.linalg.norm(v - x1[8:11]) < 0.005
    dR = Rotation.from_matrix(Rotation.from_quat(x1[1:5]).as_matrix().T @ R).magnitude()
    assert dR < 1e-4
    # Moved enough that a wrong gravity sign or frame would be caught long before 1 cm.
    assert np.linalg.norm(x1[5:8] - x0[5:8]) > 2.0


def test_imu_at_rest_reads_gravity_up():
    # The shipped trajectories start at rest: a_m = R_GtoI [0, 0, 9.81], w_m = 0.
    o = make_options(HANDHELD, imu_noises=ZERO_NOISE, sim_distance_threshold=0.0)
    sim = Simulator(o, duration=0.5)
    x = sim.get_state(sim.imu_times[0])
    R_GtoI = Rotation.from_quat(x[1:5]).as_matrix().T
    assert np.abs(sim.imu_am[0] - R_GtoI @ [0, 0, 9.81]).max() < 1e-9
    assert np.abs(sim.imu_wm[0]).max() < 1e-9


def test_white_noise_std_matches_density():
    noises = ImuNoises(sigma_w=2e-3, sigma_wb=1e-4, sigma_a=2e-2, sigma_ab=3e-3)
    freq = 1100.0
    sim = Simulator(make_options(DRONE, imu_noises=noises, sim_freq_imu=freq, num_pts=20))
    assert sim.num_imu >= 100_000
    dt = 1.0 / freq
    n_g = sim.imu_wm - sim.imu_w_true - sim.imu_bg
    n_a = sim.imu_am - sim.imu_a_true - sim.imu_ba
    for noise, sigma in ((n_g, noises.sigma_w), (n_a, noises.sigma_a)):
        std = noise.std(axis=0)
        assert np.all(np.abs(std / (sigma / np.sqrt(dt)) - 1) < 0.03), std
        assert np.all(np.abs(noise.mean(axis=0)) < 4 * sigma / np.sqrt(dt) / np.sqrt(noise.shape[0]))
    for bias, sigma in ((sim.imu_bg, noises.sigma_wb), (sim.imu_ba, noises.sigma_ab)):
        steps = np.diff(bias, axis=0)
        assert np.all(np.abs(steps.std(axis=0) / (sigma * np.sqrt(dt)) - 1) < 0.03)
    # Gyro and accel noises, and the axes, are independent.
    c = np.corrcoef(np.column_stack([n_g, n_a]).T)
    assert np.abs(c - np.eye(6)).max() < 0.02


def test_bias_random_walk_variance_grows_linearly():
    noises = ImuNoises(sigma_w=1e-3, sigma_wb=2e-4, sigma_a=1e-2, sigma_ab=4e-3)
    freq = 400.0
    dt = 1.0 / freq
    n = 801
    zeros = np.zeros((n, 3))
    rng = np.random.default_rng(11)
    paths_g, paths_a = [], []
    for _ in range(1500):
        _, _, bg, ba = synthesize_imu(zeros, zeros, dt, noises, rng)
        paths_g.append(bg)
        paths_a.append(ba)
    paths_g, paths_a = np.array(paths_g), np.array(paths_a)
    for paths, sigma in ((paths_g, noises.sigma_wb), (paths_a, noises.sigma_ab)):
        assert np.all(paths[:, 0] == 0)
        for k in (100, 400, 800):
            var = paths[:, k].var(axis=0).mean()  # ensemble variance, averaged over 3 axes
            assert var / (sigma ** 2 * k * dt) == pytest.approx(1.0, abs=0.10), k


# ------------------------------------------------------------------ bearings
def _project_cv(cam, R_GtoI, p_IinG, pts):
    R_ItoC = Rotation.from_quat(cam.q_ItoC).as_matrix().T
    R_GtoC = R_ItoC @ R_GtoI
    tvec = -R_GtoC @ p_IinG + np.asarray(cam.p_IinC)
    rvec = cv2.Rodrigues(R_GtoC)[0]
    fx, fy, cx, cy = cam.intrinsics
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    D = np.asarray(cam.distortion, float)
    if cam.model == "equidistant":
        uv, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), rvec, tvec, K, D)
    else:
        uv, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), rvec, tvec, K, D)
    return uv.reshape(-1, 2), pts @ R_GtoC.T + tvec


@pytest.mark.parametrize("setup", ["stereo_radtan_perturbed", "fisheye"])
def test_bearings_equal_opencv_projection_of_map(tmp_path, setup):
    if setup == "fisheye":
        cams = [make_camera(0, "equidistant", dt=0.02)]
        o = make_options(DRONE, cams=cams, sigma_pix=0.0)
    else:
        cams = [make_camera(0, dt=-0.015), make_camera(1)]
        o = make_options(HANDHELD, cams=cams, sigma_pix=0.0, sim_do_perturbation=True)
    sim = Simulator(o, duration=6.0)
    sim.write_recording(tmp_path)
    rec = load_recording(tmp_path)
    dt_true = cams[0].timeshift_cam_imu
    assert rec.calib_true_dt == dt_true
    pts_by_id = rec.feature_map
    checked = 0
    for ci, cam in enumerate(rec.calib_true):
        assert cam.model == cams[ci].model
        for t_cam, ids, uv in rec.tracks[ci]:
            x = sim.get_state(t_cam + dt_true)  # pose at the IMU-clock time of the frame
            R_GtoI = Rotation.from_quat(x[1:5]).as_matrix().T
            pts = np.array([pts_by_id[int(i)] for i in ids])
            uv_cv, p_c = _project_cv(cam, R_GtoI, x[5:8], pts)
            assert np.abs(uv - uv_cv).max() < 1e-6
            assert np.all(p_c[:, 2] >= 0.1) and np.all(p_c[:, 2] <= o.sim_max_feature_gen_dist)
            w, h = cam.resolution
            assert np.all((uv >= 0) & (uv < [w, h]))
            checked += ids.size
    assert checked > 5000
    if setup != "fisheye":
        # Perturbed calibration is what the estimator gets, the true one made the pixels.
        assert not np.allclose(rec.calib_perturbed[0].intrinsics, rec.calib_true[0].intrinsics)
        assert rec.calib_perturbed_dt != dt_true


def test_pixel_noise_has_configured_std():
    o0 = make_options(HANDHELD, sigma_pix=0.0)
    o1 = make_options(HANDHELD, sigma_pix=1.5, sim_seed_measurements=5)
    a = Simulator(o0, duration=8.0)
    b = Simulator(o1, duration=8.0)
    diffs = []
    for k in range(a.num_frames):
        (ia, ua), = a.camera_frame(k)[2]
        (ib, ub), = b.camera_frame(k)[2]
        assert np.array_equal(ia, ib)  # noise does not change which points are seen
        diffs.append(ub - ua)
    d = np.concatenate(diffs)
    assert d.shape[0] > 10_000
    assert np.abs(d.std(axis=0) / 1.5 - 1).max() < 0.03


def test_each_camera_sees_num_pts_with_shipped_defaults():
    from openvins_py.core.config import load_config
    opts = load_config(SIM_DEFAULT).sim
    assert opts.num_pts > 0 and opts.cameras
    sim = Simulator(opts, traj_path=HANDHELD, duration=25.0)
    counts = sim.visible_counts()
    assert counts.shape == (251, sim.num_cameras)
    assert np.mean(np.all(counts >= opts.num_pts, axis=1)) >= 0.95


def test_stereo_features_are_seen_in_both_cameras():
    sim = Simulator(make_options(HANDHELD, cams=[make_camera(0), make_camera(1)]), duration=8.0)
    assert sim.num_cameras == 2
    shared = []
    for k in range(sim.num_frames):
        (i0, _), (i1, _) = sim.camera_frame(k)[2]
        shared.append(np.intersect1d(i0, i1).size / max(i0.size, 1))
    assert np.mean(shared) > 0.7
    # max_cameras limits the cameras used.
    o = make_options(HANDHELD, cams=[make_camera(0), make_camera(1)])
    o.max_cameras = 1
    assert Simulator(o, duration=1.0).num_cameras == 1


# ------------------------------------------------------------------ clocks, start, ordering
def test_time_offset_and_start_threshold():
    dt = 0.0123
    o = make_options(HANDHELD, cams=[make_camera(0, dt=dt)], sim_distance_threshold=2.0)
    sim = Simulator(o, duration=3.0)
    assert np.allclose(sim.cam_times, sim.cam_times_imu - dt, atol=1e-12, rtol=0)
    # Camera frames sit on the IMU grid (IMU clock) every 1/freq_cam.
    assert np.allclose(np.diff(sim.cam_times_imu), 0.1)
    assert sim.cam_times_imu[0] == sim.imu_times[0] == sim.start_time
    # Start: first 1/freq_cam grid time at which the travelled distance exceeds the threshold.
    sp = sim.spline
    grid = sp.start_time + np.arange(int((sim.start_time - sp.start_time) * 10 + 1.5)) / 10.0
    p = sp.evaluate(grid)["p_IinG"]
    travelled = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    assert travelled[-1] > 2.0 >= travelled[-2]


def test_measurements_are_time_ordered():
    sim = Simulator(make_options(HANDHELD, cams=[make_camera(0, dt=0.01)]), duration=2.0)
    last_imu = -np.inf
    n_imu = n_cam = 0
    for msg in sim.measurements():
        if msg[0] == "imu":
            assert msg[1] > last_imu
            last_imu = msg[1]
            n_imu += 1
        else:
            t_cam, cam_ids, feats = msg[1:]
            assert cam_ids == [0]
            # IMU up to the frame's IMU-clock time has been delivered first.
            assert last_imu == pytest.approx(t_cam + 0.01, abs=1e-9)
            assert len(feats[0]) >= 100 and isinstance(feats[0][0][0], int)
            n_cam += 1
    assert (n_imu, n_cam) == (sim.num_imu, sim.num_frames) == (801, 21)
    assert sim.get_next_imu()[0] == sim.imu_times[0]
    t, ids, feats = sim.get_next_cam()
    assert t == sim.cam_times[0] and len(feats) == 1


def test_get_state_matches_spline_and_biases():
    sim = Simulator(make_options(HANDHELD), duration=2.0)
    k = 123
    x = sim.get_state(sim.imu_times[k])
    R_GtoI, p = sim.spline.get_pose(sim.imu_times[k])
    assert x.shape == (17,)
    assert np.abs(Rotation.from_quat(x[1:5]).as_matrix() - R_GtoI.T).max() < 1e-12
    assert np.allclose(x[5:8], p) and np.allclose(x[11:14], sim.imu_bg[k]) and np.allclose(x[14:17], sim.imu_ba[k])
    assert np.all(x[11:] != 0)


# ------------------------------------------------------------------ perturbation and seeds
def test_perturbation_statistics():
    cams = [make_camera(0), make_camera(1)]
    rng = np.random.default_rng(0)
    d_dt, d_f, d_d, d_r, d_p = [], [], [], [], []
    for _ in range(1000):
        pert, dt = perturb_calibration(cams, 0.0, rng)
        d_dt.append(dt)
        for c0, c1 in zip(cams, pert):
            d_f.append(c1.intrinsics - c0.intrinsics)
            d_d.append(c1.distortion - c0.distortion)
            R0 = Rotation.from_quat(c0.q_ItoC).as_matrix().T
            R1 = Rotation.from_quat(c1.q_ItoC).as_matrix().T
            d_r.append(Rotation.from_matrix(R1 @ R0.T).as_rotvec())
            d_p.append(c1.p_IinC - c0.p_IinC)
            assert c1.timeshift_cam_imu == dt
    for vals, key in ((d_dt, "timeoffset"), (d_f, "focal_center"), (d_d, "distortion"),
                      (d_r, "rotation"), (d_p, "position")):
        std = np.std(np.asarray(vals), axis=0)
        assert np.all(np.abs(std / PERTURB_STD[key] - 1) < 0.12), (key, std)


def test_seeds_select_map_perturbation_and_noise():
    base = dict(sim_do_perturbation=True)
    a = Simulator(make_options(HANDHELD, **base), duration=2.0)
    b = Simulator(make_options(HANDHELD, sim_seed_measurements=1, **base), duration=2.0)
    c = Simulator(make_options(HANDHELD, sim_seed_state_init=1, **base), duration=2.0)
    d = Simulator(make_options(HANDHELD, sim_seed_preturb=1, **base), duration=2.0)
    assert np.array_equal(a.map_points, b.map_points)
    assert not np.array_equal(a.imu_wm, b.imu_wm)
    assert not np.array_equal(a.camera_frame(0)[2][0][1], b.camera_frame(0)[2][0][1])
    assert a.map_points.shape != c.map_points.shape or not np.allclose(a.map_points, c.map_points)
    assert np.array_equal(a.imu_wm, c.imu_wm)
    assert a.perturbed_calib_dt == b.perturbed_calib_dt == c.perturbed_calib_dt != d.perturbed_calib_dt
    assert np.array_equal(a.true_cameras[0].intrinsics, d.true_cameras[0].intrinsics)
    # A shorter run sees the beginning of the same map.
    e = Simulator(make_options(HANDHELD, **base), duration=1.0)
    assert np.array_equal(e.map_points, a.map_points[: e.map_points.shape[0]])


def _digest(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(folder).iterdir()) if p.is_file()}


def test_same_seed_gives_byte_identical_recording(tmp_path):
    opts = lambda **kw: make_options(HANDHELD, cams=[make_camera(0), make_camera(1)],  # noqa: E731
                                     sim_do_perturbation=True, **kw)
    Simulator(opts(), duration=3.0).write_recording(tmp_path / "a")
    Simulator(opts(), duration=3.0).write_recording(tmp_path / "b")
    Simulator(opts(sim_seed_measurements=9), duration=3.0).write_recording(tmp_path / "c")
    da, db, dc = _digest(tmp_path / "a"), _digest(tmp_path / "b"), _digest(tmp_path / "c")
    assert set(da) >= {"imu.csv", "tracks_cam0.csv", "tracks_cam1.csv", "map.csv",
                       "groundtruth.csv", "calibration_true.yaml", "calibration_perturbed.yaml"}
    assert da == db
    for name in ("map.csv", "calibration_true.yaml", "calibration_perturbed.yaml"):
        assert da[name] == dc[name]
    for name in ("imu.csv", "tracks_cam0.csv", "tracks_cam1.csv", "groundtruth.csv"):
        assert da[name] != dc[name]


# ------------------------------------------------------------------ bad input
def test_bad_options_and_files_are_rejected(tmp_path):
    with pytest.raises(SimulationError, match="sim_freq_imu"):
        Simulator(make_options(HANDHELD, sim_freq_imu=0.0))
    with pytest.raises(SimulationError, match="sim_max_feature_gen_dist"):
        Simulator(make_options(HANDHELD, sim_min_feature_gen_dist=8.0))
    with pytest.raises(SimulationError, match="not found"):
        Simulator(make_options(tmp_path / "nope.txt"))
    with pytest.raises(SimulationError, match="sim_distance_threshold"):
        Simulator(make_options(HANDHELD, sim_distance_threshold=1e4))
    with pytest.raises(SimulationError, match="no cameras"):
        Simulator(SimOptions(sim_traj_path=str(HANDHELD)))
    bad = tmp_path / "bad.txt"
    bad.write_text("0 0 0 0 0 0 0 1\n0.05 0 0 0 0 0 0 1\n0.1 nan 0 0 0 0 0 1\n0.15 0 0 0 0 0 0 1\n")
    with pytest.raises(ValueError, match=r"bad\.txt:3: NaN"):
        Simulator(make_options(bad))
