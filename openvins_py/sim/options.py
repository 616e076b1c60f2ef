"""Options of the visual-inertial simulator (``sim_*`` keys plus what it needs from the rest)."""
from dataclasses import dataclass, field

import numpy as np

from ..utils.sensor_calib import ImuIntrinsics, ImuNoises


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
    # Photometric renderer (sim/render.py, scripts/render_sequence.py; docs/renderer.md).
    sim_render_seed: int = 0                    # scene seed (room textures, boxes, light phase)
    sim_render_room_size: np.ndarray = field(default_factory=lambda: np.array([10.0, 8.0, 4.0]))
    sim_render_room_margin: float = 1.5         # room walls this far [m] beyond the trajectory
    sim_render_floor_below: float = 1.2         # floor this far [m] below the lowest pose
    sim_render_num_boxes: int = 6               # boxes / pillars inside the room
    sim_render_box_min_size: float = 0.4        # box footprint side range [m]
    sim_render_box_max_size: float = 1.2
    sim_render_clearance: float = 0.8           # boxes keep this distance [m] to the trajectory
    sim_render_texel_size: float = 0.01         # texture resolution [m per texel]
    sim_render_ambient: float = 0.35            # ambient light (albedo fraction)
    sim_render_diffuse: float = 0.65            # Lambertian light (albedo fraction at normal incidence)
    sim_render_exposure_drift: float = 0.08     # relative amplitude of the exposure/gain drift
    sim_render_read_noise: float = 1.5          # Gaussian read noise std [DN]
    sim_render_shot_noise: float = 0.05         # shot noise variance per DN of signal [DN]
    sim_render_vignetting: float = 0.25         # brightness loss at the image corners (fraction)
    sim_render_exposure_time: float = 0.0       # motion blur: exposure time [s] (0: sharp)
    sim_render_blur_samples: int = 5            # sub-exposures averaged when exposure_time > 0
    sim_render_aruco_tags: int = 0              # ArUco DICT_6X6_1000 tags 0..N-1 on one wall
    sim_render_aruco_size: float = 0.25         # tag side (black square) [m]
    # Copied in by the loader from the rest of the config.
    num_pts: int = 150                      # num_pts
    sigma_pix: float = 1.0                  # up_msckf_sigma_px
    gravity_mag: float = 9.81               # gravity_mag
    use_stereo: bool = True                 # use_stereo
    max_cameras: int = 1                    # max_cameras
    imu_noises: ImuNoises = field(default_factory=ImuNoises)
    cameras: list = field(default_factory=list)  # list[CameraCalib] (true calibration)
    imu_intrinsics: ImuIntrinsics = field(default_factory=ImuIntrinsics.identity)  # true IMU intrinsics
    calib_imu_intrinsics: bool = False      # calib_imu_intrinsics: perturb D_w, D_a, the model's rotation
    calib_imu_g_sensitivity: bool = False   # calib_imu_g_sensitivity: perturb T_g
