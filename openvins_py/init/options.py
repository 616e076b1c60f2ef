"""Options of the static and dynamic initializers."""
from dataclasses import dataclass, field

import numpy as np

from ..utils.sensor_calib import ImuNoises


@dataclass
class InitializerOptions:
    init_window_time: float = 1.0        # init_window_time [s]
    init_imu_thresh: float = 1.0         # init_imu_thresh (accel std excitation)
    init_max_disparity: float = 1.0      # init_max_disparity [px]
    init_max_features: int = 50          # init_max_features
    init_dyn_use: bool = False           # init_dyn_use
    init_dyn_mle_opt_calib: bool = False  # init_dyn_mle_opt_calib
    init_dyn_mle_max_iter: int = 20      # init_dyn_mle_max_iter
    init_dyn_mle_max_time: float = 0.05  # init_dyn_mle_max_time [s]: used only with the opt-in below
    # Not an OpenVINS key: False (default) bounds the MLE by init_dyn_mle_max_iter alone, so a run
    # depends only on its settings and seed; True also stops it after init_dyn_mle_max_time of
    # wall-clock time (OpenVINS's behaviour), which makes the result depend on the machine load.
    init_dyn_mle_time_budget: bool = False  # init_dyn_mle_time_budget
    init_dyn_mle_max_threads: int = 20   # init_dyn_mle_max_threads (Numba threads of the MLE's camera factors)
    init_dyn_num_pose: int = 6           # init_dyn_num_pose
    init_dyn_min_deg: float = 10.0       # init_dyn_min_deg
    init_dyn_inflation_ori: float = 10.0  # init_dyn_inflation_ori
    init_dyn_inflation_vel: float = 100.0  # init_dyn_inflation_vel
    init_dyn_inflation_bg: float = 10.0   # init_dyn_inflation_bg
    init_dyn_inflation_ba: float = 100.0  # init_dyn_inflation_ba
    init_dyn_min_rec_cond: float = 1e-15  # init_dyn_min_rec_cond
    # Not an OpenVINS key: refuse a window whose relative scale std exceeds this (0: off).
    init_dyn_max_scale_std: float = 0.0  # init_dyn_max_scale_std
    init_dyn_bias_g: np.ndarray = field(default_factory=lambda: np.zeros(3))  # init_dyn_bias_g
    init_dyn_bias_a: np.ndarray = field(default_factory=lambda: np.zeros(3))  # init_dyn_bias_a
    # Not OpenVINS keys (it hard-codes these two): how well the bias guesses are known.
    init_dyn_prior_sigma_bg: float = 0.05  # init_dyn_prior_sigma_bg [rad/s]
    init_dyn_prior_sigma_ba: float = 0.10  # init_dyn_prior_sigma_ba [m/s^2]
    # Copied in by the loader from the rest of the config.
    gravity_mag: float = 9.81
    sigma_pix: float = 1.0
    imu_noises: ImuNoises = field(default_factory=ImuNoises)
    cameras: list = field(default_factory=list)  # list[CameraCalib]
    # The filter's calibration prior stds (state options), the MLE's calibration priors with
    # init_dyn_mle_opt_calib.
    prior_std_ext_ori: float = 0.005       # [rad]
    prior_std_ext_pos: float = 0.015       # [m]
    prior_std_focal_center: float = 1.0    # [px]
    prior_std_distortion: float = 0.005
    prior_std_timeoffset: float = 0.01     # [s]
