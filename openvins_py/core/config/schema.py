"""The key schema: the single place that knows every configuration key.

For each ``estimator_config.yaml`` key: its type, its range (numbers are always finite), the
option field(s) it sets (the default is that field's default in :class:`VioManagerOptions`),
a doc line, and the component that consumes it. The Kalibr file keys are listed here too
(:data:`KALIBR_IMU_KEYS`, :data:`KALIBR_CAM_KEYS`) with their ranges. ``docs/configuration.md``
is generated from this module (:mod:`.docs`).
"""
import re
from dataclasses import dataclass

from ...state.options import (FEATURE_REPRESENTATIONS, INTEGRATION_METHODS, SLAM_DELAYED_INIT,
                              UPDATE_JACOBIANS)
from ...track.options import HISTOGRAM_METHODS
from ...update.options import ZUPT_MODES
from ...utils.input_checks import (FOCAL_MAX_REL, FOCAL_MIN_REL, MAX_DISTORTION, MAX_EXTRINSIC_TRANSLATION,
                                   MAX_TIMESHIFT)
from .options import VERBOSITY_LEVELS, VioManagerOptions
from .values import FINITE, Range, ge, gt

IMU_FILE_NAME = "kalibr_imu_chain.yaml"
IMUCAM_FILE_NAME = "kalibr_imucam_chain.yaml"
CONFIG_FILE_NAME = "estimator_config.yaml"

# Component consuming the option fields under each prefix of VioManagerOptions.
_CONSUMERS = {
    "state": "state/ (State, Propagator, updaters)",
    "zupt": "update/updater_zupt.py",
    "init": "init/ (static and dynamic initializers)",
    "tracker": "track/ (front-end)",
    "msckf": "update/updater_msckf.py",
    "slam": "update/updater_slam.py",
    "aruco": "update/updater_slam.py (ArUco tags)",
    "featinit": "feat/feature_initializer.py",
    "sim": "sim/simulator.py",
    "robust": "update/innovation_monitor.py, update/updater_msckf.py",
}


@dataclass(frozen=True)
class Key:
    """One ``estimator_config.yaml`` key."""
    name: str
    targets: tuple   # attribute paths inside VioManagerOptions, e.g. "state.max_clone_size"
    kind: object     # "bool" | "int" | "float" | "str" | "vec3" | tuple of allowed strings
    range: Range     # for numbers (int, float, vec3 elements); None for other kinds
    group: str
    doc: str
    consumer: str

    @property
    def default(self):
        """The value an absent key keeps (the option field's default)."""
        return get_attr(VioManagerOptions(), self.targets[0])


def _k(name, targets, kind, rng, group, doc, consumer=None):
    targets = (targets,) if isinstance(targets, str) else tuple(targets)
    if kind in ("int", "float", "vec3") and rng is None:
        rng = FINITE
    if consumer is None:
        head = targets[0].split(".")[0]
        consumer = _CONSUMERS.get(head, "core/vio_manager.py")
    return Key(name, targets, kind, rng, group, doc, consumer)


_POS, _NONNEG = gt(0), ge(0)
_OUTPUT = "runs/ (output writers)"
_CALIB_PRIOR = "state/state.py, init/dynamic_init.py (init_dyn_mle_opt_calib)"
_LOADERS = "datasets/ loaders (recording, EuRoC/TUM-VI, ROS bag)"

