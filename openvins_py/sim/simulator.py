"""Visual-inertial simulator (seed page "Visual-Inertial Simulator").

From a trajectory file an SE(3) B-spline is built; the spline gives the true IMU readings and
the poses at which a random point map is projected into every camera.

Clocks and conventions:
- The spline and the IMU live in the IMU clock. A camera frame taken at IMU time ``t_imu`` is
  stamped in the camera clock ``t_cam = t_imu - dt`` with the true Kalibr time shift
  ``dt = timeshift_cam_imu`` (``t_imu = t_cam + timeshift_cam_imu``), one value for all cameras
  (cam0's, as in OpenVINS).
- IMU model (seed, "Inertial Measurements"):
  ``w_m = w_I + b_g + n_g`` and ``a_m = R_GtoI (a_G + g) + b_a + n_a`` with ``g = [0, 0, gravity_mag]``
  (the seed's ``a + R_GtoI g``), white noise ``sigma / sqrt(dt)`` and bias random walk
  ``sigma_b * sqrt(dt)`` per IMU step, per scalar. Biases start at zero. With IMU intrinsics
  (``options.imu_intrinsics``, seed "Analytical Propagation") the readings are those of the
  true intrinsics: ``a_m = (R_a D_a)^-1 a_I + b_a + n_a``, ``w_m = (R_w D_w)^-1 w_I + T_g a_I + b_g + n_g``.
- Map generation (OpenVINS): every ``1/sim_freq_cam`` from the spline start, each camera must see
  ``num_pts`` map points; the missing ones are created along random pixel rays at a random depth
  in ``[sim_min_feature_gen_dist, sim_max_feature_gen_dist]``. Points are visible if in front
  (``0.1 m <= z <= sim_max_feature_gen_dist``), inside the field of view and inside the image.
  Pixel noise ``sigma_pix`` is added to the raw pixels (a noisy pixel may fall slightly outside
  the image, as in OpenVINS).
- Randomness: ``sim_seed_state_init`` -> map, ``sim_seed_preturb`` -> calibration perturbation
  (cameras, then the IMU intrinsics when calibrated),
  ``sim_seed_measurements`` -> IMU and pixel noise (independent child streams per sensor).
"""
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..cam.kernels import MODEL_EQUI, MODEL_RADTAN
from ..cam.models import make_camera
from ..utils.quat_ops import exp_so3, quat_2_rot, rot_2_quat
from . import kernels as _k
from .bspline import BsplineSE3
from .options import SimOptions

__all__ = ["Simulator", "SimulationError", "synthesize_imu", "perturb_calibration",
           "perturb_imu_intrinsics", "imu_readings_through_intrinsics", "PERTURB_STD",
           "PERTURB_IMU_STD", "MIN_FEATURE_DEPTH"]

# Standard deviations of the calibration perturbation (OpenVINS simulator values).
PERTURB_STD = {
    "timeoffset": 0.01,      # [s]
    "focal_center": 1.0,     # fx, fy, cx, cy [px]
    "distortion": 0.005,     # each of the 4 coefficients
    "rotation": 0.001,       # [rad] per axis, R_ItoC <- exp(w) R_ItoC
    "position": 0.01,        # [m] per axis of p_IinC
}
# Standard deviations of the IMU intrinsics perturbation (OpenVINS v2.7 simulator values): each
# entry of D_w, D_a and T_g, and the calibrated rotation R <- exp(w) R per axis [rad].
PERTURB_IMU_STD = {"dw": 0.004, "da": 0.004, "tg": 0.004, "rotation": 0.002}
# Points nearer than this along the optical axis are not projected.
MIN_FEATURE_DEPTH = 0.1
# Map generation retries per frame when new points fail the visibility test.
_MAX_GEN_ROUNDS = 50

_MODEL_CODES = {"radtan": MODEL_RADTAN, "equidistant": MODEL_EQUI, "fisheye": MODEL_EQUI}


class SimulationError(ValueError):
    """The simulator cannot run with these options or this trajectory."""


