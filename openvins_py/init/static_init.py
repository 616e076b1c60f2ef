"""Static initializer: gravity alignment and biases from a stationary IMU window."""
import time

import numpy as np

from ..utils.quat_ops import rot_2_quat
from .qcls import gravity_aligned_rotation
from .result import InitResult


def _check_imu(imu_data, owner):
    imu = np.ascontiguousarray(imu_data, dtype=np.float64)
    if imu.ndim != 2 or imu.shape[1] != 7:
        raise ValueError(f"{owner}: imu_data must be (N, 7) [t, wx, wy, wz, ax, ay, az], "
                         f"got shape {imu.shape}")
    if imu.shape[0] > 1 and np.any(np.diff(imu[:, 0]) < 0.0):
        raise ValueError(f"{owner}: imu_data timestamps must be non-decreasing")
    return imu


class StaticInitializer:
    """Initialize from a stationary IMU window (the platform at rest, then optionally a jerk).

    The last ``init_window_time`` seconds of IMU are split into an older and a newer half.
    The accelerometer excitation of a half is ``sqrt(sum ||a_i - mean||^2 / (n - 1))``.
    With ``wait_for_jerk`` the older half must be still (excitation below ``init_imu_thresh``)
    and the newer half excited (above it): the state is returned at the end of the older half.
    Without it both halves must be still and the state is returned at the newest reading.

    The stationary window gives: ``R_GtoI`` with the global z axis along the mean specific
    force (yaw zero, :func:`gravity_aligned_rotation`), ``v = 0``, ``p = 0``,
    ``b_g`` = mean gyro, ``b_a = mean accel - R_GtoI [0, 0, g]`` (the bias component along
    gravity only: the horizontal components are not separable from roll/pitch).

    Covariance (error order ``[dtheta, p, v, b_g, b_a]``, block diagonal): roll/pitch and yaw
    standard deviations ``sigma_tilt`` / ``sigma_yaw`` about the global axes (rotated into the
    IMU frame), ``sigma_pos``, ``sigma_vel``, ``b_g`` from the sample std of the mean gyro
    (floored at ``sigma_bg_min``) and ``sigma_ba``.
    """

    def __init__(self, options, sigma_tilt=0.02, sigma_yaw=0.02, sigma_pos=1e-3,
                 sigma_vel=0.01, sigma_bg_min=1e-4, sigma_ba=0.05):
        self.options = options
        self.sigma_tilt = float(sigma_tilt)
        self.sigma_yaw = float(sigma_yaw)
        self.sigma_pos = float(sigma_pos)
        self.sigma_vel = float(sigma_vel)
        self.sigma_bg_min = float(sigma_bg_min)
        self.sigma_ba = float(sigma_ba)
        self.reason = ""
        self.last_excitation = (np.nan, np.nan)

    @staticmethod
    def excitation(acc):
        """Accelerometer excitation ``sqrt(sum ||a_i - mean||^2 / (n - 1))``."""
        if acc.shape[0] < 2:
            return np.inf
        dev = acc - acc.mean(axis=0)
        return float(np.sqrt(np.sum(dev * dev) / (acc.shape[0] - 1)))

    def initialize(self, imu_data, disparity=None, wait_for_jerk=True):
        """Try to initialize; return :class:`InitResult` or None (then ``self.reason`` says why).

        ``disparity``: average feature disparity (px) over the stationary window (the older
        half when waiting for a jerk, the whole window otherwise), or None without tracks;
        it must stay below ``init_max_disparity``.
        """
        t_begin = time.perf_counter()
        opt = self.options
        imu = _check_imu(imu_data, "StaticInitializer.initialize")
        window = float(opt.init_window_time)
        thresh = float(opt.init_imu_thresh)
        if imu.shape[0] < 2 or imu[-1, 0] - imu[0, 0] < window:
            have = 0.0 if imu.shape[0] < 2 else imu[-1, 0] - imu[0, 0]
            self.reason = f"waiting for IMU: {have:.3f} s of the {window:.3f} s window"
            return None
        t_new = imu[-1, 0]
        t = imu[:, 0]
        newer = (t > t_new - 0.5 * window) & (t <= t_new)
        older = (t > t_new - window) & (t <= t_new - 0.5 * window)
        if newer.sum() < 2 or older.sum() < 2:
            self.reason = "not enough IMU readings in the two half windows"
            return None
        exc_new = self.excitation(imu[newer, 4:7])
        exc_old = self.excitation(imu[older, 4:7])
        self.last_excitation = (exc_old, exc_new)
        if wait_for_jerk:
            if exc_new < thresh:
                self.reason = (f"no IMU excitation yet (newest half window accel std "
                               f"{exc_new:.3f} < init_imu_thresh {thresh:.3f})")
                return None
            if exc_old > thresh:
                self.reason = (f"too much IMU excitation in the older half window "
                               f"({exc_old:.3f} > {thresh:.3f}): waiting to be stationary")
                return None
            still = older
        else:
            if exc_new > thresh or exc_old > thresh:
                self.reason = (f"too much IMU excitation ({exc_old:.3f}, {exc_new:.3f} > "
                               f"{thresh:.3f}): platform not stationary")
                return None
            still = newer | older
        if disparity is not None and disparity > opt.init_max_disparity:
            self.reason = (f"image disparity {disparity:.2f} px > init_max_disparity "
                           f"{opt.init_max_disparity:.2f} px: platform moving")
            return None
        w = imu[still, 1:4]
        a = imu[still, 4:7]
        a_avg = a.mean(axis=0)
        w_avg = w.mean(axis=0)
        R_GtoI = gravity_aligned_rotation(a_avg)
        gravity = np.array([0.0, 0.0, opt.gravity_mag])
        bg = w_avg
        ba = a_avg - R_GtoI @ gravity
        n = w.shape[0]
        bg_std = np.sqrt(np.var(w, axis=0, ddof=1) / n + self.sigma_bg_min ** 2)
        P = np.zeros((15, 15))
        P_theta_G = np.diag([self.sigma_tilt ** 2, self.sigma_tilt ** 2, self.sigma_yaw ** 2])
        P[0:3, 0:3] = R_GtoI @ P_theta_G @ R_GtoI.T  # global-axis error -> IMU-frame error
        P[3:6, 3:6] = self.sigma_pos ** 2 * np.eye(3)
        P[6:9, 6:9] = self.sigma_vel ** 2 * np.eye(3)
        P[9:12, 9:12] = np.diag(bg_std ** 2)
        P[12:15, 12:15] = self.sigma_ba ** 2 * np.eye(3)
        state = np.zeros(16)
        state[0:4] = rot_2_quat(R_GtoI)
        state[10:13] = bg
        state[13:16] = ba
        timestamp = float(imu[still, 0][-1])
        self.reason = ""
        return InitResult(timestamp=timestamp, imu_state=state, covariance=P,
                          covariance_raw=P.copy(), method="static",
                          timing={"total": time.perf_counter() - t_begin})