KEYS = (
    # estimator / state
    _k("verbosity", "verbosity", VERBOSITY_LEVELS, None, "estimator",
       "level of the openvins_py log during a run (ALL/DEBUG, INFO, WARNING, ERROR, SILENT: none); "
       "--verbose shows everything", consumer="runs/run_loop.py"),
    _k("use_fej", "state.do_fej", "bool", None, "estimator", "first-estimate Jacobians (consistency)"),
    _k("update_jacobians", "state.update_jacobians", UPDATE_JACOBIANS, None, "estimator",
       "with use_fej, how the visual updates (MSCKF, SLAM landmarks, their delayed initialization) are "
       "linearized: fej at the first estimates (OpenVINS), oc at the current estimates with the first "
       "estimates' unobservable directions (global yaw, position) projected out of H "
       "(observability-constrained update; the shipped simulation configs use it)"),
    _k("slam_delayed_init", "state.slam_delayed_init", SLAM_DELAYED_INIT, None, "estimator",
       "new SLAM landmarks of a frame: sequential (OpenVINS: one by one, each chi2-tested and "
       "relinearized after the previous one's update) or batch (one covariance growth and one EKF "
       "update for all, each linearized and chi2-tested at the estimate before the batch; the same "
       "posterior for a linear model, equal accuracy measured, faster)", consumer="update/updater_slam.py"),
    _k("integration", "state.integration", INTEGRATION_METHODS, None, "estimator",
       "IMU mean integration: discrete, rk4 or analytical"),
    _k("use_stereo", "use_stereo", "bool", None, "estimator",
       "track stereo constraints between camera pairs (with >= 2 cameras)",
       consumer="core/vio_manager.py, track/, sim/"),
    _k("max_cameras", ("max_cameras", "state.num_cameras"), "int", ge(1, 16), "estimator",
       "number of cameras used (cam0..cam{N-1} of the Kalibr file)", consumer="core/vio_manager.py, state/, sim/"),
    _k("calib_cam_extrinsics", "state.do_calib_camera_pose", "bool", None, "estimator",
       "estimate camera-IMU extrinsics online"),
    _k("calib_cam_intrinsics", "state.do_calib_camera_intrinsics", "bool", None, "estimator",
       "estimate focal, center and distortion online"),
    _k("calib_cam_timeoffset", "state.do_calib_camera_timeoffset", "bool", None, "estimator",
       "estimate the camera-IMU time offset online"),
    _k("calib_imu_intrinsics", "state.do_calib_imu_intrinsics", "bool", None, "estimator",
       "estimate the IMU intrinsics online (OpenVINS v2.7): D_w, D_a (6 each) and R_GYROtoIMU (Kalibr "
       "imu0 model kalibr) or R_ACCtoIMU (model rpng), initial values from the Kalibr IMU file "
       "(Tw, Ta, R_IMUtoGYRO, R_IMUtoACC); not with try_zupt (refused)"),
    _k("calib_imu_g_sensitivity", "state.do_calib_imu_g_sensitivity", "bool", None, "estimator",
       "also estimate the gyroscope g-sensitivity T_g (9, initial value Tg of the Kalibr IMU file); "
       "needs calib_imu_intrinsics: true (refused otherwise)"),
    _k("max_clones", "state.max_clone_size", "int", ge(2), "estimator",
       "clones in the sliding window"),
    _k("max_slam", "state.max_slam_features", "int", _NONNEG, "estimator",
       "SLAM landmarks kept in the state (0: MSCKF only)"),
    _k("max_slam_in_update", "state.max_slam_in_update", "int", ge(1), "estimator",
       "SLAM features per update batch"),
    _k("max_msckf_in_update", "state.max_msckf_in_update", "int", ge(1), "estimator",
       "MSCKF features used per update"),
    _k("dt_slam_delay", "dt_slam_delay", "float", _NONNEG, "estimator",
       "seconds after initialization before SLAM features are added"),
    _k("gravity_mag", "gravity_mag", "float", _POS, "estimator", "gravity magnitude [m/s^2]",
       consumer="core/vio_manager.py, init/, sim/"),
    _k("feat_rep_msckf", "state.feat_rep_msckf", FEATURE_REPRESENTATIONS, None, "estimator",
       "MSCKF feature representation"),
    _k("feat_rep_slam", "state.feat_rep_slam", FEATURE_REPRESENTATIONS, None, "estimator",
       "SLAM feature representation"),
    _k("feat_rep_aruco", "state.feat_rep_aruco", FEATURE_REPRESENTATIONS, None, "estimator",
       "ArUco feature representation"),
    # IMU reading ranges (input validation)
    _k("imu_max_gyro", "imu_max_gyro", "float", gt(0, 1000.0), "inputs",
       "largest credible angular rate on any axis [rad/s]; an IMU reading beyond it (or not finite) is "
       "refused with its file and line (35 rad/s = 2000 deg/s covers consumer and tactical IMUs)",
       consumer=_LOADERS),
    _k("imu_max_accel", "imu_max_accel", "float", gt(0, 10000.0), "inputs",
       "largest credible specific force on any axis [m/s^2]; an IMU reading beyond it (or not finite) is "
       "refused with its file and line (160 m/s^2 = 16 g covers consumer and tactical IMUs)",
       consumer=_LOADERS),
    # fault handling (docs/faults.md)
    _k("imu_max_gap", "state.imu_max_gap", "float", ge(0, 60.0), "faults",
       "longest IMU gap [s] propagated through (WARNING, inflated noise); a longer one is refused "
       "with its file, line and time", consumer="state/propagator.py, " + _LOADERS),
    _k("monitor_enabled", "robust.monitor_enabled", "bool", None, "faults",
       "innovation-consistency monitor: detects a filter drifting from its measurements, names the "
       "likely cause, inflates the covariance"),
    _k("monitor_window", "robust.monitor_window", "int", ge(1, 1000), "faults",
       "updates in the monitor's NIS window"),
    _k("monitor_nis_threshold", "robust.monitor_nis_threshold", "float", gt(1.0, 100.0), "faults",
       "alarm when the window's median chi2/dof exceeds this times the run's own level"),
    _k("monitor_min_features", "robust.monitor_min_features", "int", ge(1), "faults",
       "features the NIS window (and a frame alone) needs before it judges"),
    _k("monitor_cooldown", "robust.monitor_cooldown", "int", ge(0), "faults",
       "updates after an alarm before the next"),
    _k("monitor_inflation", "robust.monitor_inflation", "float", ge(0, 1000.0), "faults",
       "k of the k dx dx^T covariance inflation on an alarm"),
    _k("monitor_drift_window", "robust.monitor_drift_window", "int", ge(2, 10000), "faults",
       "updates whose bias/velocity corrections the drift test sums"),
    _k("monitor_drift_short_window", "robust.monitor_drift_short_window", "int", ge(0, 10000),
       "faults", "updates of the drift test's second, short window (its own level; a large bias "
       "step stands out there first); below 2 or at least monitor_drift_window: off"),
    _k("monitor_drift_threshold", "robust.monitor_drift_threshold", "float", _POS, "faults",
       "chi2 (3 dof) of the summed corrections, times the run's own level of it (1 for a "
       "consistent filter), that raises the drift alarm"),
    _k("up_msckf_max_reproj_sigma", "robust.max_reproj_sigma", "float", _POS, "faults",
       "a track whose largest reprojection residual through its triangulated point exceeds this "
       "many up_msckf_sigma_px is refused before the chi2 gate (a large value: off)"),
    _k("up_msckf_retest_mult", "robust.retest_mult", "float", _NONNEG, "faults",
       "in the 50 updates after an innovation-monitor alarm (its recovery), chi2-rejected MSCKF "
       "features below this multiple of their threshold are re-tested after the update (0: off)"),
    # priors of the calibration states
    _k("prior_std_ext_ori", "state.prior_std_ext_ori", "float", gt(0, 3.2), "priors",
       "initial std of the camera-IMU rotation [rad] (also the MLE's prior with init_dyn_mle_opt_calib)",
       consumer=_CALIB_PRIOR),
    _k("prior_std_ext_pos", "state.prior_std_ext_pos", "float", _POS, "priors",
       "initial std of the camera-IMU position [m] (also the MLE's prior with init_dyn_mle_opt_calib)",
       consumer=_CALIB_PRIOR),
    _k("prior_std_focal_center", "state.prior_std_focal_center", "float", _POS, "priors",
       "initial std of focal lengths and center [px] (also the MLE's prior with init_dyn_mle_opt_calib)",
       consumer=_CALIB_PRIOR),
    _k("prior_std_distortion", "state.prior_std_distortion", "float", _POS, "priors",
       "initial std of the distortion coefficients (also the MLE's prior with init_dyn_mle_opt_calib)",
       consumer=_CALIB_PRIOR),
    _k("prior_std_timeoffset", "state.prior_std_timeoffset", "float", _POS, "priors",
       "initial std of the camera-IMU time offset [s] (also the MLE's prior with init_dyn_mle_opt_calib)",
       consumer=_CALIB_PRIOR),
    _k("prior_std_imu_dw", "state.prior_std_imu_dw", "float", _POS, "priors",
       "initial std of each D_w entry (not an OpenVINS key: OpenVINS hard-codes 0.005)"),
    _k("prior_std_imu_da", "state.prior_std_imu_da", "float", _POS, "priors",
       "initial std of each D_a entry (not an OpenVINS key: OpenVINS hard-codes 0.008)"),
    _k("prior_std_imu_tg", "state.prior_std_imu_tg", "float", _POS, "priors",
       "initial std of each T_g entry [rad/s per m/s^2] (not an OpenVINS key: OpenVINS hard-codes 0.005)"),
    _k("prior_std_imu_rot", "state.prior_std_imu_rot", "float", gt(0, 3.2), "priors",
       "initial std of R_GYROtoIMU / R_ACCtoIMU [rad] (not an OpenVINS key: OpenVINS hard-codes 0.005)"),
    # zero-velocity update
    _k("try_zupt", "zupt.try_zupt", "bool", None, "zupt", "try zero-velocity updates"),
    _k("zupt_chi2_multipler", "zupt.zupt_chi2_multipler", "float", _NONNEG, "zupt",
       "chi2 multiplier of the IMU-based test (0: disparity only)"),
    _k("zupt_max_velocity", "zupt.zupt_max_velocity", "float", _POS, "zupt",
       "max estimated speed for a ZUPT [m/s]"),
    _k("zupt_noise_multiplier", "zupt.zupt_noise_multiplier", "float", _POS, "zupt",
       "IMU noise inflation in the ZUPT"),
    _k("zupt_max_disparity", "zupt.zupt_max_disparity", "float", _NONNEG, "zupt",
       "max mean disparity for a ZUPT [px] (0: IMU only)"),
    _k("zupt_only_at_beginning", "zupt.zupt_only_at_beginning", "bool", None, "zupt",
       "only ZUPT before the platform first moves"),
    _k("zupt_mode", "zupt.zupt_mode", ZUPT_MODES, None, "zupt",
       "ekf (the rest informs the whole state), hold_position (the same, IMU position held while "
       "at rest), hold (IMU position and clone poses held) or ekf_deferred (ekf, the IMU "
       "position's correction applied when motion resumes)"),
    # initialization
    _k("init_window_time", "init.init_window_time", "float", _POS, "init", "window of IMU/camera data [s]"),
    _k("init_imu_thresh", "init.init_imu_thresh", "float", _NONNEG, "init",
       "accelerometer std that marks excitation (a jerk)"),
    _k("init_max_disparity", "init.init_max_disparity", "float", _NONNEG, "init",
       "max disparity to call the platform stationary [px]"),
    _k("init_max_features", "init.init_max_features", "int", _POS, "init", "features tracked for init"),
    _k("init_dyn_use", "init.init_dyn_use", "bool", None, "init", "use the dynamic initializer"),
    _k("init_dyn_mle_opt_calib", "init.init_dyn_mle_opt_calib", "bool", None, "init",
       "the dynamic initializer's MLE also optimizes the camera calibration: every camera's extrinsics "
       "and intrinsics (focal, center, radtan or equidistant distortion) and the time offset, with priors "
       "at the config's values and the prior_std_* stds (the filter's calibration priors); the filter "
       "starts from the refined calibration, with its MLE covariance where calib_cam_* is on "
       "(OpenVINS's configs set false, its comment: not recommended)",
       consumer="init/dynamic_init.py, init/mle.py, core/vio_manager.py (hand-over)"),
    _k("init_dyn_mle_max_iter", "init.init_dyn_mle_max_iter", "int", _NONNEG, "init",
       "MLE iterations (0: skip the MLE)"),
    _k("init_dyn_mle_max_time", "init.init_dyn_mle_max_time", "float", _NONNEG, "init",
       "MLE wall-clock budget [s]; applied only with init_dyn_mle_time_budget: true"),
    _k("init_dyn_mle_time_budget", "init.init_dyn_mle_time_budget", "bool", None, "init",
       "also stop the MLE after init_dyn_mle_max_time seconds of wall-clock time (OpenVINS's behaviour). "
       "Off by default: the MLE is bounded by init_dyn_mle_max_iter alone, so a run depends only on its "
       "settings and seed; on, the result depends on the machine load (not an OpenVINS key)"),
    _k("init_dyn_mle_max_threads", "init.init_dyn_mle_max_threads", "int", ge(1), "init",
       "Numba threads of the dynamic initializer's MLE, bounded by NUMBA_NUM_THREADS (the CPUs) and "
       "restored afterwards: its camera factors (residuals and Jacobians, one observation per task) run "
       "in parallel; results are byte-identical for any count. The dense algebra (J^T J, Cholesky) "
       "stays on one BLAS thread: BLAS thread counts change the last bits (docs/zupt_and_init.md)",
       consumer="init/dynamic_init.py (mle_threads), init/kernels.py"),
    _k("init_dyn_num_pose", "init.init_dyn_num_pose", "int", ge(3), "init",
       "poses in the window (evenly spaced)"),
    _k("init_dyn_min_deg", "init.init_dyn_min_deg", "float", ge(0, 180.0), "init",
       "orientation change needed to try [deg]"),
    _k("init_dyn_inflation_ori", "init.init_dyn_inflation_ori", "float", _POS, "init",
       "inflation of the recovered orientation covariance"),
    _k("init_dyn_inflation_vel", "init.init_dyn_inflation_vel", "float", _POS, "init",
       "inflation of the recovered velocity covariance"),
    _k("init_dyn_inflation_bg", "init.init_dyn_inflation_bg", "float", _POS, "init",
       "inflation of the recovered gyro-bias covariance"),
    _k("init_dyn_inflation_ba", "init.init_dyn_inflation_ba", "float", _POS, "init",
       "inflation of the recovered accel-bias covariance"),
    _k("init_dyn_min_rec_cond", "init.init_dyn_min_rec_cond", "float", ge(0, 1.0), "init",
       "min reciprocal condition number of the information"),
    _k("init_dyn_max_scale_std", "init.init_dyn_max_scale_std", "float", ge(0, 1.0), "init",
       "refuse a window whose MLE leaves the scale uncertain by more than this relative std (std of the "
       "displacement from the first to the last pose along itself, over its length) and try again at the "
       "next frame; 0: off (OpenVINS). Not an OpenVINS key: a wrong scale handed over makes the filter's "
       "first seconds drift (docs/zupt_and_init.md)"),
    _k("init_dyn_bias_g", "init.init_dyn_bias_g", "vec3", Range(-1.0, 1.0), "init",
       "initial gyro bias guess [rad/s] (each axis)"),
    _k("init_dyn_bias_a", "init.init_dyn_bias_a", "vec3", Range(-10.0, 10.0), "init",
       "initial accel bias guess [m/s^2] (each axis)"),
    _k("init_dyn_prior_sigma_bg", "init.init_dyn_prior_sigma_bg", "float", _POS, "init",
       "MLE prior std of the gyro bias around init_dyn_bias_g [rad/s] (not an OpenVINS key: OpenVINS "
       "hard-codes 0.05)"),
    _k("init_dyn_prior_sigma_ba", "init.init_dyn_prior_sigma_ba", "float", _POS, "init",
       "MLE prior std of the accel bias around init_dyn_bias_a [m/s^2] (not an OpenVINS key: OpenVINS "
       "hard-codes 0.10)"),
    # output
    _k("record_timing_information", "record_timing_information", "bool", None, "output",
       "also write OpenVINS's per-frame timing CSV at record_timing_filepath (timing.csv in --out is "
       "always written)", consumer=_OUTPUT),
    _k("record_timing_filepath", "record_timing_filepath", "str", None, "output",
       "OpenVINS timing CSV (`# timestamp (sec),tracking,propagation,msckf update,[slam update,slam "
       "delayed,]re-tri & marg,total`, seconds; relative to the config folder); truncated by each run",
       consumer=_OUTPUT),
    _k("save_total_state", "save_total_state", "bool", None, "output",
       "also write the full state, its std and the ground truth at filepath_est / filepath_std / "
       "filepath_gt (the state_*.txt files in --out are always written)", consumer=_OUTPUT),
    _k("filepath_est", "filepath_est", "str", None, "output",
       "copy of state_estimate.txt (relative to the config folder); truncated by each run",
       consumer=_OUTPUT),
    _k("filepath_std", "filepath_std", "str", None, "output",
       "copy of state_std.txt (relative to the config folder); truncated by each run", consumer=_OUTPUT),
    _k("filepath_gt", "filepath_gt", "str", None, "output",
       "copy of state_groundtruth.txt (relative to the config folder); truncated by each run, removed by "
       "a run without ground truth", consumer=_OUTPUT),
    # tracker
    _k("use_klt", "tracker.use_klt", "bool", None, "tracker", "KLT tracking (false: ORB descriptors)"),
    _k("num_pts", "tracker.num_pts", "int", _POS, "tracker", "features per camera"),
    _k("fast_threshold", "tracker.fast_threshold", "int", _POS, "tracker", "FAST detector threshold"),
    _k("grid_x", "tracker.grid_x", "int", ge(1), "tracker", "extraction grid columns"),
    _k("grid_y", "tracker.grid_y", "int", ge(1), "tracker", "extraction grid rows"),
    _k("min_px_dist", "tracker.min_px_dist", "int", _NONNEG, "tracker", "min distance between features [px]"),
    _k("detect_min_missing", "tracker.detect_min_missing", "int", _NONNEG, "tracker",
       "KLT: new FAST corners only when at least min(this, num_pts/2) features are missing (0: whenever "
       "one is; OpenVINS: 20)"),
    _k("klt_fb_px", "tracker.klt_fb_px", "float", _NONNEG, "tracker",
       "KLT: forward-backward gate of the frame-to-frame tracks [px]: each track is tracked back into "
       "the last frame and dropped unless it returns within this distance (0: off, OpenVINS)"),
    _k("klt_max_err", "tracker.klt_max_err", "float", _NONNEG, "tracker",
       "KLT: drop a frame-to-frame track whose LK residual (mean absolute grey-level difference of the "
       "window, after equalization) is above this (0: off, OpenVINS)"),
    _k("klt_win_size", "tracker.klt_win_size", "int", ge(3), "tracker",
       "KLT: Lucas-Kanade window side [px] (OpenVINS: 15)"),
    _k("klt_pyr_levels", "tracker.klt_pyr_levels", "int", _NONNEG, "tracker",
       "KLT: pyramid levels above the image (OpenVINS: 5; the top level at 1/32 keeps fast motions "
       "in the LK basin)"),
    _k("track_anchor_px", "tracker.track_anchor_px", "float", _NONNEG, "tracker",
       "KLT and ORB: refine every tracked point by aligning the track's first-frame patch "
       "(affine + gain/bias Lucas-Kanade, 15 x 15) to the new image; a track the refinement moves "
       "more than this [px] or that fails to align is cut (KLT: dropped, ORB: the corner starts a new "
       "track). Bounds the frame-to-frame drift (0: off, OpenVINS)"),
    _k("track_anchor_max_err", "tracker.track_anchor_max_err", "float", _NONNEG, "tracker",
       "with track_anchor_px: also cut a track whose aligned first-frame patch keeps a mean absolute "
       "residual above this [grey levels] (0: no residual test)"),
    _k("knn_ratio", "tracker.knn_ratio", "float", gt(0, 1.0), "tracker", "descriptor ratio test threshold"),
    _k("desc_pool_factor", "tracker.desc_pool_factor", "int", ge(1), "tracker",
       "ORB: match the last frame's features into the best num_pts x this FAST corners of the new frame, "
       "keep the matched ones and fill up to num_pts with new corners (1: OpenVINS, a fresh num_pts "
       "detection matched as it is; FAST's frame-to-frame repeatability limits its track lengths)"),
    _k("track_frequency", "tracker.track_frequency", "float", _POS, "tracker", "max tracking rate [Hz]"),
    _k("downsample_cameras", "tracker.downsample_cameras", "bool", None, "tracker", "halve the images"),
    _k("num_opencv_threads", "tracker.num_opencv_threads", "int", ge(-1), "tracker",
       "OpenCV threads (-1 auto, 0-1 serial)"),
    _k("histogram_method", "tracker.histogram_method", HISTOGRAM_METHODS, None, "tracker",
       "image equalization: NONE, HISTOGRAM or CLAHE"),
    _k("use_mask", "tracker.use_mask", "bool", None, "tracker",
       "apply mask images (mask0, mask1, ... one per camera, required when true; maskK: the mask image of "
       "camera K, relative to the config folder)"),
    _k("use_aruco", "tracker.use_aruco", "bool", None, "tracker", "track ArUco tags"),
    _k("num_aruco", ("tracker.num_aruco", "state.max_aruco_features"), "int", _NONNEG, "tracker",
       "max ArUco tag id"),
    _k("downsize_aruco", "tracker.downsize_aruco", "bool", None, "tracker", "detect tags on half images"),
    # updaters
    _k("up_msckf_sigma_px", "msckf.sigma_pix", "float", _POS, "updaters", "MSCKF pixel noise std [px]",
       consumer="update/updater_msckf.py, init/, sim/"),
    _k("up_msckf_chi2_multipler", "msckf.chi2_multipler", "float", _POS, "updaters",
       "MSCKF chi2 threshold multiplier"),
    _k("up_slam_sigma_px", "slam.sigma_pix", "float", _POS, "updaters", "SLAM pixel noise std [px]"),
    _k("up_slam_chi2_multipler", "slam.chi2_multipler", "float", _POS, "updaters",
       "SLAM chi2 threshold multiplier"),
    _k("up_aruco_sigma_px", "aruco.sigma_pix", "float", _POS, "updaters", "ArUco pixel noise std [px]"),
    _k("up_aruco_chi2_multipler", "aruco.chi2_multipler", "float", _POS, "updaters",
       "ArUco chi2 threshold multiplier"),
    # feature triangulation
    _k("fi_triangulate_1d", "featinit.triangulate_1d", "bool", None, "featinit",
       "depth-only triangulation along the anchor bearing"),
    _k("fi_refine_features", "featinit.refine_features", "bool", None, "featinit",
       "Levenberg-Marquardt refinement after triangulation"),
    _k("fi_max_runs", "featinit.max_runs", "int", _NONNEG, "featinit", "max refinement iterations"),
    _k("fi_init_lamda", "featinit.init_lamda", "float", _POS, "featinit", "initial LM damping"),
    _k("fi_max_lamda", "featinit.max_lamda", "float", _POS, "featinit", "max LM damping"),
    _k("fi_min_dx", "featinit.min_dx", "float", _POS, "featinit", "stop when the step is smaller"),
    _k("fi_min_dcost", "featinit.min_dcost", "float", _POS, "featinit", "stop when the cost drops less"),
    _k("fi_lam_mult", "featinit.lam_mult", "float", gt(1), "featinit", "LM damping multiplier"),
    _k("fi_min_dist", "featinit.min_dist", "float", _POS, "featinit", "min feature depth [m]"),
    _k("fi_max_dist", "featinit.max_dist", "float", _POS, "featinit", "max feature depth [m]"),
    _k("fi_max_baseline", "featinit.max_baseline", "float", _POS, "featinit", "max depth/baseline ratio"),
    _k("fi_max_cond_number", "featinit.max_cond_number", "float", _POS, "featinit",
       "max condition number of the triangulation"),
    # simulator
    _k("sim_traj_path", "sim.sim_traj_path", "str", None, "sim",
       "trajectory to simulate on (relative to the config folder)"),
    _k("sim_seed_state_init", "sim.sim_seed_state_init", "int", _NONNEG, "sim", "seed of the initial state"),
    _k("sim_seed_preturb", "sim.sim_seed_preturb", "int", _NONNEG, "sim", "seed of the calibration perturbation"),
    _k("sim_seed_measurements", "sim.sim_seed_measurements", "int", _NONNEG, "sim",
       "seed of the measurement noise"),
    _k("sim_do_perturbation", "sim.sim_do_perturbation", "bool", None, "sim",
       "perturb the calibration given to the estimator"),
    _k("sim_distance_threshold", "sim.sim_distance_threshold", "float", _POS, "sim",
       "distance travelled before the simulation starts [m]"),
    _k("sim_freq_cam", "sim.sim_freq_cam", "float", _POS, "sim", "camera rate [Hz]"),
    _k("sim_freq_imu", "sim.sim_freq_imu", "float", _POS, "sim", "IMU rate [Hz]"),
    _k("sim_min_feature_gen_dist", "sim.sim_min_feature_gen_dist", "float", _POS, "sim",
       "min distance of generated features [m]"),
    _k("sim_max_feature_gen_dist", "sim.sim_max_feature_gen_dist", "float", _POS, "sim",
       "max distance of generated features [m]"),
    _k("sim_spline_interpolate", "sim.sim_spline_interpolate", "bool", None, "sim",
       "B-spline through the trajectory poses (false: OpenVINS's approximating spline, control points = the "
       "resampled poses, so runs compare with OpenVINS's)"),
    # photometric renderer (sim/render.py, scripts/render_sequence.py; docs/renderer.md)
    _k("sim_render_seed", "sim.sim_render_seed", "int", _NONNEG, "sim_render",
       "scene seed (textures, boxes, light drift phases)"),
    _k("sim_render_room_size", "sim.sim_render_room_size", "vec3", gt(0.0, 1000.0), "sim_render",
       "minimum room size x, y, z [m]"),
    _k("sim_render_room_margin", "sim.sim_render_room_margin", "float", gt(0.0, 1000.0), "sim_render",
       "walls this far beyond the trajectory's bounding box [m]"),
    _k("sim_render_floor_below", "sim.sim_render_floor_below", "float", gt(0.0, 1000.0), "sim_render",
       "floor this far below the lowest pose [m]"),
    _k("sim_render_num_boxes", "sim.sim_render_num_boxes", "int", ge(0, 1000), "sim_render",
       "boxes / pillars inside the room"),
    _k("sim_render_box_min_size", "sim.sim_render_box_min_size", "float", gt(0.0, 1000.0), "sim_render",
       "smallest box footprint side [m]"),
    _k("sim_render_box_max_size", "sim.sim_render_box_max_size", "float", gt(0.0, 1000.0), "sim_render",
       "largest box footprint side [m]"),
    _k("sim_render_clearance", "sim.sim_render_clearance", "float", ge(0.0, 1000.0), "sim_render",
       "boxes keep this distance to the trajectory [m]"),
    _k("sim_render_texel_size", "sim.sim_render_texel_size", "float", gt(0.0, 10.0), "sim_render",
       "texture resolution [m per texel]"),
    _k("sim_render_ambient", "sim.sim_render_ambient", "float", ge(0.0, 10.0), "sim_render",
       "ambient light"),
    _k("sim_render_diffuse", "sim.sim_render_diffuse", "float", ge(0.0, 10.0), "sim_render",
       "Lambertian light of the point light"),
    _k("sim_render_exposure_drift", "sim.sim_render_exposure_drift", "float",
       Range(0.0, 1.0, hi_open=True), "sim_render", "relative amplitude of the exposure drift"),
    _k("sim_render_read_noise", "sim.sim_render_read_noise", "float", ge(0.0, 255.0), "sim_render",
       "Gaussian read noise std [DN]"),
    _k("sim_render_shot_noise", "sim.sim_render_shot_noise", "float", ge(0.0, 255.0), "sim_render",
       "shot noise variance per DN of signal [DN]"),
    _k("sim_render_vignetting", "sim.sim_render_vignetting", "float", Range(0.0, 1.0, hi_open=True),
       "sim_render", "brightness loss at the image corners"),
    _k("sim_render_exposure_time", "sim.sim_render_exposure_time", "float", ge(0.0, 1.0), "sim_render",
       "motion blur exposure time [s] (0: sharp)"),
    _k("sim_render_blur_samples", "sim.sim_render_blur_samples", "int", ge(1, 64), "sim_render",
       "sub-exposures averaged for motion blur"),
    _k("sim_render_aruco_tags", "sim.sim_render_aruco_tags", "int", ge(0, 1000), "sim_render",
       "ArUco DICT_6X6_1000 tags 0..N-1 on one wall"),
    _k("sim_render_aruco_size", "sim.sim_render_aruco_size", "float", gt(0.0, 10.0), "sim_render",
       "ArUco tag side (black square) [m]"),
)
KEY_BY_NAME = {k.name: k for k in KEYS}
FILE_KEYS = ("relative_config_imu", "relative_config_imucam")
FILE_KEY_DEFAULTS = {"relative_config_imu": IMU_FILE_NAME, "relative_config_imucam": IMUCAM_FILE_NAME}
FILE_KEY_DOCS = {"relative_config_imu": "IMU noise file, relative to the config folder",
                 "relative_config_imucam": "camera file, relative to the config folder"}
