%YAML:1.0 # OpenCV-style header (accepted by openvins_py and OpenVINS)

# Monocular simulation (make run): MSCKF-only, IMU 400 Hz, camera 10 Hz, calibration fixed.
# Every key is optional; an absent key keeps its default (see README_config.md).

# ----------------------------------------------------------------------
# Estimator and state
# ----------------------------------------------------------------------
verbosity: "INFO"  # log level
use_fej: true  # first-estimate Jacobians (consistency)
update_jacobians: oc  # with use_fej, visual update Jacobians (MSCKF, SLAM): fej (at the first estimates, OpenVINS) or oc (at the current estimates, the first estimates' yaw/position projected out; consistent after a dynamic init)
integration: "rk4"  # IMU mean integration: discrete, rk4 or analytical
use_stereo: false  # track stereo constraints between camera pairs (with >= 2 cameras)
max_cameras: 1  # number of cameras used (cam0..cam{N-1} of the Kalibr file)
calib_cam_extrinsics: false  # estimate camera-IMU extrinsics online
calib_cam_intrinsics: false  # estimate focal, center and distortion online
calib_cam_timeoffset: false  # estimate the camera-IMU time offset online
calib_imu_intrinsics: false  # IMU intrinsics calibration (accepted, not supported: ignored)
calib_imu_g_sensitivity: false  # gyroscope g-sensitivity calibration (accepted, not supported: ignored)
max_clones: 11  # clones in the sliding window
max_slam: 0  # SLAM landmarks kept in the state (0: MSCKF only)
max_slam_in_update: 25  # SLAM features per update batch
max_msckf_in_update: 40  # MSCKF features used per update
dt_slam_delay: 2.0  # seconds after initialization before SLAM features are added
gravity_mag: 9.81  # gravity magnitude [m/s^2]
feat_rep_msckf: "GLOBAL_3D"  # MSCKF feature representation
feat_rep_slam: "GLOBAL_3D"  # SLAM feature representation
feat_rep_aruco: "GLOBAL_3D"  # ArUco feature representation

# ----------------------------------------------------------------------
# Initial standard deviations of the calibration states (used when calib_cam_* is true)
# ----------------------------------------------------------------------
prior_std_ext_ori: 0.005  # initial std of the camera-IMU rotation [rad]
prior_std_ext_pos: 0.015  # initial std of the camera-IMU position [m]
prior_std_focal_center: 1.0  # initial std of focal lengths and center [px]
prior_std_distortion: 0.005  # initial std of the distortion coefficients
prior_std_timeoffset: 0.01  # initial std of the camera-IMU time offset [s]

# ----------------------------------------------------------------------
# Measurement noise and chi2 gating of the updaters
# ----------------------------------------------------------------------
up_msckf_sigma_px: 1.0  # MSCKF pixel noise std [px]
up_msckf_chi2_multipler: 1.0  # MSCKF chi2 threshold multiplier
up_slam_sigma_px: 1.0  # SLAM pixel noise std [px]
up_slam_chi2_multipler: 1.0  # SLAM chi2 threshold multiplier
up_aruco_sigma_px: 1.0  # ArUco pixel noise std [px]
up_aruco_chi2_multipler: 1.0  # ArUco chi2 threshold multiplier

# ----------------------------------------------------------------------
# Zero-velocity update (IMU- and/or disparity-based detection)
# ----------------------------------------------------------------------
try_zupt: false  # try zero-velocity updates
zupt_chi2_multipler: 1.0  # chi2 multiplier of the IMU-based test (0: disparity only)
zupt_max_velocity: 0.1  # max estimated speed for a ZUPT [m/s]
zupt_noise_multiplier: 1.0  # IMU noise inflation in the ZUPT
zupt_max_disparity: 0.0  # max mean disparity for a ZUPT [px] (0: IMU only)
zupt_only_at_beginning: false  # only ZUPT before the platform first moves
zupt_mode: hold_position  # ekf: the rest informs the whole state (velocity, biases, tilt, poses through their correlations); hold_position: the same with the IMU position held at rest; hold: IMU position and clone poses held