# ---------------------------------------------------------------------------------- helpers
def synthesize_imu(w_true, a_true, dt, noises, rng):
    """Corrupt true IMU readings ``(N,3)`` with white noise and random-walk biases.

    Per step and per scalar: ``b_k = b_{k-1} + sigma_b sqrt(dt) xi`` (``b_0 = 0``) and
    ``m_k = true_k + b_k + sigma / sqrt(dt) xi``. One ``(N,12)`` block of standard normals is
    drawn from ``rng`` (columns: gyro bias, accel bias, gyro white, accel white), so the result
    depends only on the generator state and ``N``.
    Returns ``(w_m, a_m, b_g, b_a)``.
    """
    w_true = np.asarray(w_true, dtype=np.float64)
    a_true = np.asarray(a_true, dtype=np.float64)
    n = w_true.shape[0]
    xi = rng.standard_normal((n, 12))
    sdt = math.sqrt(dt)
    steps_g = noises.sigma_wb * sdt * xi[:, 0:3]
    steps_a = noises.sigma_ab * sdt * xi[:, 3:6]
    steps_g[0] = 0.0
    steps_a[0] = 0.0
    b_g = np.cumsum(steps_g, axis=0)
    b_a = np.cumsum(steps_a, axis=0)
    w_m = w_true + b_g + (noises.sigma_w / sdt) * xi[:, 6:9]
    a_m = a_true + b_a + (noises.sigma_a / sdt) * xi[:, 9:12]
    return w_m, a_m, b_g, b_a


def perturb_calibration(cameras, calib_dt, rng, std=None):
    """Perturbed copies of the camera calibrations and the time offset (draw order as OpenVINS:
    time offset, then per camera 4 focal/center, 4 distortion, 3 rotation, 3 position)."""
    std = dict(PERTURB_STD if std is None else std)
    dt_out = float(calib_dt) + std["timeoffset"] * rng.standard_normal()
    out = []
    for cam in cameras:
        c = cam.copy()
        c.intrinsics = np.asarray(c.intrinsics, float) + std["focal_center"] * rng.standard_normal(4)
        c.distortion = np.asarray(c.distortion, float) + std["distortion"] * rng.standard_normal(4)
        w = std["rotation"] * rng.standard_normal(3)
        R_ItoC = exp_so3(w) @ quat_2_rot(np.ascontiguousarray(c.q_ItoC, dtype=np.float64))
        c.q_ItoC = rot_2_quat(np.ascontiguousarray(R_ItoC))
        c.p_IinC = np.asarray(c.p_IinC, float) + std["position"] * rng.standard_normal(3)
        c.timeshift_cam_imu = dt_out
        out.append(c)
    return out, dt_out


def perturb_imu_intrinsics(intrinsics, rng, g_sensitivity, std=None):
    """A perturbed copy of :class:`ImuIntrinsics` (draw order as OpenVINS: 6 D_w and 6 D_a
    entries interleaved, the model's rotation (R_GYROtoIMU for kalibr, R_ACCtoIMU for rpng),
    then the 9 T_g entries with ``g_sensitivity``)."""
    std = dict(PERTURB_IMU_STD if std is None else std)
    out = intrinsics.copy()
    dw, da = np.array(out.dw, float), np.array(out.da, float)
    for j in range(6):
        dw[j] += std["dw"] * rng.standard_normal()
        da[j] += std["da"] * rng.standard_normal()
    out.dw, out.da = dw, da
    w = std["rotation"] * rng.standard_normal(3)
    if out.model == "kalibr":
        out.q_GYROtoIMU = rot_2_quat(np.ascontiguousarray(exp_so3(w) @ out.R_GYROtoIMU()))
    else:
        out.q_ACCtoIMU = rot_2_quat(np.ascontiguousarray(exp_so3(w) @ out.R_ACCtoIMU()))
    if g_sensitivity:
        out.tg = np.asarray(out.tg, float) + std["tg"] * rng.standard_normal(9)
    return out