# ``mask<cam id>``: the mask image file of a camera (any camera id).
MASK_KEY_PATTERN = re.compile(r"mask(\d+)")
# Every key an estimator config may hold (the mask keys listed for cameras 0 and 1, for hints).
KNOWN_KEYS = tuple(k.name for k in KEYS) + FILE_KEYS + ("mask0", "mask1")
# Paths that save_config may make absolute, so a saved copy names the same files.
INPUT_PATH_KEYS = ("sim_traj_path", "record_timing_filepath", "filepath_est", "filepath_std", "filepath_gt")
# Values the project cannot honour: (key, refused value, reason). load_config refuses them.
REFUSED_VALUES = ()
# Keys accepted and validated but deliberately without effect, with the reason (in their doc).
NO_OP_KEYS = ()
# Output path keys that must name different files when their switch is on.
OUTPUT_PATH_GROUPS = (("save_total_state", ("filepath_est", "filepath_std", "filepath_gt")),
                      ("record_timing_information", ("record_timing_filepath",)))
# Pairs (lower key, upper key, strict) whose values must be ordered.
CROSS_CHECKS = (("sim_min_feature_gen_dist", "sim_max_feature_gen_dist", False),
                ("fi_min_dist", "fi_max_dist", True))


# ----------------------------------------------------------------------------------------------
# Kalibr file keys
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FileKey:
    """One key of a Kalibr file (``imu0: ...`` or ``camK: ...``)."""
    name: str
    kind: str        # "float" | "int" | "str" | "matrix" | "list" | a tuple of allowed strings
    range: Range     # numbers (each element of a list); None when not a number
    required: str    # "yes", "no (default ...)" or "one of the two"
    doc: str


