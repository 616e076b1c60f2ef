"""Small analytic visual-inertial scenarios for testing the initializers.

The trajectory is smooth and closed-form: position a sum of sinusoids, orientation
``R_ItoG = exp_so3(phi(t))`` with a sinusoidal rotation vector, so the angular velocity
``w_I = Jr(phi) phi_dot`` and the acceleration are exact at every sample. Landmarks are
spawned in front of the cameras and observed with exact bearings (optionally pixel noise on
the raw pixels). Independent of the simulator in ``openvins_py.sim``.
"""
from dataclasses import dataclass, field

import numpy as np

from ..cam import make_camera
from ..utils.quat_ops import Jr_so3, exp_so3, rot_2_quat
from ..utils.sensor_calib import CameraCalib, ImuNoises


# rpng_sim cam0 extrinsic (Kalibr T_imu_cam = [R_CtoI | p_CinI]) and intrinsics
_R_CtoI = np.array([[0.0148655429818, -0.999880929698, 0.00414029679422],
                    [0.999557249008, 0.0149672133247, 0.025715529948],
                    [-0.0257744366974, 0.00375618835797, 0.999660727178]])
_p_CinI = np.array([-0.0216401454975, -0.064676986768, 0.00981073058949])


def default_camera(cam_id=0, baseline=0.0):
    """An EuRoC-like radtan camera with the rpng_sim extrinsic (shifted by ``baseline`` m)."""
    U, _, Vt = np.linalg.svd(_R_CtoI)
    R_CtoI = U @ Vt
    R_ItoC = R_CtoI.T
    p_CinI = _p_CinI + np.array([0.0, baseline, 0.0])
    return CameraCalib(cam_id=cam_id, model="radtan",
                       intrinsics=np.array([458.654, 457.296, 367.215, 248.375]),
                       distortion=np.array([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]),
                       resolution=(752, 480), q_ItoC=rot_2_quat(R_ItoC),
                       p_IinC=-R_ItoC @ p_CinI)


@dataclass
class AnalyticTrajectory:
    """``p(t) = p_amp sin(p_freq t + p_phase) + p_lin t`` and
    ``phi(t) = r_amp sin(r_freq t + r_phase) + r_bias`` per axis."""
    p_amp: np.ndarray = field(default_factory=lambda: np.array([1.2, 0.8, 0.3]))
    p_freq: np.ndarray = field(default_factory=lambda: np.array([0.9, 1.3, 1.7]))
    p_phase: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.5, 1.0]))
    p_lin: np.ndarray = field(default_factory=lambda: np.array([0.3, 0.0, 0.0]))
    r_amp: np.ndarray = field(default_factory=lambda: np.array([0.25, 0.2, 0.45]))
    r_freq: np.ndarray = field(default_factory=lambda: np.array([0.8, 1.1, 0.6]))
    r_phase: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.3, 0.2]))
    r_bias: np.ndarray = field(default_factory=lambda: np.array([0.1, -0.2, 0.3]))
    t_still: float = 0.0  # the platform rests until this time (smooth start after it)
    t_blend: float = 1.0  # duration of the C2 start-up blend [s]

    def _s(self, t):
        # time warp: s = 0 while still, then s = t - t_still - t_blend / 2 after a C2 blend
        if self.t_still <= 0.0:
            return t, 1.0, 0.0
        u = t - self.t_still
        if u <= 0.0:
            return 0.0, 0.0, 0.0
        tau = self.t_blend
        if u >= tau:
            return u - 0.5 * tau, 1.0, 0.0
        # s = tau f(u / tau), f(x) = x^3 - x^4 / 2: f(1) = 1/2, f'(1) = 1, f''(1) = 0
        x = u / tau
        return tau * (x ** 3 - 0.5 * x ** 4), 3 * x ** 2 - 2 * x ** 3, (6 * x - 6 * x ** 2) / tau

    def pose(self, t):
        """``(R_GtoI, p_IinG, v_IinG, a_G, w_I)`` at time ``t``."""
        s, ds, dds = self._s(t)
        arg = self.p_freq * s + self.p_phase
        p = self.p_amp * np.sin(arg) + self.p_lin * s - self.p_amp * np.sin(self.p_phase)
        dp = self.p_amp * self.p_freq * np.cos(arg) + self.p_lin
        ddp = -self.p_amp * self.p_freq ** 2 * np.sin(arg)
        v = dp * ds
        a = ddp * ds * ds + dp * dds
        rarg = self.r_freq * s + self.r_phase
        phi = self.r_amp * np.sin(rarg) + self.r_bias
        dphi = self.r_amp * self.r_freq * np.cos(rarg) * ds
        R_ItoG = exp_so3(phi)
        w_I = Jr_so3(phi) @ dphi
        return R_ItoG.T, p, v, a, w_I