# ----------------------------------------------------------------------
# Initialization (static; dynamic with init_dyn_use)
# ----------------------------------------------------------------------
init_window_time: 3.0  # window of IMU/camera data [s] (OpenVINS sim 2.0; 3.0: the scale of a 2 s handheld window is off by up to 36 %, docs/zupt_and_init.md)
init_imu_thresh: 1.0  # accelerometer std that marks excitation (a jerk)
init_max_disparity: 1.5  # max disparity to call the platform stationary [px]
init_max_features: 50  # features tracked for init
init_dyn_use: true  # use the dynamic initializer (the simulation starts while moving)
init_dyn_mle_opt_calib: false  # optimize calibration in the MLE
init_dyn_mle_max_iter: 50  # MLE iterations (0: skip the MLE)
init_dyn_mle_max_time: 0.5  # MLE time budget [s]
init_dyn_mle_max_threads: 6  # MLE threads
init_dyn_num_pose: 8  # poses in the window (evenly spaced; 8 keeps ~0.4 s spacing over 3 s)
init_dyn_min_deg: 15.0  # orientation change needed to try [deg]
init_dyn_inflation_ori: 10.0  # inflation of the recovered orientation covariance (as OpenVINS)
init_dyn_inflation_vel: 1.0  # inflation of the recovered velocity covariance (OpenVINS 100: made the first MSCKF updates destructive, docs/zupt_and_init.md)
init_dyn_inflation_bg: 1.0  # inflation of the recovered gyro-bias covariance (OpenVINS 10)
init_dyn_inflation_ba: 1.0  # inflation of the recovered accel-bias covariance (OpenVINS 100)
init_dyn_min_rec_cond: 1.0e-15  # min reciprocal condition number of the information
init_dyn_max_scale_std: 0.08  # refuse a window whose relative scale std is above this, retry at the next frame (0: off, OpenVINS)
init_dyn_bias_g: [0.0, 0.0, 0.0]  # initial gyro bias guess [rad/s]
init_dyn_bias_a: [0.0, 0.0, 0.0]  # initial accel bias guess [m/s^2]
init_dyn_prior_sigma_bg: 0.05  # MLE prior std of the gyro bias around init_dyn_bias_g [rad/s]
init_dyn_prior_sigma_ba: 0.10  # MLE prior std of the accel bias around init_dyn_bias_a [m/s^2]

# ----------------------------------------------------------------------
# Visual front-end
# ----------------------------------------------------------------------
use_klt: true  # KLT tracking (false: ORB descriptors)
num_pts: 250  # features per camera
fast_threshold: 15  # FAST detector threshold
grid_x: 20  # extraction grid columns
grid_y: 20  # extraction grid rows
min_px_dist: 15  # min distance between features [px]
knn_ratio: 0.7  # descriptor ratio test threshold
track_frequency: 21.0  # max tracking rate [Hz]
downsample_cameras: false  # halve the images
num_opencv_threads: 4  # OpenCV threads (-1 auto, 0-1 serial)
histogram_method: "HISTOGRAM"  # image equalization: NONE, HISTOGRAM or CLAHE
use_mask: false  # apply mask0, mask1, ... images
use_aruco: false  # track ArUco tags
num_aruco: 1024  # max ArUco tag id
downsize_aruco: true  # detect tags on half images

# ----------------------------------------------------------------------
# Feature triangulation and Gauss-Newton/LM refinement
# ----------------------------------------------------------------------
fi_triangulate_1d: false  # depth-only triangulation along the anchor bearing
fi_refine_features: true  # Levenberg-Marquardt refinement after triangulation
fi_max_runs: 5  # max refinement iterations
fi_init_lamda: 0.001  # initial LM damping
fi_max_lamda: 10000000000.0  # max LM damping
fi_min_dx: 1.0e-06  # stop when the step is smaller
fi_min_dcost: 1.0e-06  # stop when the cost drops less
fi_lam_mult: 10.0  # LM damping multiplier
fi_min_dist: 0.1  # min feature depth [m]
fi_max_dist: 60.0  # max feature depth [m]
fi_max_baseline: 40.0  # max depth/baseline ratio
fi_max_cond_number: 10000.0  # max condition number of the triangulation

# ----------------------------------------------------------------------
# Output files
# ----------------------------------------------------------------------
record_timing_information: false  # record per-frame timing
record_timing_filepath: "/tmp/traj_timing.txt"  # timing file
save_total_state: false  # save the full state, its std and the ground truth
filepath_est: "/tmp/ov_estimate.txt"  # estimated state file
filepath_std: "/tmp/ov_estimate_std.txt"  # state standard deviation file
filepath_gt: "/tmp/ov_groundtruth.txt"  # ground-truth state file

# ----------------------------------------------------------------------
# Simulator
# ----------------------------------------------------------------------
sim_traj_path: "../../data/trajectories/handheld_walk.txt"  # trajectory to simulate on (relative to this file; written by the trajectory generator)
sim_seed_state_init: 0  # seed of the initial state
sim_seed_preturb: 0  # seed of the calibration perturbation
sim_seed_measurements: 0  # seed of the measurement noise
sim_do_perturbation: false  # perturb the calibration given to the estimator
sim_distance_threshold: 1.2  # distance travelled before the simulation starts [m]
sim_freq_cam: 10.0  # camera rate [Hz]
sim_freq_imu: 400.0  # IMU rate [Hz]
sim_min_feature_gen_dist: 5.0  # min distance of generated features [m]
sim_max_feature_gen_dist: 7.0  # max distance of generated features [m]
sim_spline_interpolate: false  # true: spline through the trajectory poses; false: OpenVINS approximating spline

# ----------------------------------------------------------------------
# Kalibr calibration files (relative to this file)
# ----------------------------------------------------------------------
relative_config_imu: "kalibr_imu_chain.yaml"  # IMU noise densities and random walks
relative_config_imucam: "kalibr_imucam_chain.yaml"  # camera intrinsics, extrinsics, time shift
