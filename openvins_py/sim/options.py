"""Options of the visual-inertial simulator (``sim_*`` keys plus what it needs from the rest)."""
from dataclasses import dataclass, field

from ..utils.sensor_calib import ImuNoises


@dataclass
class SimOptions:
    sim_traj_path: str = ""                 # sim_traj_path (resolved relative to the config folder)
    sim_seed_state_init: int = 0            # sim_seed_state_init
    sim_seed_preturb: int = 0               # sim_seed_preturb
    sim_seed_measurements: int = 0          # sim_seed_measurements
    sim_do_perturbation: bool = False       # sim_do_perturbation
    sim_distance_threshold: float = 1.2     # sim_distance_threshold [m]
    sim_freq_cam: float = 10.0              # sim_freq_cam [Hz]
    sim_freq_imu: float = 400.0             # sim_freq_imu [Hz]
    sim_min_feature_gen_dist: float = 5.0   # sim_min_feature_gen_dist [m]
    sim_max_feature_gen_dist: float = 10.0  # sim_max_feature_gen_dist [m]
    # sim_spline_interpolate: false keeps OpenVINS's approximating B-spline (control points =
    # the resampled poses), so runs compare with OpenVINS's; true passes through the poses.
    sim_spline_interpolate: bool = False
    # Copied in by the loader from the rest of the config.
    num_pts: int = 150                      # num_pts
    sigma_pix: float = 1.0                  # up_msckf_sigma_px
    gravity_mag: float = 9.81               # gravity_mag
    use_stereo: bool = True                 # use_stereo
    max_cameras: int = 1                    # max_cameras
    imu_noises: ImuNoises = field(default_factory=ImuNoises)
    cameras: list = field(default_factory=list)  # list[CameraCalib] (true calibration)
