"""Options of the filter state (YAML keys of estimator_config.yaml in comments)."""
from dataclasses import dataclass

from ..types.representation import REPRESENTATION_NAMES

# The feat_rep_* values: the names of the one representation enum (types/representation.py).
FEATURE_REPRESENTATIONS = REPRESENTATION_NAMES
INTEGRATION_METHODS = ("discrete", "rk4", "analytical")
# How the visual updates (MSCKF, SLAM, SLAM delayed init) are linearized with use_fej: at the
# first estimates (OpenVINS), or at the current estimates with the first estimates' unobservable
# directions projected out ("oc").
UPDATE_JACOBIANS = ("fej", "oc")
# How the new SLAM landmarks of one frame are initialized (update/updater_slam.py): one after
# the other, each chi2-tested and relinearized after the previous one's update ("sequential",
# OpenVINS, the default), or all in one covariance growth and one EKF update, every one
# linearized and chi2-tested at the estimate before the batch ("batch": the same posterior for
# a linear model, equal accuracy measured in BENCHMARKS.md, faster).
SLAM_DELAYED_INIT = ("batch", "sequential")


@dataclass
class StateOptions:
    do_fej: bool = True                      # use_fej
    update_jacobians: str = "fej"            # update_jacobians: fej | oc
    slam_delayed_init: str = "sequential"    # slam_delayed_init: sequential (OpenVINS) | batch
    integration: str = "rk4"                 # integration: discrete | rk4 | analytical
    # IMU gaps up to this long [s] are propagated through with a WARNING and inflated noise;
    # longer ones are refused (loaders: file and line; propagator: the times).
    imu_max_gap: float = 0.5                 # imu_max_gap [s]
    do_calib_camera_pose: bool = False       # calib_cam_extrinsics
    do_calib_camera_intrinsics: bool = False  # calib_cam_intrinsics
    do_calib_camera_timeoffset: bool = False  # calib_cam_timeoffset
    do_calib_imu_intrinsics: bool = False    # calib_imu_intrinsics (D_w, D_a, one IMU rotation)
    do_calib_imu_g_sensitivity: bool = False  # calib_imu_g_sensitivity (T_g; with the intrinsics)
    max_clone_size: int = 11                 # max_clones
    max_slam_features: int = 25              # max_slam
    max_slam_in_update: int = 1000           # max_slam_in_update
    max_msckf_in_update: int = 1000          # max_msckf_in_update
    max_aruco_features: int = 1024           # num_aruco
    num_cameras: int = 1                     # max_cameras
    feat_rep_msckf: str = "GLOBAL_3D"        # feat_rep_msckf
    feat_rep_slam: str = "GLOBAL_3D"         # feat_rep_slam
    feat_rep_aruco: str = "GLOBAL_3D"        # feat_rep_aruco
    # Initial standard deviations of the calibration states (OpenVINS defaults).
    prior_std_ext_ori: float = 0.005         # prior_std_ext_ori [rad]
    prior_std_ext_pos: float = 0.015         # prior_std_ext_pos [m]
    prior_std_focal_center: float = 1.0      # prior_std_focal_center [px]
    prior_std_distortion: float = 0.005      # prior_std_distortion
    prior_std_timeoffset: float = 0.01       # prior_std_timeoffset [s]
    prior_std_imu_dw: float = 0.005          # prior_std_imu_dw (each entry of D_w)
    prior_std_imu_da: float = 0.008          # prior_std_imu_da (each entry of D_a)
    prior_std_imu_tg: float = 0.005          # prior_std_imu_tg [rad/s per m/s^2]
    prior_std_imu_rot: float = 0.005         # prior_std_imu_rot [rad] (R_GYROtoIMU or R_ACCtoIMU)
