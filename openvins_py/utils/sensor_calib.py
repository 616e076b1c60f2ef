"""Sensor calibration records shared by every layer (filled by the config loader)."""
from dataclasses import dataclass, field

import numpy as np


@dataclass
class ImuNoises:
    """Continuous-time IMU noise densities (Kalibr names in comments) and the rate."""
    sigma_w: float = 1.6968e-04   # gyroscope_noise_density [rad/s/sqrt(Hz)]
    sigma_wb: float = 1.9393e-05  # gyroscope_random_walk [rad/s^2/sqrt(Hz)]
    sigma_a: float = 2.0000e-3    # accelerometer_noise_density [m/s^2/sqrt(Hz)]
    sigma_ab: float = 3.0000e-3   # accelerometer_random_walk [m/s^3/sqrt(Hz)]
    update_rate: float = 200.0    # Kalibr update_rate [Hz]

    @property
    def sigma_w_2(self):
        return self.sigma_w ** 2

    @property
    def sigma_wb_2(self):
        return self.sigma_wb ** 2

    @property
    def sigma_a_2(self):
        return self.sigma_a ** 2

    @property
    def sigma_ab_2(self):
        return self.sigma_ab ** 2


@dataclass
class CameraCalib:
    """One camera: model, intrinsics, extrinsics to the IMU and Kalibr time shift.

    ``q_ItoC`` is a JPL quaternion (rotates IMU-frame vectors into the camera frame) and
    ``p_IinC`` the IMU origin in the camera frame. ``timeshift_cam_imu`` follows Kalibr:
    ``t_imu = t_cam + timeshift_cam_imu``.
    """
    cam_id: int = 0
    model: str = "radtan"  # "radtan" or "equidistant"
    intrinsics: np.ndarray = field(default_factory=lambda: np.array([458.654, 457.296, 367.215, 248.375]))
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(4))
    resolution: tuple = (752, 480)  # (width, height)
    q_ItoC: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    p_IinC: np.ndarray = field(default_factory=lambda: np.zeros(3))
    timeshift_cam_imu: float = 0.0
    rostopic: str = ""

    @property
    def calib8(self):
        """``[fx, fy, cx, cy, d0, d1, d2, d3]`` as one float64 array."""
        return np.concatenate([np.asarray(self.intrinsics, float), np.asarray(self.distortion, float)])

    def copy(self):
        return CameraCalib(self.cam_id, self.model, np.array(self.intrinsics, float),
                           np.array(self.distortion, float), tuple(self.resolution),
                           np.array(self.q_ItoC, float), np.array(self.p_IinC, float),
                           float(self.timeshift_cam_imu), self.rostopic)