def imu_readings_through_intrinsics(w_I, a_I, intrinsics):
    """Noise-free raw readings ``(w, a)`` (N,3) of an IMU with ``intrinsics`` whose frame turns
    at ``w_I`` and feels the specific force ``a_I``: the inverse of the correction
    ``a_I = R_a D_a a``, ``w_I = R_w D_w (w - T_g a_I)``."""
    RwDw = intrinsics.R_GYROtoIMU() @ intrinsics.Dw()
    RaDa = intrinsics.R_ACCtoIMU() @ intrinsics.Da()
    a = np.linalg.solve(RaDa, np.asarray(a_I, float).T).T
    w = np.linalg.solve(RwDw, np.asarray(w_I, float).T).T + np.asarray(a_I, float) @ intrinsics.Tg().T
    return np.ascontiguousarray(w), np.ascontiguousarray(a)


def _fov_radius(cam_model, width, height, model_code, samples=64):
    """Largest normalized radius of the image border (2 % margin); inf when part of a fisheye
    border lies at or beyond 90 degrees (the in-front test then bounds the field of view)."""
    s = np.linspace(0.0, 1.0, samples)
    w, h = float(width), float(height)
    border = np.concatenate([
        np.stack([s * w, np.zeros_like(s)], 1), np.stack([s * w, np.full_like(s, h)], 1),
        np.stack([np.zeros_like(s), s * h], 1), np.stack([np.full_like(s, w), s * h], 1)])
    uvn = cam_model.undistort(np.ascontiguousarray(border))
    finite = np.all(np.isfinite(uvn), axis=1)
    if not np.all(finite) and model_code == MODEL_EQUI:
        return math.inf
    if not np.any(finite):
        raise SimulationError("simulator: cannot undistort the image border of a camera "
                              "(distortion coefficients unusable)")
    return 1.02 * float(np.max(np.linalg.norm(uvn[finite], axis=1)))


@dataclass
class _SimCamera:
    """Numeric view of one true camera used by the kernels."""
    calib: object      # CameraCalib
    model_code: int
    calib8: np.ndarray
    R_ItoC: np.ndarray
    p_IinC: np.ndarray
    width: int
    height: int
    fov_radius: float
    model: object      # cam.models camera (for undistortion when generating points)