# The physical ranges of calibration values live in utils/input_checks.py (the dataset loaders
# use them too): a camera further than MAX_EXTRINSIC_TRANSLATION from its IMU is not mounted on
# the same rigid body in any real rig (cars: ~2 m); focal lengths relative to the image size.
FOCAL_RANGE_REL = Range(FOCAL_MIN_REL, FOCAL_MAX_REL)

KALIBR_IMU_KEYS = (
    FileKey("gyroscope_noise_density", "float", ge(0, 1.0), "yes",
            "gyro white noise sigma_w [rad/s/sqrt(Hz)]"),
    FileKey("gyroscope_random_walk", "float", ge(0, 1.0), "yes",
            "gyro bias random walk sigma_wb [rad/s^2/sqrt(Hz)]"),
    FileKey("accelerometer_noise_density", "float", ge(0, 10.0), "yes",
            "accel white noise sigma_a [m/s^2/sqrt(Hz)]"),
    FileKey("accelerometer_random_walk", "float", ge(0, 10.0), "yes",
            "accel bias random walk sigma_ab [m/s^3/sqrt(Hz)]"),
    FileKey("update_rate", "float", gt(0, 100000.0), "no (200)", "IMU rate [Hz]"),
    FileKey("model", ("kalibr", "calibrated", "rpng"), None, "no (kalibr)",
            "IMU intrinsic model: kalibr (= calibrated; lower-triangular D_w, D_a, R_GYROtoIMU estimated) "
            "or rpng (upper-triangular, R_ACCtoIMU estimated)"),
    FileKey("rostopic", "str", None, "no", "checked, not used"),
    FileKey("time_offset", "float", Range(-1.0, 1.0), "no", "[s] (checked, not used)"),
    FileKey("T_i_b", "matrix", FINITE, "no", "4x4 rigid transform (checked, not used)"),
    FileKey("Tw", "matrix", FINITE, "no (identity)",
            "gyroscope scale/misalignment 3x3 (Kalibr imu0:gyroscopes:M); D_w = Tw^-1 must be the model's "
            "triangle (refused otherwise) and invertible"),
    FileKey("Ta", "matrix", FINITE, "no (identity)",
            "accelerometer scale/misalignment 3x3 (Kalibr imu0:accelerometers:M); D_a = Ta^-1, same checks"),
    FileKey("Tg", "matrix", FINITE, "no (zero)", "gyroscope g-sensitivity 3x3 (Kalibr imu0:gyroscopes:A)"),
    FileKey("R_IMUtoGYRO", "matrix", FINITE, "no (identity)",
            "IMU to gyroscope rotation (orthonormal; Kalibr imu0:gyroscopes:C_gyro_i)"),
    FileKey("R_IMUtoACC", "matrix", FINITE, "no (identity)", "IMU to accelerometer rotation (orthonormal)"),
)
KALIBR_CAM_KEYS = (
    FileKey("T_imu_cam", "matrix", FINITE, "one of the two",
            "camera to IMU, 4x4 [R_CtoI, p_CinI] (OpenVINS convention); rotation orthonormal, last row "
            f"[0, 0, 0, 1], |p_CinI| <= {MAX_EXTRINSIC_TRANSLATION:g} m"),
    FileKey("T_cam_imu", "matrix", FINITE, "one of the two",
            "IMU to camera, 4x4 [R_ItoC, p_IinC] (Kalibr camchain output); used directly; same checks"),
    FileKey("intrinsics", "list", FINITE, "yes",
            f"[fx, fy, cx, cy] [px]: fx, fy in [{FOCAL_MIN_REL:g}, {FOCAL_MAX_REL:g}] x max(width, height); "
            "cx in [0, width], "
            "cy in [0, height]"),
    FileKey("distortion_model", ("radtan", "equidistant", "fisheye"), None, "yes",
            "radtan (k1, k2, p1, p2) or equidistant (k1..k4; fisheye is an alias)"),
    FileKey("distortion_coeffs", "list", Range(-MAX_DISTORTION, MAX_DISTORTION), "yes", "4 numbers"),
    FileKey("resolution", "list", Range(1, 100000), "yes", "[width, height] integers [px]"),
    FileKey("camera_model", ("pinhole",), None, "no", "must be pinhole (omni and others are rejected)"),
    FileKey("timeshift_cam_imu", "float", Range(-MAX_TIMESHIFT, MAX_TIMESHIFT), "no (0)",
            "[s] t_imu = t_cam + timeshift; cam0's value is the estimator's calib_camimu_dt"),
    FileKey("rostopic", "str", None, "no", "kept, not used"),
    FileKey("cam_overlaps", "list", None, "no", "not used"),
    FileKey("T_cn_cnm1", "matrix", FINITE, "no", "4x4 (checked, not used)"),
)
KALIBR_IMU_KEY_BY_NAME = {k.name: k for k in KALIBR_IMU_KEYS}
KALIBR_CAM_KEY_BY_NAME = {k.name: k for k in KALIBR_CAM_KEYS}


def get_attr(obj, path):
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def set_attr(obj, path, value):
    *head, last = path.split(".")
    for part in head:
        obj = getattr(obj, part)
    setattr(obj, last, value)


def config_key_table():
    """``(group, key, default, doc)`` for every estimator_config.yaml key (for docs and help)."""
    from .yaml_io import plain
    return [(k.group, k.name, plain(k.default), k.doc) for k in KEYS]
