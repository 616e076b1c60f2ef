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


# IMU intrinsic models (OpenVINS StateOptions::ImuModel; the number is what the full-state files
# write in their ``imu_model`` column): kalibr = lower-triangular D_w, D_a with R_GYROtoIMU
# estimated; rpng = upper-triangular D_w, D_a with R_ACCtoIMU estimated.
IMU_MODELS = ("kalibr", "rpng")
IMU_MODEL_CODES = {"kalibr": 0, "rpng": 1}
# Kalibr file spellings of the models ("calibrated" is Kalibr's name of the kalibr model).
IMU_MODEL_ALIASES = {"kalibr": "kalibr", "calibrated": "kalibr", "rpng": "rpng"}
# (row, col) of the 6 stored entries of D, column-wise over the non-zero triangle, per model
# code (the Numba kernels of state/ index with it too).
TRI_INDEX = np.array([[(0, 0), (1, 0), (2, 0), (1, 1), (2, 1), (2, 2)],
                      [(0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2)]], dtype=np.int64)
_TRI_INDEX = {name: [tuple(ij) for ij in TRI_INDEX[code].tolist()] for name, code in IMU_MODEL_CODES.items()}


def triangular_from_vec(model, d6):
    """The 3x3 ``D`` of a model from its 6 stored entries (kalibr lower, rpng upper triangle)."""
    D = np.zeros((3, 3))
    for k, (i, j) in enumerate(_TRI_INDEX[model]):
        D[i, j] = d6[k]
    return D


def vec_from_triangular(model, D):
    """The 6 stored entries of ``D`` (column-wise over the model's triangle)."""
    return np.array([D[i, j] for i, j in _TRI_INDEX[model]], dtype=np.float64)


def off_triangle(model, D):
    """Largest |entry| of ``D`` outside the model's triangle (what the model cannot hold)."""
    keep = np.zeros((3, 3), dtype=bool)
    for i, j in _TRI_INDEX[model]:
        keep[i, j] = True
    return float(np.max(np.abs(np.where(keep, 0.0, D))))


@dataclass
class ImuIntrinsics:
    """IMU intrinsics as OpenVINS v2.7 stores them (seed "Analytical Propagation", IMU models).

    Corrected readings: ``a_I = R_ACCtoIMU D_a (a_m - b_a)`` and
    ``w_I = R_GYROtoIMU D_w (w_m - T_g a_I - b_g)``. ``dw``, ``da``: the 6 entries of
    ``D_w = T_w^-1``, ``D_a = T_a^-1`` (column-wise, lower triangle for kalibr, upper for rpng);
    ``tg``: ``T_g`` column-wise; ``q_GYROtoIMU``, ``q_ACCtoIMU``: JPL quaternions with
    ``quat_2_rot(q) = R_GYROtoIMU`` / ``R_ACCtoIMU``.
    """
    model: str = "kalibr"
    dw: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 1.0, 0.0, 1.0]))
    da: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 1.0, 0.0, 1.0]))
    tg: np.ndarray = field(default_factory=lambda: np.zeros(9))
    q_GYROtoIMU: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    q_ACCtoIMU: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))

    @classmethod
    def identity(cls, model="kalibr"):
        """Ideal IMU of ``model``: ``D = I``, ``T_g = 0``, no rotations."""
        return cls.from_matrices(model, np.eye(3), np.eye(3), np.zeros((3, 3)), np.eye(3), np.eye(3))

    @classmethod
    def from_matrices(cls, model, Dw, Da, Tg, R_GYROtoIMU, R_ACCtoIMU):
        from .quat_ops import rot_2_quat
        return cls(model, vec_from_triangular(model, Dw), vec_from_triangular(model, Da),
                   np.asarray(Tg, float).T.reshape(9).copy(),
                   rot_2_quat(np.ascontiguousarray(R_GYROtoIMU, dtype=np.float64)),
                   rot_2_quat(np.ascontiguousarray(R_ACCtoIMU, dtype=np.float64)))

    @property
    def model_code(self):
        return IMU_MODEL_CODES[self.model]

    def Dw(self):
        return triangular_from_vec(self.model, self.dw)

    def Da(self):
        return triangular_from_vec(self.model, self.da)

    def Tg(self):
        return np.asarray(self.tg, float).reshape(3, 3).T.copy()

    def R_GYROtoIMU(self):
        from .quat_ops import quat_2_rot
        return quat_2_rot(np.ascontiguousarray(self.q_GYROtoIMU, dtype=np.float64))

    def R_ACCtoIMU(self):
        from .quat_ops import quat_2_rot
        return quat_2_rot(np.ascontiguousarray(self.q_ACCtoIMU, dtype=np.float64))

    def is_ideal(self):
        """True for ``D_w = D_a = I``, ``T_g = 0`` and no rotations (the readings need no
        correction: the plain propagation applies)."""
        ideal = ImuIntrinsics.identity(self.model)
        rot_ok = all(np.allclose(np.abs(q), [0.0, 0.0, 0.0, 1.0], rtol=0.0, atol=0.0)
                     for q in (self.q_GYROtoIMU, self.q_ACCtoIMU))
        return (rot_ok and np.array_equal(self.dw, ideal.dw) and np.array_equal(self.da, ideal.da)
                and not np.any(self.tg))

    def packed(self):
        """``[dw (6), da (6), tg (9), q_GYROtoIMU (4), q_ACCtoIMU (4)]`` (29 values, the column
        order of the full-state files after ``imu_model``)."""
        return np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in
                               (self.dw, self.da, self.tg, self.q_GYROtoIMU, self.q_ACCtoIMU)])

    def copy(self):
        return ImuIntrinsics(self.model, np.array(self.dw, float), np.array(self.da, float),
                             np.array(self.tg, float), np.array(self.q_GYROtoIMU, float),
                             np.array(self.q_ACCtoIMU, float))