@dataclass
class Scenario:
    imu: np.ndarray
    features: dict
    cameras: list
    trajectory: AnalyticTrajectory
    bias_g: np.ndarray
    bias_a: np.ndarray
    gravity_mag: float
    landmarks: np.ndarray
    frame_times: np.ndarray
    bias_g_t: np.ndarray = None  # true gyro bias at every IMU sample
    bias_a_t: np.ndarray = None  # true accel bias at every IMU sample

    def bias(self, t):
        """True ``(b_g, b_a)`` at the IMU sample nearest ``t``."""
        i = int(np.argmin(np.abs(self.imu[:, 0] - t)))
        return self.bias_g_t[i], self.bias_a_t[i]

    def truth(self, t):
        """True ``(R_GtoI, p_IinG, v_IinG)`` at ``t``."""
        R, p, v, _, _ = self.trajectory.pose(t)
        return R, p, v


def make_scenario(t_end=3.0, imu_rate=400.0, cam_rate=10.0, n_landmarks=120, seed=0,
                  bias_g=(0.0, 0.0, 0.0), bias_a=(0.0, 0.0, 0.0), gravity_mag=9.81,
                  imu_noises=None, sigma_pix=0.0, trajectory=None, cameras=None,
                  spawn_times=None, depth_range=(2.0, 6.0)):
    """Build IMU data and feature tracks on ``[0, t_end]``.

    ``imu_noises`` (:class:`ImuNoises`) adds white noise (``sigma/sqrt(dt)`` per sample) and
    bias random walks starting at ``bias_g/bias_a``; None gives exact measurements.
    Landmarks are spawned at ``spawn_times`` (default: a few times across the run) at random
    pixels and depths in front of camera 0; every camera observes each landmark at every
    frame where it projects inside the image in front of the camera.
    """
    rng = np.random.default_rng(seed)
    traj = AnalyticTrajectory() if trajectory is None else trajectory
    cams = [default_camera()] if cameras is None else cameras
    g = np.array([0.0, 0.0, gravity_mag])
    n_imu = int(round(t_end * imu_rate)) + 1
    t_imu = np.arange(n_imu) / imu_rate
    imu = np.zeros((n_imu, 7))
    bg = np.array(bias_g, dtype=float)
    ba = np.array(bias_a, dtype=float)
    bg_t = np.tile(bg, (n_imu, 1))
    ba_t = np.tile(ba, (n_imu, 1))
    dt = 1.0 / imu_rate
    if imu_noises is not None:
        bg_t = bg + np.vstack([np.zeros(3), np.cumsum(
            imu_noises.sigma_wb * np.sqrt(dt) * rng.standard_normal((n_imu - 1, 3)), axis=0)])
        ba_t = ba + np.vstack([np.zeros(3), np.cumsum(
            imu_noises.sigma_ab * np.sqrt(dt) * rng.standard_normal((n_imu - 1, 3)), axis=0)])
    for i, t in enumerate(t_imu):
        R, _, _, a, w = traj.pose(t)
        imu[i, 0] = t
        imu[i, 1:4] = w + bg_t[i]
        imu[i, 4:7] = R @ (a + g) + ba_t[i]
    if imu_noises is not None:
        imu[:, 1:4] += imu_noises.sigma_w / np.sqrt(dt) * rng.standard_normal((n_imu, 3))
        imu[:, 4:7] += imu_noises.sigma_a / np.sqrt(dt) * rng.standard_normal((n_imu, 3))
    n_cam = int(np.floor(t_end * cam_rate + 1e-9)) + 1
    frame_times = np.arange(n_cam) / cam_rate
    models = [make_camera(c.model, c.intrinsics, c.distortion, c.resolution) for c in cams]
    from ..utils.quat_ops import quat_2_rot
    R_ItoC = [quat_2_rot(np.asarray(c.q_ItoC, float)) for c in cams]
    p_IinC = [np.asarray(c.p_IinC, float) for c in cams]
    # spawn landmarks from camera 0
    if spawn_times is None:
        spawn_times = np.linspace(0.0, t_end, 7)
    per = int(np.ceil(n_landmarks / len(spawn_times)))
    lms = []
    cam0 = models[0]
    for ts in spawn_times:
        R, p, _, _, _ = traj.pose(ts)
        uv = np.column_stack([rng.uniform(30, cam0.width - 30, per),
                              rng.uniform(30, cam0.height - 30, per)])
        uvn = cam0.undistort(uv)
        depth = rng.uniform(depth_range[0], depth_range[1], per)
        p_C = np.column_stack([uvn * depth[:, None], depth])
        p_I = (p_C - p_IinC[0]) @ R_ItoC[0]          # R_ItoC^T (p_C - p_IinC)
        lms.append(p_I @ R + p)                        # R_GtoI^T p_I + p_IinG
    landmarks = np.vstack(lms)[:n_landmarks]
    features = {}
    for t in frame_times:
        R, p, _, _, _ = traj.pose(t)
        for ci, cam in enumerate(models):
            p_C = (landmarks - p) @ R.T @ R_ItoC[ci].T + p_IinC[ci]
            front = p_C[:, 2] > 0.2
            uvn = np.full((landmarks.shape[0], 2), np.nan)
            uvn[front] = p_C[front, :2] / p_C[front, 2:3]
            ok = front & (np.abs(uvn[:, 0]) < 1.2) & (np.abs(uvn[:, 1]) < 1.0)
            uv = np.full_like(uvn, np.nan)
            if ok.any():
                uv[ok] = cam.distort(uvn[ok])
            ok &= cam.in_image(np.nan_to_num(uv, nan=-1e9))
            for j in np.nonzero(ok)[0]:
                uv_raw = uv[j] + sigma_pix * rng.standard_normal(2)
                uv_n = cam.undistort(uv_raw) if sigma_pix > 0 else uvn[j]
                per_cam = features.setdefault(int(j), {}).setdefault(ci, ([], [], []))
                per_cam[0].append(t)
                per_cam[1].append(uv_raw)
                per_cam[2].append(uv_n)
    for fid in features:
        for ci in features[fid]:
            ts_, uvr, uvn_ = features[fid][ci]
            features[fid][ci] = (np.array(ts_), np.array(uvr).reshape(-1, 2),
                                 np.array(uvn_).reshape(-1, 2))
    return Scenario(imu=imu, features=features, cameras=cams, trajectory=traj,
                    bias_g=bg_t[-1], bias_a=ba_t[-1], gravity_mag=gravity_mag,
                    landmarks=landmarks, frame_times=frame_times, bias_g_t=bg_t, bias_a_t=ba_t)


def truncate_features(features, t_end):
    """Tracks observed up to ``t_end`` (inclusive)."""
    out = {}
    for fid, per_cam in features.items():
        for ci, (t, uvr, uvn) in per_cam.items():
            m = t <= t_end + 1e-9
            if m.any():
                out.setdefault(fid, {})[ci] = (t[m], uvr[m], uvn[m])
    return out


__all__ = ["AnalyticTrajectory", "Scenario", "make_scenario", "default_camera",
           "truncate_features", "ImuNoises"]