def _check_options(o):
    def positive(name):
        v = getattr(o, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise SimulationError(f"simulator: option '{name}' must be a positive number, got {v!r}")
    for name in ("sim_freq_cam", "sim_freq_imu", "sim_min_feature_gen_dist",
                 "sim_max_feature_gen_dist", "gravity_mag"):
        positive(name)
    if o.sim_max_feature_gen_dist <= o.sim_min_feature_gen_dist:
        raise SimulationError(
            f"simulator: 'sim_max_feature_gen_dist' ({o.sim_max_feature_gen_dist}) must exceed "
            f"'sim_min_feature_gen_dist' ({o.sim_min_feature_gen_dist})")
    if o.sim_min_feature_gen_dist < MIN_FEATURE_DEPTH:
        raise SimulationError(f"simulator: 'sim_min_feature_gen_dist' must be >= {MIN_FEATURE_DEPTH}")
    if not (isinstance(o.num_pts, (int, np.integer)) and o.num_pts > 0):
        raise SimulationError(f"simulator: option 'num_pts' must be a positive integer, got {o.num_pts!r}")
    if not (math.isfinite(o.sigma_pix) and o.sigma_pix >= 0):
        raise SimulationError(f"simulator: 'up_msckf_sigma_px' must be >= 0, got {o.sigma_pix!r}")
    if not math.isfinite(o.sim_distance_threshold):
        raise SimulationError("simulator: 'sim_distance_threshold' must be finite")
    if not o.cameras:
        raise SimulationError("simulator: no cameras in the options (SimOptions.cameras is empty)")
    n = o.imu_noises
    for name in ("sigma_w", "sigma_wb", "sigma_a", "sigma_ab"):
        v = getattr(n, name)
        if not (math.isfinite(v) and v >= 0):
            raise SimulationError(f"simulator: IMU noise '{name}' must be >= 0, got {v!r}")


# ---------------------------------------------------------------------------------- simulator
class Simulator:
    """Generates IMU readings and feature bearings along a B-spline trajectory.

    Parameters
    ----------
    options : SimOptions
        ``sim_*`` keys, ``num_pts``, ``sigma_pix``, ``gravity_mag``, ``max_cameras``,
        ``imu_noises`` and the *true* ``cameras`` (``cameras[0].timeshift_cam_imu`` is the true
        camera-IMU time offset).
    traj_path : path, optional
        Overrides ``options.sim_traj_path``.
    duration : float, optional
        Simulate only ``duration`` seconds after the start (the map is still built from the
        spline start, so a shorter run sees a prefix of the same map).
    spline : BsplineSE3, optional
        Use this spline instead of reading a file.

    Everything is generated at construction (deterministic for given seeds); the accessors
    below only read the results.
    """

    def __init__(self, options: SimOptions, traj_path=None, duration=None, spline=None):
        _check_options(options)
        self.options = options
        if spline is None:
            path = traj_path if traj_path is not None else options.sim_traj_path
            if not path:
                raise SimulationError("simulator: no trajectory (option 'sim_traj_path' is empty)")
            if not Path(path).is_file():
                raise SimulationError(f"simulator: trajectory file not found: {path} "
                                      f"(option 'sim_traj_path')")
            spline = BsplineSE3.from_file(path, interpolate=bool(options.sim_spline_interpolate))
        self.spline = spline
        self.gravity = np.array([0.0, 0.0, float(options.gravity_mag)])

        ncam = len(options.cameras)
        if options.max_cameras and options.max_cameras > 0:
            ncam = min(ncam, int(options.max_cameras))
        self.true_cameras = [c.copy() for c in options.cameras[:ncam]]
        self.true_calib_dt = float(self.true_cameras[0].timeshift_cam_imu)
        for c in self.true_cameras:
            c.timeshift_cam_imu = self.true_calib_dt
        self._cams = [self._make_sim_camera(c) for c in self.true_cameras]

        # Calibration handed to the estimator.
        if options.sim_do_perturbation:
            rng_p = np.random.default_rng(options.sim_seed_preturb)
            self.perturbed_cameras, self.perturbed_calib_dt = perturb_calibration(
                self.true_cameras, self.true_calib_dt, rng_p)
        else:
            self.perturbed_cameras = [c.copy() for c in self.true_cameras]
            self.perturbed_calib_dt = self.true_calib_dt
        self.true_imu_intrinsics = options.imu_intrinsics.copy()
        if options.sim_do_perturbation and options.calib_imu_intrinsics:
            self.perturbed_imu_intrinsics = perturb_imu_intrinsics(
                self.true_imu_intrinsics, rng_p, bool(options.calib_imu_g_sensitivity))
        else:
            self.perturbed_imu_intrinsics = self.true_imu_intrinsics.copy()

        self._build_time_grid(duration)
        self._generate_map()
        self._generate_imu()
        self._generate_camera()
        self._imu_cursor = 0
        self._cam_cursor = 0

    # ------------------------------------------------------------------ setup
    def _make_sim_camera(self, c):
        key = str(c.model).strip().lower()
        if key not in _MODEL_CODES:
            raise SimulationError(f"simulator: camera {c.cam_id} has unknown model {c.model!r} "
                                  f"(radtan or equidistant)")
        code = _MODEL_CODES[key]
        width, height = int(c.resolution[0]), int(c.resolution[1])
        model = make_camera(key, c.intrinsics, c.distortion, (width, height))
        R_ItoC = quat_2_rot(np.ascontiguousarray(c.q_ItoC, dtype=np.float64))
        return _SimCamera(c, code, np.ascontiguousarray(c.calib8, dtype=np.float64),
                          np.ascontiguousarray(R_ItoC), np.ascontiguousarray(c.p_IinC, dtype=np.float64),
                          width, height, _fov_radius(model, width, height, code), model)

    def _build_time_grid(self, duration):
        o = self.options
        sp = self.spline
        tol = sp.time_tolerance
        n_grid = int(math.floor((sp.end_time - sp.start_time) * o.sim_freq_cam + 1e-9)) + 1
        grid = sp.start_time + np.arange(n_grid) / o.sim_freq_cam
        grid = grid[grid <= sp.end_time + tol]
        if grid.size < 2:
            raise SimulationError(f"simulator: trajectory {sp.source} too short for one camera period")
        kin = sp.evaluate(grid)
        step = np.linalg.norm(np.diff(kin["p_IinG"], axis=0), axis=1)
        travelled = np.concatenate([[0.0], np.cumsum(step)])
        moved = np.nonzero(travelled > o.sim_distance_threshold)[0]
        if o.sim_distance_threshold <= 0:
            k_start = 0
        elif moved.size == 0:
            raise SimulationError(
                f"simulator: the trajectory {sp.source} never travels more than "
                f"sim_distance_threshold = {o.sim_distance_threshold} m (total {travelled[-1]:.3f} m)")
        else:
            k_start = int(moved[0])
        self.start_time = float(grid[k_start])
        t_end = sp.end_time
        if duration is not None:
            if not (math.isfinite(duration) and duration > 0):
                raise SimulationError(f"simulator: duration must be positive, got {duration!r}")
            t_end = min(t_end, self.start_time + float(duration))
        n_imu = int(math.floor((t_end - self.start_time) * o.sim_freq_imu + 1e-9)) + 1
        imu_t = self.start_time + np.arange(n_imu) / o.sim_freq_imu
        self.imu_times = imu_t[imu_t <= sp.end_time + tol]
        # Frames on the camera grid up to the last IMU reading (index arithmetic, not float
        # comparison: both grids start at start_time).
        span = (self.imu_times.size - 1) / o.sim_freq_imu
        k_end = min(k_start + int(math.floor(span * o.sim_freq_cam + 1e-9)), grid.size - 1)
        last = self.imu_times[-1]
        self._grid = grid[: k_end + 1]
        self._grid_R = kin["R_ItoG"][: k_end + 1]
        self._grid_p = kin["p_IinG"][: k_end + 1]
        self._k_start = k_start
        self.end_time = float(last)

    def _generate_map(self):
        o = self.options
        rng = np.random.default_rng(o.sim_seed_state_init)
        cap = 4096
        pts = np.empty((cap, 3))
        count = 0
        for k in range(self._grid.size):
            R_GtoI = np.ascontiguousarray(self._grid_R[k].T)
            p_IinG = np.ascontiguousarray(self._grid_p[k])
            for cam in self._cams:
                for _round in range(_MAX_GEN_ROUNDS):
                    seen = _k.count_visible(R_GtoI, p_IinG, cam.R_ItoC, cam.p_IinC, pts[:count],
                                            cam.model_code, cam.calib8, cam.width, cam.height,
                                            MIN_FEATURE_DEPTH, o.sim_max_feature_gen_dist,
                                            cam.fov_radius)
                    missing = o.num_pts - seen
                    if missing <= 0:
                        break
                    new = self._new_points(rng, cam, R_GtoI, p_IinG, missing)
                    if count + new.shape[0] > cap:
                        cap = max(2 * cap, count + new.shape[0])
                        grown = np.empty((cap, 3))
                        grown[:count] = pts[:count]
                        pts = grown
                    pts[count: count + new.shape[0]] = new
                    count += new.shape[0]
        self.map_points = np.ascontiguousarray(pts[:count])
        self.map_ids = np.arange(count, dtype=np.int64)

    def _new_points(self, rng, cam, R_GtoI, p_IinG, n):
        o = self.options
        u = rng.uniform(0.0, cam.width, n)
        v = rng.uniform(0.0, cam.height, n)
        depth = rng.uniform(o.sim_min_feature_gen_dist, o.sim_max_feature_gen_dist, n)
        uvn = cam.model.undistort(np.ascontiguousarray(np.stack([u, v], axis=1)))
        ok = np.all(np.isfinite(uvn), axis=1)
        p_FinC = depth[ok, None] * np.column_stack([uvn[ok], np.ones(int(ok.sum()))])
        p_FinI = (p_FinC - cam.p_IinC) @ cam.R_ItoC      # R_ItoC^T (p_FinC - p_IinC)
        return p_FinI @ R_GtoI + p_IinG                  # R_ItoG p_FinI + p_IinG

    def _generate_imu(self):
        o = self.options
        kin = self.spline.evaluate(self.imu_times)
        R = kin["R_ItoG"]
        self.imu_w_true = np.ascontiguousarray(kin["w_IinI"])
        # a_I = R_GtoI (a_G + g): the accelerometer reads specific force, g = [0, 0, +9.81].
        self.imu_a_true = np.einsum("nji,nj->ni", R, kin["a_IinG"] + self.gravity)
        seeds = np.random.SeedSequence(o.sim_seed_measurements).spawn(1 + len(self._cams))
        self._cam_rngs = [np.random.default_rng(s) for s in seeds[1:]]
        rng_imu = np.random.default_rng(seeds[0])
        w_read, a_read = self.imu_w_true, self.imu_a_true
        if not self.true_imu_intrinsics.is_ideal():
            w_read, a_read = imu_readings_through_intrinsics(w_read, a_read, self.true_imu_intrinsics)
        self.imu_wm, self.imu_am, self.imu_bg, self.imu_ba = synthesize_imu(
            w_read, a_read, 1.0 / o.sim_freq_imu, o.imu_noises, rng_imu)

    def _generate_camera(self):
        o = self.options
        frames_t = self._grid[self._k_start:]
        self.cam_times_imu = np.ascontiguousarray(frames_t)
        self.cam_times = self.cam_times_imu - self.true_calib_dt
        pts = self.map_points
        uv_buf = np.empty((pts.shape[0], 2))
        self._frames = []   # per frame: list over cameras of (ids (n,), uv (n,2))
        for k in range(self._k_start, self._grid.size):
            R_GtoI = np.ascontiguousarray(self._grid_R[k].T)
            p_IinG = np.ascontiguousarray(self._grid_p[k])
            per_cam = []
            for ci, cam in enumerate(self._cams):
                mask = _k.project_map(R_GtoI, p_IinG, cam.R_ItoC, cam.p_IinC, pts, cam.model_code,
                                      cam.calib8, cam.width, cam.height, MIN_FEATURE_DEPTH,
                                      o.sim_max_feature_gen_dist, cam.fov_radius, uv_buf)
                ids = np.nonzero(mask)[0].astype(np.int64)
                uv = uv_buf[ids].copy()
                if o.sigma_pix > 0:
                    uv += o.sigma_pix * self._cam_rngs[ci].standard_normal(uv.shape)
                per_cam.append((ids, uv))
            self._frames.append(per_cam)

    # ------------------------------------------------------------------ accessors
    @property
    def num_cameras(self):
        return len(self._cams)

    @property
    def num_imu(self):
        return int(self.imu_times.shape[0])

    @property
    def num_frames(self):
        return len(self._frames)

    @property
    def feature_map(self):
        """The map as a dict ``feature_id -> p_FinG (3,)``."""
        return {int(i): self.map_points[i].copy() for i in self.map_ids}

    def generate_imu(self):
        """All IMU readings: ``(t (N,), w_m (N,3), a_m (N,3))`` in the IMU clock."""
        return self.imu_times.copy(), self.imu_wm.copy(), self.imu_am.copy()

    def camera_frame(self, index):
        """Frame ``index``: ``(t_cam, t_imu, [(ids (n,), uv (n,2)) per camera])``."""
        return float(self.cam_times[index]), float(self.cam_times_imu[index]), self._frames[index]

    def get_next_imu(self):
        """Next IMU reading ``(t, w_m, a_m)``, or ``None`` after the last one."""
        j = self._imu_cursor
        if j >= self.num_imu:
            return None
        self._imu_cursor += 1
        return float(self.imu_times[j]), self.imu_wm[j].copy(), self.imu_am[j].copy()

    def get_next_cam(self):
        """Next camera frame ``(t_cam, cam_ids, feats)`` with ``feats[i]`` a list of
        ``(feature_id, u, v)`` for camera ``cam_ids[i]``; ``None`` after the last frame."""
        k = self._cam_cursor
        if k >= self.num_frames:
            return None
        self._cam_cursor += 1
        return self._cam_message(k)

    def _cam_message(self, k):
        feats = [[(int(i), float(uv[0]), float(uv[1])) for i, uv in zip(ids, uvs)]
                 for ids, uvs in self._frames[k]]
        return float(self.cam_times[k]), list(range(self.num_cameras)), feats

    def _imu_before_cam(self, j, k):
        # IMU j is at start + j/f_imu, frame k at start + k/f_cam (IMU clock); IMU first on ties.
        return j * self.options.sim_freq_cam <= k * self.options.sim_freq_imu

    def measurements(self):
        """All measurements in IMU-clock time order (IMU first on ties):
        ``('imu', t, w_m, a_m)`` and ``('cam', t_cam, cam_ids, feats)``."""
        j = 0
        k = 0
        while j < self.num_imu or k < self.num_frames:
            if k >= self.num_frames or (j < self.num_imu and self._imu_before_cam(j, k)):
                yield "imu", float(self.imu_times[j]), self.imu_wm[j].copy(), self.imu_am[j].copy()
                j += 1
            else:
                t, ids, feats = self._cam_message(k)
                yield "cam", t, ids, feats
                k += 1

    def get_state(self, t_imu):
        """True state at IMU time ``t_imu``: ``[t, q_GtoI (4, JPL), p_IinG, v_IinG, b_g, b_a]``
        (17 values); biases are linearly interpolated between IMU samples."""
        return self.get_states(np.array([float(t_imu)]))[0]

    def get_states(self, times):
        """:meth:`get_state` for an array of times: ``(M,17)``."""
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        kin = self.spline.evaluate(t)
        out = np.empty((t.shape[0], 17))
        out[:, 0] = t
        for m in range(t.shape[0]):
            out[m, 1:5] = rot_2_quat(np.ascontiguousarray(kin["R_ItoG"][m].T))
        out[:, 5:8] = kin["p_IinG"]
        out[:, 8:11] = kin["v_IinG"]
        for a in range(3):
            out[:, 11 + a] = np.interp(t, self.imu_times, self.imu_bg[:, a])
            out[:, 14 + a] = np.interp(t, self.imu_times, self.imu_ba[:, a])
        return out

    def visible_counts(self):
        """``(num_frames, num_cameras)`` number of features measured per frame and camera."""
        return np.array([[ids.shape[0] for ids, _ in f] for f in self._frames], dtype=np.int64)

    # ------------------------------------------------------------------ export
    def write_recording(self, out_dir, info=None):
        """Write the measurement recording (see ``openvins_py.datasets.recording``)."""
        from ..datasets.recording import write_recording
        tracks = []
        for ci in range(self.num_cameras):
            ids = [f[ci][0] for f in self._frames]
            uvs = [f[ci][1] for f in self._frames]
            tracks.append((self.cam_times, ids, uvs))
        gt = self.get_states(self.imu_times)
        meta = {
            "trajectory": str(self.spline.source),
            "start_time": float(self.start_time),
            "end_time": float(self.end_time),
            "sim_freq_imu": float(self.options.sim_freq_imu),
            "sim_freq_cam": float(self.options.sim_freq_cam),
            "num_cameras": self.num_cameras,
            "gravity_mag": float(self.options.gravity_mag),
            "sim_seed_state_init": int(self.options.sim_seed_state_init),
            "sim_seed_preturb": int(self.options.sim_seed_preturb),
            "sim_seed_measurements": int(self.options.sim_seed_measurements),
            "sim_do_perturbation": bool(self.options.sim_do_perturbation),
        }
        if info:
            meta.update(info)
        write_recording(out_dir, self.imu_times, self.imu_wm, self.imu_am, tracks,
                        self.map_ids, self.map_points, gt,
                        (self.true_cameras, self.true_calib_dt),
                        (self.perturbed_cameras, self.perturbed_calib_dt), meta)
