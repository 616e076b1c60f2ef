"""The estimator's option record, composed from each layer's option record."""
from dataclasses import dataclass, field

from ...feat.options import FeatureInitializerOptions
from ...init.options import InitializerOptions
from ...sim.options import SimOptions
from ...state.options import StateOptions
from ...track.options import TrackerOptions
from ...update.options import RobustOptions, UpdaterOptions, ZuptOptions
from ...utils.input_checks import DEFAULT_MAX_ACCEL, DEFAULT_MAX_GYRO
from ...utils.sensor_calib import ImuIntrinsics, ImuNoises

VERBOSITY_LEVELS = ("ALL", "DEBUG", "INFO", "WARNING", "ERROR", "SILENT")
# The ``logging`` level of the ``openvins_py`` logger for each verbosity (SILENT: nothing).
VERBOSITY_LOG_LEVELS = {"ALL": 1, "DEBUG": 10, "INFO": 20, "WARNING": 30, "ERROR": 40, "SILENT": 100}


@dataclass
class VioManagerOptions:
    """Every estimator option; the config keys that set each field are in ``schema.KEYS``."""
    verbosity: str = "INFO"                  # verbosity: ALL, DEBUG, INFO, WARNING, ERROR, SILENT
    state: StateOptions = field(default_factory=StateOptions)
    imu_noises: ImuNoises = field(default_factory=ImuNoises)
    cameras: list = field(default_factory=list)  # list[CameraCalib], index = cam id
    calib_camimu_dt: float = 0.0             # cam0's timeshift_cam_imu (t_imu = t_cam + dt)
    gravity_mag: float = 9.81                # gravity_mag
    use_stereo: bool = True                  # use_stereo
    max_cameras: int = 1                     # max_cameras
    dt_slam_delay: float = 2.0               # dt_slam_delay [s]
    imu_intrinsics: ImuIntrinsics = field(default_factory=ImuIntrinsics.identity)  # Kalibr imu0 model, Tw, Ta, Tg, R_IMUto*
    imu_max_gyro: float = DEFAULT_MAX_GYRO     # imu_max_gyro [rad/s]: largest credible |gyro| axis reading
    imu_max_accel: float = DEFAULT_MAX_ACCEL   # imu_max_accel [m/s^2]: largest credible |accel| axis reading
    msckf: UpdaterOptions = field(default_factory=UpdaterOptions)  # up_msckf_*
    slam: UpdaterOptions = field(default_factory=UpdaterOptions)   # up_slam_*
    aruco: UpdaterOptions = field(default_factory=UpdaterOptions)  # up_aruco_*
    zupt: ZuptOptions = field(default_factory=ZuptOptions)
    robust: RobustOptions = field(default_factory=RobustOptions)  # monitor_*, up_msckf_max_reproj_sigma, up_msckf_retest_mult
    init: InitializerOptions = field(default_factory=InitializerOptions)
    tracker: TrackerOptions = field(default_factory=TrackerOptions)
    featinit: FeatureInitializerOptions = field(default_factory=FeatureInitializerOptions)
    sim: SimOptions = field(default_factory=SimOptions)
    record_timing_information: bool = False  # record_timing_information
    record_timing_filepath: str = "/tmp/traj_timing.txt"  # record_timing_filepath
    save_total_state: bool = False           # save_total_state
    filepath_est: str = "/tmp/ov_estimate.txt"  # filepath_est
    filepath_std: str = "/tmp/ov_estimate_std.txt"  # filepath_std
    filepath_gt: str = "/tmp/ov_groundtruth.txt"  # filepath_gt
    config_path: str = ""                    # the estimator_config.yaml this was loaded from
