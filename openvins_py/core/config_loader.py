"""OpenVINS configuration files <-> :class:`VioManagerOptions`.

Reads an OpenVINS ``estimator_config.yaml`` (OpenCV flavour: a first line ``%YAML:1.0`` is
accepted) and the Kalibr files it names (``relative_config_imu``, ``relative_config_imucam``,
relative to the config's folder). Every value is type- and range-checked; a bad value raises
:class:`ConfigError` naming the file, the key and its line. Unknown keys raise a
:class:`ConfigWarning` with the closest known key. The writer (:func:`save_config`) produces
the same three files so that a saved configuration loads back to equal options.
"""
import copy
import dataclasses
import difflib
import os
import re
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from ..state.options import FEATURE_REPRESENTATIONS, INTEGRATION_METHODS, UPDATE_JACOBIANS
from ..track.options import HISTOGRAM_METHODS
from ..utils.quat_ops import quat_2_rot, rot_2_quat
from ..utils.sensor_calib import CameraCalib, ImuNoises
from .options import VERBOSITY_LEVELS, ConfigError, ConfigWarning, VioManagerOptions

DISTORTION_MODELS = ("radtan", "equidistant")
_DISTORTION_ALIASES = {"radtan": "radtan", "equidistant": "equidistant", "fisheye": "equidistant"}
CAMERA_MODELS = ("pinhole",)
IMU_MODELS = ("kalibr", "calibrated", "rpng")
# Kalibr prints ~12 digits; a real rotation is orthonormal far below this.
ORTHONORMAL_TOL = 1e-6
OVERRIDES = "overrides"
IMU_FILE_NAME = "kalibr_imu_chain.yaml"
IMUCAM_FILE_NAME = "kalibr_imucam_chain.yaml"
CONFIG_FILE_NAME = "estimator_config.yaml"


# ----------------------------------------------------------------------------------------------
# YAML reading with line numbers
# ----------------------------------------------------------------------------------------------
class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e-12`` (no dot) as a float, like OpenCV, and OpenCV matrices."""


# Copy the resolver lists: add_implicit_resolver would otherwise append to SafeLoader's own.
_Loader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"))


def _construct_opencv_matrix(loader, node):
    m = loader.construct_mapping(node, deep=True)
    rows, cols, data = m.get("rows"), m.get("cols"), m.get("data")
    if not (isinstance(rows, int) and isinstance(cols, int) and isinstance(data, list)
            and len(data) == rows * cols):
        raise yaml.constructor.ConstructorError(
            None, None, "opencv-matrix needs integer rows, cols and rows*cols data values", node.start_mark)
    return [list(data[r * cols:(r + 1) * cols]) for r in range(rows)]


_Loader.add_constructor("tag:yaml.org,2002:opencv-matrix", _construct_opencv_matrix)


class YamlMapping(dict):
    """A YAML mapping as read by :func:`read_yaml`: key -> :class:`YamlEntry`.

    Its own type tells a mapping read from a file apart from a plain ``dict`` value.
    """


@dataclass
class YamlEntry:
    """One value of a YAML mapping with where it came from (for error messages)."""

    value: object        # a YamlMapping for a nested mapping
    source: str          # file path, or OVERRIDES
    line: int = None     # 1-based line of the key in ``source``

    def place(self):
        """``"<source>, line <n>"`` (just the source when the line is unknown)."""
        return self.source if self.line is None else f"{self.source}, line {self.line}"

    def where(self, key):
        """``"<source>, line <n>: key '<key>'"``: the prefix of an error message."""
        return f"{self.place()}: key '{key}'"


def _strip_opencv_header(text):
    """Blank the ``%YAML:1.0`` directive line and a following ``---`` (line numbers kept)."""
    lines = text.split("\n")
    i = 0
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i < len(lines) and lines[i].lstrip().startswith("%YAML"):
        lines[i] = ""
        j = i + 1
        while j < len(lines) and (not lines[j].strip() or lines[j].lstrip().startswith("#")):
            j += 1
        if j < len(lines) and lines[j].split("#")[0].strip() == "---":
            lines[j] = ""
    return "\n".join(lines)


def _mapping_entries(node, loader, source):
    out = YamlMapping()
    for key_node, value_node in node.value:
        line = key_node.start_mark.line + 1
        if not isinstance(key_node, yaml.ScalarNode):
            raise ConfigError(f"{source}, line {line}: keys must be plain names")
        key = str(loader.construct_object(key_node))
        if key in out:
            raise ConfigError(f"{source}, line {line}: key '{key}' given twice (first on line {out[key].line})")
        if isinstance(value_node, yaml.MappingNode) and value_node.tag == "tag:yaml.org,2002:map":
            value = _mapping_entries(value_node, loader, source)
        else:
            value = loader.construct_object(value_node, deep=True)
        out[key] = YamlEntry(value, source, line)
    return out


def read_yaml(path):
    """Top-level entries of an (OpenCV-flavoured) YAML file as a :class:`YamlMapping`.

    Nested mappings are :class:`YamlMapping` too; every :class:`YamlEntry` keeps its file and
    line. Raises :class:`ConfigError` (naming the file and line) for a missing or unreadable
    file, malformed YAML, a duplicate key or a top level that is not a mapping.
    """
    path = str(path)
    if not os.path.isfile(path):
        raise ConfigError(f"{path}: file not found")
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the file ({exc})") from None
    loader = _Loader(_strip_opencv_header(text))
    try:
        root = loader.get_single_node()
        if root is None:
            return YamlMapping()
        if not isinstance(root, yaml.MappingNode):
            raise ConfigError(f"{path}, line {root.start_mark.line + 1}: the top level must be a mapping "
                              "of keys to values")
        return _mapping_entries(root, loader, path)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else "?"
        raise ConfigError(f"{path}, line {line}: malformed YAML: {exc.problem or exc.context}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: malformed YAML: {exc}") from None
    finally:
        loader.dispose()


# ----------------------------------------------------------------------------------------------
# Value checking
# ----------------------------------------------------------------------------------------------
def _is_number(v):
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def describe_value(v):
    """A value as error messages name it, e.g. ``the string 'abc'``, ``a mapping``."""
    if v is None:
        return "an empty value"
    if isinstance(v, YamlMapping):
        return "a mapping"
    if isinstance(v, (bool, np.bool_)):
        return f"the boolean {str(bool(v)).lower()}"
    if isinstance(v, str):
        return f"the string {v!r}"
    if _is_number(v):
        return f"the number {v!r}"
    if isinstance(v, (list, tuple, np.ndarray)):
        return f"the list {list(v)!r}"
    return f"{type(v).__name__} {v!r}"


_EXPECTED = {"bool": "a boolean (true or false)", "int": "an integer", "float": "a number",
             "str": "a string", "vec3": "a list of 3 numbers"}


def _convert(entry, key, kind):
    """Value of ``entry`` as ``kind`` (bool/int/float/str/vec3 or a tuple of allowed strings)."""
    v = entry.value
    if kind == "bool":
        if isinstance(v, (bool, np.bool_)):
            return bool(v)
    elif kind == "int":
        if isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)):
            return int(v)
    elif kind == "float":
        if _is_number(v):
            return float(v)
    elif kind == "str":
        if isinstance(v, str):
            return v
    elif kind == "vec3":
        if isinstance(v, (list, tuple, np.ndarray)) and len(v) == 3 and all(_is_number(x) for x in v):
            return np.array(v, dtype=float)
    else:
        if isinstance(v, str) and v in kind:
            return v
        raise ConfigError(f"{entry.where(key)}: {describe_value(v)} is not valid; valid values: {', '.join(kind)}")
    raise ConfigError(f"{entry.where(key)}: expected {_EXPECTED[kind]}, got {describe_value(v)}")


def _checked(entry, key, kind, check=None):
    value = _convert(entry, key, kind)
    if check is not None and not check[0](value):
        raise ConfigError(f"{entry.where(key)}: {value!r} is out of range (must be {check[1]})")
    return value


def _gt(lo):
    return (lambda v: v > lo, f"> {lo}")


def _ge(lo):
    return (lambda v: v >= lo, f">= {lo}")


def _matrix(entry, key, rows, cols):
    v = entry.value
    ok = (isinstance(v, (list, tuple, np.ndarray)) and len(v) == rows
          and all(isinstance(r, (list, tuple, np.ndarray)) and len(r) == cols
                  and all(_is_number(x) for x in r) for r in v))
    if not ok:
        raise ConfigError(f"{entry.where(key)}: expected a {rows}x{cols} matrix (a list of {rows} rows of "
                          f"{cols} numbers), got {describe_value(v) if not isinstance(v, list) else 'a different shape'}")
    return np.array(v, dtype=float)


def _numbers(entry, key, n, kind="float"):
    v = entry.value
    test = _is_number if kind == "float" else (
        lambda x: isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_)))
    if not (isinstance(v, (list, tuple, np.ndarray)) and len(v) == n and all(test(x) for x in v)):
        what = "numbers" if kind == "float" else "integers"
        raise ConfigError(f"{entry.where(key)}: expected a list of {n} {what}, got {describe_value(v)}")
    return np.array(v, dtype=float if kind == "float" else int)


def _check_rotation(R, entry, key):
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if not np.isfinite(err) or err > ORTHONORMAL_TOL or det <= 0.0:
        raise ConfigError(f"{entry.where(key)}: the rotation is not orthonormal "
                          f"(max |R^T R - I| = {err:.3g}, det = {det:.6g}; tolerance {ORTHONORMAL_TOL:g})")


def _check_transform(T, entry, key):
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9, rtol=0.0):
        raise ConfigError(f"{entry.where(key)}: the last row of a 4x4 transform must be [0, 0, 0, 1], "
                          f"got {T[3].tolist()}")
    _check_rotation(T[:3, :3], entry, key)


def _warn(message):
    """ConfigWarning attributed to the first caller outside this module."""
    frame, level = sys._getframe(0), 1
    while frame is not None and frame.f_code.co_filename == __file__:
        frame, level = frame.f_back, level + 1
    warnings.warn(message, ConfigWarning, stacklevel=level)


def _warn_unknown(key, entry, known, what="key"):
    match = difflib.get_close_matches(key, list(known), n=1, cutoff=0.6)
    hint = f" (did you mean '{match[0]}'?)" if match else ""
    _warn(f"{entry.place()}: unknown {what} '{key}' ignored{hint}")


# ----------------------------------------------------------------------------------------------
# The estimator_config.yaml keys
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Key:
    name: str
    targets: tuple   # attribute paths inside VioManagerOptions, e.g. "state.max_clone_size"
    kind: object     # "bool" | "int" | "float" | "str" | "vec3" | tuple of allowed strings
    check: tuple     # (predicate, description) or None
    group: str
    doc: str


def _k(name, targets, kind, check, group, doc):
    return _Key(name, (targets,) if isinstance(targets, str) else tuple(targets), kind, check, group, doc)


_POS, _NONNEG = _gt(0), _ge(0)
_KEYS = (
    # estimator / state
    _k("verbosity", "verbosity", VERBOSITY_LEVELS, None, "estimator", "log level"),
    _k("use_fej", "state.do_fej", "bool", None, "estimator", "first-estimate Jacobians (consistency)"),
    _k("update_jacobians", "state.update_jacobians", UPDATE_JACOBIANS, None, "estimator",
       "with use_fej, visual update Jacobians (MSCKF, SLAM): fej (at the first estimates) or oc "
       "(at the current estimates, the first estimates' yaw/position directions projected out)"),
    _k("integration", "state.integration", INTEGRATION_METHODS, None, "estimator",
       "IMU mean integration: discrete, rk4 or analytical"),
    _k("use_stereo", "use_stereo", "bool", None, "estimator",
       "track stereo constraints between camera pairs (with >= 2 cameras)"),
    _k("max_cameras", ("max_cameras", "state.num_cameras"), "int", _ge(1), "estimator",
       "number of cameras used (cam0..cam{N-1} of the Kalibr file)"),
    _k("calib_cam_extrinsics", "state.do_calib_camera_pose", "bool", None, "estimator",
       "estimate camera-IMU extrinsics online"),
    _k("calib_cam_intrinsics", "state.do_calib_camera_intrinsics", "bool", None, "estimator",
       "estimate focal, center and distortion online"),
    _k("calib_cam_timeoffset", "state.do_calib_camera_timeoffset", "bool", None, "estimator",
       "estimate the camera-IMU time offset online"),
    _k("calib_imu_intrinsics", "calib_imu_intrinsics", "bool", None, "estimator",
       "IMU intrinsics calibration (accepted, not supported: ignored)"),
    _k("calib_imu_g_sensitivity", "calib_imu_g_sensitivity", "bool", None, "estimator",
       "gyroscope g-sensitivity calibration (accepted, not supported: ignored)"),
    _k("max_clones", "state.max_clone_size", "int", _ge(2), "estimator", "clones in the sliding window"),
    _k("max_slam", "state.max_slam_features", "int", _NONNEG, "estimator",
       "SLAM landmarks kept in the state (0: MSCKF only)"),
    _k("max_slam_in_update", "state.max_slam_in_update", "int", _ge(1), "estimator",
       "SLAM features per update batch"),
    _k("max_msckf_in_update", "state.max_msckf_in_update", "int", _ge(1), "estimator",
       "MSCKF features used per update"),
    _k("dt_slam_delay", "dt_slam_delay", "float", _NONNEG, "estimator",
       "seconds after initialization before SLAM features are added"),
    _k("gravity_mag", "gravity_mag", "float", _POS, "estimator", "gravity magnitude [m/s^2]"),
    _k("feat_rep_msckf", "state.feat_rep_msckf", FEATURE_REPRESENTATIONS, None, "estimator",
       "MSCKF feature representation"),
    _k("feat_rep_slam", "state.feat_rep_slam", FEATURE_REPRESENTATIONS, None, "estimator",
       "SLAM feature representation"),
    _k("feat_rep_aruco", "state.feat_rep_aruco", FEATURE_REPRESENTATIONS, None, "estimator",
       "ArUco feature representation"),
    # priors of the calibration states
    _k("prior_std_ext_ori", "state.prior_std_ext_ori", "float", _POS, "priors",
       "initial std of the camera-IMU rotation [rad]"),
    _k("prior_std_ext_pos", "state.prior_std_ext_pos", "float", _POS, "priors",
       "initial std of the camera-IMU position [m]"),
    _k("prior_std_focal_center", "state.prior_std_focal_center", "float", _POS, "priors",
       "initial std of focal lengths and center [px]"),
    _k("prior_std_distortion", "state.prior_std_distortion", "float", _POS, "priors",
       "initial std of the distortion coefficients"),
    _k("prior_std_timeoffset", "state.prior_std_timeoffset", "float", _POS, "priors",
       "initial std of the camera-IMU time offset [s]"),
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
    # initialization
    _k("init_window_time", "init.init_window_time", "float", _POS, "init", "window of IMU/camera data [s]"),
    _k("init_imu_thresh", "init.init_imu_thresh", "float", _NONNEG, "init",
       "accelerometer std that marks excitation (a jerk)"),
    _k("init_max_disparity", "init.init_max_disparity", "float", _NONNEG, "init",
       "max disparity to call the platform stationary [px]"),
    _k("init_max_features", "init.init_max_features", "int", _POS, "init", "features tracked for init"),
    _k("init_dyn_use", "init.init_dyn_use", "bool", None, "init", "use the dynamic initializer"),
    _k("init_dyn_mle_opt_calib", "init.init_dyn_mle_opt_calib", "bool", None, "init",
       "optimize calibration in the MLE"),
    _k("init_dyn_mle_max_iter", "init.init_dyn_mle_max_iter", "int", _NONNEG, "init",
       "MLE iterations (0: skip the MLE)"),
    _k("init_dyn_mle_max_time", "init.init_dyn_mle_max_time", "float", _NONNEG, "init", "MLE time budget [s]"),
    _k("init_dyn_mle_max_threads", "init.init_dyn_mle_max_threads", "int", _ge(1), "init", "MLE threads"),
    _k("init_dyn_num_pose", "init.init_dyn_num_pose", "int", _ge(3), "init",
       "poses in the window (evenly spaced)"),
    _k("init_dyn_min_deg", "init.init_dyn_min_deg", "float", _NONNEG, "init",
       "orientation change needed to try [deg]"),
    _k("init_dyn_inflation_ori", "init.init_dyn_inflation_ori", "float", _POS, "init",
       "inflation of the recovered orientation covariance"),
    _k("init_dyn_inflation_vel", "init.init_dyn_inflation_vel", "float", _POS, "init",
       "inflation of the recovered velocity covariance"),
    _k("init_dyn_inflation_bg", "init.init_dyn_inflation_bg", "float", _POS, "init",
       "inflation of the recovered gyro-bias covariance"),
    _k("init_dyn_inflation_ba", "init.init_dyn_inflation_ba", "float", _POS, "init",
       "inflation of the recovered accel-bias covariance"),
    _k("init_dyn_min_rec_cond", "init.init_dyn_min_rec_cond", "float", _NONNEG, "init",
       "min reciprocal condition number of the information"),
    _k("init_dyn_bias_g", "init.init_dyn_bias_g", "vec3", None, "init", "initial gyro bias guess [rad/s]"),
    _k("init_dyn_bias_a", "init.init_dyn_bias_a", "vec3", None, "init", "initial accel bias guess [m/s^2]"),
    _k("init_dyn_prior_sigma_bg", "init.init_dyn_prior_sigma_bg", "float", _POS, "init",
       "MLE prior std of the gyro bias around init_dyn_bias_g [rad/s]"),
    _k("init_dyn_prior_sigma_ba", "init.init_dyn_prior_sigma_ba", "float", _POS, "init",
       "MLE prior std of the accel bias around init_dyn_bias_a [m/s^2]"),
    # output
    _k("record_timing_information", "record_timing_information", "bool", None, "output",
       "record per-frame timing"),
    _k("record_timing_filepath", "record_timing_filepath", "str", None, "output", "timing file"),
    _k("save_total_state", "save_total_state", "bool", None, "output",
       "save the full state, its std and the ground truth"),
    _k("filepath_est", "filepath_est", "str", None, "output", "estimated state file"),
    _k("filepath_std", "filepath_std", "str", None, "output", "state standard deviation file"),
    _k("filepath_gt", "filepath_gt", "str", None, "output", "ground-truth state file"),
    # tracker
    _k("use_klt", "tracker.use_klt", "bool", None, "tracker", "KLT tracking (false: ORB descriptors)"),
    _k("num_pts", "tracker.num_pts", "int", _POS, "tracker", "features per camera"),
    _k("fast_threshold", "tracker.fast_threshold", "int", _POS, "tracker", "FAST detector threshold"),
    _k("grid_x", "tracker.grid_x", "int", _ge(1), "tracker", "extraction grid columns"),
    _k("grid_y", "tracker.grid_y", "int", _ge(1), "tracker", "extraction grid rows"),
    _k("min_px_dist", "tracker.min_px_dist", "int", _NONNEG, "tracker", "min distance between features [px]"),
    _k("knn_ratio", "tracker.knn_ratio", "float", (lambda v: 0.0 < v <= 1.0, "in (0, 1]"), "tracker",
       "descriptor ratio test threshold"),
    _k("track_frequency", "tracker.track_frequency", "float", _POS, "tracker", "max tracking rate [Hz]"),
    _k("downsample_cameras", "tracker.downsample_cameras", "bool", None, "tracker", "halve the images"),
    _k("num_opencv_threads", "tracker.num_opencv_threads", "int", _ge(-1), "tracker",
       "OpenCV threads (-1 auto, 0-1 serial)"),
    _k("histogram_method", "tracker.histogram_method", HISTOGRAM_METHODS, None, "tracker",
       "image equalization: NONE, HISTOGRAM or CLAHE"),
    _k("use_mask", "tracker.use_mask", "bool", None, "tracker", "apply mask0, mask1, ... images"),
    _k("use_aruco", "tracker.use_aruco", "bool", None, "tracker", "track ArUco tags"),
    _k("num_aruco", ("tracker.num_aruco", "state.max_aruco_features"), "int", _NONNEG, "tracker",
       "max ArUco tag id"),
    _k("downsize_aruco", "tracker.downsize_aruco", "bool", None, "tracker", "detect tags on half images"),
    # updaters
    _k("up_msckf_sigma_px", "msckf.sigma_pix", "float", _POS, "updaters", "MSCKF pixel noise std [px]"),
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
    _k("fi_lam_mult", "featinit.lam_mult", "float", _gt(1), "featinit", "LM damping multiplier"),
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
       "spline through the trajectory poses (false: OpenVINS's approximating spline)"),
    # photometric renderer (sim/render.py, scripts/render_sequence.py; docs/renderer.md)
    _k("sim_render_seed", "sim.sim_render_seed", "int", _NONNEG, "sim_render",
       "scene seed (textures, boxes, light drift phases)"),
    _k("sim_render_room_size", "sim.sim_render_room_size", "vec3", (lambda v: bool(np.all(v > 0)), "> 0"),
       "sim_render", "minimum room size x, y, z [m]"),
    _k("sim_render_room_margin", "sim.sim_render_room_margin", "float", _POS, "sim_render",
       "walls this far beyond the trajectory's bounding box [m]"),
    _k("sim_render_floor_below", "sim.sim_render_floor_below", "float", _POS, "sim_render",
       "floor this far below the lowest pose [m]"),
    _k("sim_render_num_boxes", "sim.sim_render_num_boxes", "int", _NONNEG, "sim_render",
       "boxes / pillars inside the room"),
    _k("sim_render_box_min_size", "sim.sim_render_box_min_size", "float", _POS, "sim_render",
       "smallest box footprint side [m]"),
    _k("sim_render_box_max_size", "sim.sim_render_box_max_size", "float", _POS, "sim_render",
       "largest box footprint side [m]"),
    _k("sim_render_clearance", "sim.sim_render_clearance", "float", _NONNEG, "sim_render",
       "boxes keep this distance to the trajectory [m]"),
    _k("sim_render_texel_size", "sim.sim_render_texel_size", "float", _POS, "sim_render",
       "texture resolution [m per texel]"),
    _k("sim_render_ambient", "sim.sim_render_ambient", "float", _NONNEG, "sim_render", "ambient light"),
    _k("sim_render_diffuse", "sim.sim_render_diffuse", "float", _NONNEG, "sim_render",
       "Lambertian light of the point light"),
    _k("sim_render_exposure_drift", "sim.sim_render_exposure_drift", "float",
       (lambda v: 0.0 <= v < 1.0, "in [0, 1)"), "sim_render", "relative amplitude of the exposure drift"),
    _k("sim_render_read_noise", "sim.sim_render_read_noise", "float", _NONNEG, "sim_render",
       "Gaussian read noise std [DN]"),
    _k("sim_render_shot_noise", "sim.sim_render_shot_noise", "float", _NONNEG, "sim_render",
       "shot noise variance per DN of signal [DN]"),
    _k("sim_render_vignetting", "sim.sim_render_vignetting", "float", (lambda v: 0.0 <= v < 1.0, "in [0, 1)"),
       "sim_render", "brightness loss at the image corners"),
    _k("sim_render_exposure_time", "sim.sim_render_exposure_time", "float", _NONNEG, "sim_render",
       "motion blur exposure time [s] (0: sharp)"),
    _k("sim_render_blur_samples", "sim.sim_render_blur_samples", "int", _ge(1), "sim_render",
       "sub-exposures averaged for motion blur"),
    _k("sim_render_aruco_tags", "sim.sim_render_aruco_tags", "int", (lambda v: 0 <= v <= 1000, "in [0, 1000]"),
       "sim_render", "ArUco DICT_6X6_1000 tags 0..N-1 on one wall"),
    _k("sim_render_aruco_size", "sim.sim_render_aruco_size", "float", _POS, "sim_render",
       "ArUco tag side (black square) [m]"),
)
_KEY_BY_NAME = {k.name: k for k in _KEYS}
_FILE_KEYS = ("relative_config_imu", "relative_config_imucam")
# ``mask<cam id>``: the mask image file of a camera (any camera id).
MASK_KEY_PATTERN = re.compile(r"mask(\d+)")
# Every key an estimator config may hold (the mask keys listed for cameras 0 and 1, for hints).
KNOWN_KEYS = tuple(k.name for k in _KEYS) + _FILE_KEYS + ("mask0", "mask1")
# Input paths that save_config may make absolute (outputs are left as written).
_INPUT_PATH_KEYS = ("sim_traj_path", "record_timing_filepath")

_IMU_NOISE_KEYS = (("gyroscope_noise_density", "sigma_w"), ("gyroscope_random_walk", "sigma_wb"),
                   ("accelerometer_noise_density", "sigma_a"), ("accelerometer_random_walk", "sigma_ab"))
_IMU_KEYS = tuple(k for k, _ in _IMU_NOISE_KEYS) + (
    "update_rate", "rostopic", "time_offset", "model", "T_i_b", "Tw", "Ta", "Tg", "R_IMUtoGYRO", "R_IMUtoACC")
_CAM_KEYS = ("T_imu_cam", "T_cam_imu", "T_cn_cnm1", "cam_overlaps", "camera_model", "distortion_coeffs",
             "distortion_model", "intrinsics", "resolution", "rostopic", "timeshift_cam_imu")


def _get_attr(obj, path):
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def _set_attr(obj, path, value):
    *head, last = path.split(".")
    for part in head:
        obj = getattr(obj, part)
    setattr(obj, last, value)


# ----------------------------------------------------------------------------------------------
# Kalibr files
# ----------------------------------------------------------------------------------------------
def _load_imu_chain(path):
    entries = read_yaml(path)
    for key, entry in entries.items():
        if key != "imu0":
            if re.fullmatch(r"imu\d+", key):
                _warn(f"{entry.place()}: only imu0 is used; '{key}' ignored")
            else:
                _warn_unknown(key, entry, ["imu0"])
    if "imu0" not in entries:
        raise ConfigError(f"{path}: no 'imu0' entry (a Kalibr IMU chain file is expected)")
    imu = entries["imu0"]
    if not isinstance(imu.value, YamlMapping):
        raise ConfigError(f"{imu.where('imu0')}: expected a mapping of IMU parameters, got "
                          f"{describe_value(imu.value)}")
    m = imu.value
    noises = ImuNoises()
    for key, attr in _IMU_NOISE_KEYS:
        if key not in m:
            raise ConfigError(f"{path}, line {imu.line}: 'imu0' lacks the required key '{key}'")
        setattr(noises, attr, _checked(m[key], f"imu0: {key}", "float", _NONNEG))
    if "update_rate" in m:
        noises.update_rate = _checked(m["update_rate"], "imu0: update_rate", "float", _POS)
    if "rostopic" in m:
        _checked(m["rostopic"], "imu0: rostopic", "str")
    if "time_offset" in m:
        _checked(m["time_offset"], "imu0: time_offset", "float")
    if "model" in m:
        _checked(m["model"], "imu0: model", IMU_MODELS)
    if "T_i_b" in m:
        _check_transform(_matrix(m["T_i_b"], "imu0: T_i_b", 4, 4), m["T_i_b"], "imu0: T_i_b")
    unsupported = []
    for key, reference in (("Tw", np.eye(3)), ("Ta", np.eye(3)), ("Tg", np.zeros((3, 3))),
                           ("R_IMUtoGYRO", np.eye(3)), ("R_IMUtoACC", np.eye(3))):
        if key in m:
            M = _matrix(m[key], f"imu0: {key}", 3, 3)
            if key.startswith("R_"):
                _check_rotation(M, m[key], f"imu0: {key}")
            if not np.allclose(M, reference, atol=1e-12, rtol=0.0):
                unsupported.append(key)
    if unsupported:
        _warn(f"{path}: imu0 IMU intrinsics {', '.join(unsupported)} differ from identity/zero but "
              "IMU intrinsic calibration is not supported; they are ignored")
    for key, entry in m.items():
        if key not in _IMU_KEYS:
            _warn_unknown(f"{key}", entry, _IMU_KEYS, what="imu0 key")
    return noises


def _parse_camera(path, cam_id, entry):
    name = f"cam{cam_id}"
    if not isinstance(entry.value, YamlMapping):
        raise ConfigError(f"{entry.where(name)}: expected a mapping of camera parameters, got "
                          f"{describe_value(entry.value)}")
    m = entry.value

    def required(key):
        if key not in m:
            raise ConfigError(f"{path}, line {entry.line}: '{name}' lacks the required key '{key}'")
        return m[key]

    for key, e in m.items():
        if key not in _CAM_KEYS:
            _warn_unknown(key, e, _CAM_KEYS, what=f"{name} key")
    if "camera_model" in m:
        model = _checked(m["camera_model"], f"{name}: camera_model", "str")
        if model not in CAMERA_MODELS:
            raise ConfigError(f"{m['camera_model'].where(name + ': camera_model')}: camera model '{model}' is not "
                              f"supported; allowed: {', '.join(CAMERA_MODELS)}")
    e = required("distortion_model")
    dist_model = _checked(e, f"{name}: distortion_model", "str")
    if dist_model not in _DISTORTION_ALIASES:
        raise ConfigError(f"{e.where(name + ': distortion_model')}: distortion model '{dist_model}' is not "
                          f"supported; allowed: {', '.join(DISTORTION_MODELS)} (fisheye = equidistant)")
    e = required("intrinsics")
    intrinsics = _numbers(e, f"{name}: intrinsics", 4)
    if not (intrinsics[0] > 0 and intrinsics[1] > 0):
        raise ConfigError(f"{e.where(name + ': intrinsics')}: focal lengths fx, fy must be > 0, got "
                          f"{intrinsics[:2].tolist()}")
    distortion = _numbers(required("distortion_coeffs"), f"{name}: distortion_coeffs", 4)
    e = required("resolution")
    resolution = _numbers(e, f"{name}: resolution", 2, kind="int")
    if not (resolution > 0).all():
        raise ConfigError(f"{e.where(name + ': resolution')}: width and height must be > 0, got "
                          f"{resolution.tolist()}")

    if "T_imu_cam" in m:
        e = m["T_imu_cam"]
        T_CtoI = _matrix(e, f"{name}: T_imu_cam", 4, 4)
        _check_transform(T_CtoI, e, f"{name}: T_imu_cam")
        R_ItoC = np.ascontiguousarray(T_CtoI[:3, :3].T)
        q_ItoC = rot_2_quat(R_ItoC)
        p_IinC = -quat_2_rot(q_ItoC) @ T_CtoI[:3, 3]
        if "T_cam_imu" in m:
            T_ItoC = _matrix(m["T_cam_imu"], f"{name}: T_cam_imu", 4, 4)
            if not np.allclose(T_ItoC @ T_CtoI, np.eye(4), atol=1e-6, rtol=0.0):
                raise ConfigError(f"{m['T_cam_imu'].where(name + ': T_cam_imu')}: T_cam_imu is not the inverse "
                                  f"of T_imu_cam (line {e.line}); give only one of them")
    elif "T_cam_imu" in m:
        e = m["T_cam_imu"]
        T_ItoC = _matrix(e, f"{name}: T_cam_imu", 4, 4)
        _check_transform(T_ItoC, e, f"{name}: T_cam_imu")
        q_ItoC = rot_2_quat(np.ascontiguousarray(T_ItoC[:3, :3]))
        p_IinC = T_ItoC[:3, 3].copy()
    else:
        raise ConfigError(f"{path}, line {entry.line}: '{name}' lacks the extrinsics: give 'T_imu_cam' "
                          "(camera to IMU) or 'T_cam_imu' (IMU to camera)")
    if "T_cn_cnm1" in m:
        _matrix(m["T_cn_cnm1"], f"{name}: T_cn_cnm1", 4, 4)
    timeshift = _checked(m["timeshift_cam_imu"], f"{name}: timeshift_cam_imu", "float") \
        if "timeshift_cam_imu" in m else 0.0
    rostopic = _checked(m["rostopic"], f"{name}: rostopic", "str") if "rostopic" in m else ""
    return CameraCalib(cam_id=cam_id, model=_DISTORTION_ALIASES[dist_model], intrinsics=intrinsics,
                       distortion=distortion, resolution=(int(resolution[0]), int(resolution[1])),
                       q_ItoC=np.asarray(q_ItoC, float), p_IinC=np.asarray(p_IinC, float),
                       timeshift_cam_imu=timeshift, rostopic=rostopic)


def _load_imucam_chain(path, max_cameras, max_cameras_where):
    entries = read_yaml(path)
    cams = {}
    for key, entry in entries.items():
        match = re.fullmatch(r"cam(\d+)", key)
        if match:
            cams[int(match.group(1))] = entry
        else:
            _warn_unknown(key, entry, ["cam0", "cam1"])
    missing = [i for i in range(max_cameras) if i not in cams]
    if missing:
        present = ", ".join(f"cam{i}" for i in sorted(cams)) or "none"
        raise ConfigError(f"{path}: max_cameras is {max_cameras} ({max_cameras_where}) but 'cam{missing[0]}' "
                          f"is missing (cameras present: {present})")
    return [_parse_camera(path, i, cams[i]) for i in range(max_cameras)]


# ----------------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------------
def sync_shared_options(opts):
    """Copy the values that several records share (sim, init, state) from their owners."""
    sim, init = opts.sim, opts.init
    sim.num_pts = opts.tracker.num_pts
    sim.sigma_pix = opts.msckf.sigma_pix
    sim.gravity_mag = opts.gravity_mag
    sim.use_stereo = opts.use_stereo
    sim.max_cameras = opts.max_cameras
    sim.imu_noises = dataclasses.replace(opts.imu_noises)
    sim.cameras = [c.copy() for c in opts.cameras]
    init.gravity_mag = opts.gravity_mag
    init.sigma_pix = opts.msckf.sigma_pix
    init.imu_noises = dataclasses.replace(opts.imu_noises)
    init.cameras = [c.copy() for c in opts.cameras]
    opts.state.num_cameras = opts.max_cameras
    return opts


def load_config(path, overrides=None):
    """Load an OpenVINS ``estimator_config.yaml`` and its Kalibr files into :class:`VioManagerOptions`.

    ``overrides`` maps OpenVINS keys to values applied as if they were in the file (checked the
    same way; errors name 'overrides'). Raises :class:`ConfigError` on any bad file or value;
    unknown keys give a :class:`ConfigWarning`.
    """
    path = os.path.abspath(os.path.expanduser(str(path)))
    entries = read_yaml(path)
    for key, value in (overrides or {}).items():
        entries[str(key)] = YamlEntry(value, OVERRIDES, None)
    for key, entry in entries.items():
        if key not in _KEY_BY_NAME and key not in _FILE_KEYS and not MASK_KEY_PATTERN.fullmatch(key):
            _warn_unknown(key, entry, KNOWN_KEYS)

    opts = VioManagerOptions()
    opts.config_path = path
    for spec in _KEYS:
        entry = entries.get(spec.name)
        if entry is None:
            continue
        value = _checked(entry, spec.name, spec.kind, spec.check)
        for target in spec.targets:
            _set_attr(opts, target, copy.copy(value))

    for key, entry in entries.items():
        match = MASK_KEY_PATTERN.fullmatch(key)
        if match:
            opts.tracker.masks[int(match.group(1))] = _checked(entry, key, "str")
    if opts.tracker.use_mask:
        for i in range(opts.max_cameras):
            if i not in opts.tracker.masks:
                raise ConfigError(f"{entries['use_mask'].where('use_mask')}: use_mask is true but the key "
                                  f"'mask{i}' (mask image of cam{i}) is missing")

    def cross_check(key_lo, key_hi, lo, hi, strict):
        if (hi <= lo) if strict else (hi < lo):
            entry = entries.get(key_hi) or entries.get(key_lo)
            key = key_hi if key_hi in entries else key_lo
            raise ConfigError(f"{entry.where(key)}: {key_hi} ({hi}) must be {'>' if strict else '>='} "
                              f"{key_lo} ({lo})")

    cross_check("sim_min_feature_gen_dist", "sim_max_feature_gen_dist", opts.sim.sim_min_feature_gen_dist,
                opts.sim.sim_max_feature_gen_dist, strict=False)
    cross_check("fi_min_dist", "fi_max_dist", opts.featinit.min_dist, opts.featinit.max_dist, strict=True)
    for key in ("calib_imu_intrinsics", "calib_imu_g_sensitivity"):
        if _get_attr(opts, _KEY_BY_NAME[key].targets[0]):
            _warn(f"{entries[key].where(key)}: IMU intrinsic calibration is not supported; ignored")

    folder = os.path.dirname(path)
    kalibr_paths = {}
    for key, default in zip(_FILE_KEYS, (IMU_FILE_NAME, IMUCAM_FILE_NAME)):
        entry = entries.get(key)
        name = _checked(entry, key, "str") if entry is not None else default
        full = os.path.normpath(os.path.join(folder, os.path.expanduser(name)))
        if not os.path.isfile(full):
            where = entry.where(key) if entry is not None else f"{path}: key '{key}' (absent, default '{default}')"
            raise ConfigError(f"{where}: Kalibr file not found: {full}")
        kalibr_paths[key] = full
    opts.imu_noises = _load_imu_chain(kalibr_paths["relative_config_imu"])
    mc = entries.get("max_cameras")
    mc_where = "default" if mc is None else (f"line {mc.line} of {mc.source}" if mc.line else mc.source)
    opts.cameras = _load_imucam_chain(kalibr_paths["relative_config_imucam"], opts.max_cameras, mc_where)
    opts.calib_camimu_dt = float(opts.cameras[0].timeshift_cam_imu)
    return sync_shared_options(opts)


def resolve_path(options, p):
    """``p`` made absolute against the folder of ``options.config_path`` (absolute paths unchanged)."""
    p = os.path.expanduser(str(p))
    if not p or os.path.isabs(p):
        return p
    base = os.path.dirname(os.path.abspath(options.config_path)) if options.config_path else os.getcwd()
    return os.path.normpath(os.path.join(base, p))


def _plain(v):
    """YAML-dumpable Python value (numpy scalars/arrays to float/int/list)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    if isinstance(v, (np.ndarray, list, tuple)):
        return [_plain(x) for x in v]
    return v


def options_to_dict(opts, absolute_paths=False, imu_file=IMU_FILE_NAME, imucam_file=IMUCAM_FILE_NAME):
    """The ``estimator_config.yaml`` content of ``opts`` as a flat dict of OpenVINS keys.

    With ``absolute_paths`` the input paths (``sim_traj_path``, ``record_timing_filepath``,
    masks) are resolved against the original config folder, so the dict works from anywhere.
    """
    out = {}
    for spec in _KEYS:
        out[spec.name] = _plain(_get_attr(opts, spec.targets[0]))
    for cam_id in sorted(opts.tracker.masks):
        out[f"mask{cam_id}"] = str(opts.tracker.masks[cam_id])
    if absolute_paths:
        for key in list(_INPUT_PATH_KEYS) + [k for k in out if MASK_KEY_PATTERN.fullmatch(k)]:
            if out[key]:
                out[key] = resolve_path(opts, out[key])
    out["relative_config_imu"] = imu_file
    out["relative_config_imucam"] = imucam_file
    return out


def imu_to_yaml_dict(imu_noises):
    """Kalibr ``kalibr_imu_chain.yaml`` content for ``imu_noises``."""
    imu = {key: float(getattr(imu_noises, attr)) for key, attr in _IMU_NOISE_KEYS}
    imu.update(update_rate=float(imu_noises.update_rate), rostopic="/imu0", time_offset=0.0, model="kalibr")
    return {"imu0": imu}


def calibration_to_yaml_dict(cameras, calib_camimu_dt=None):
    """Kalibr ``kalibr_imucam_chain.yaml`` content (``T_imu_cam`` = T_CtoI) for a list of CameraCalib.

    ``calib_camimu_dt``: the single camera-IMU time offset written for every camera (OpenVINS
    estimates one offset); ``None`` writes each camera's own ``timeshift_cam_imu``.
    """
    out = {}
    for i, cam in enumerate(cameras):
        R_CtoI = quat_2_rot(np.ascontiguousarray(cam.q_ItoC, dtype=float)).T
        p_CinI = -R_CtoI @ np.asarray(cam.p_IinC, float)
        T_CtoI = np.eye(4)
        T_CtoI[:3, :3] = R_CtoI
        T_CtoI[:3, 3] = p_CinI
        dt = cam.timeshift_cam_imu if calib_camimu_dt is None else calib_camimu_dt
        entry = {
            "T_imu_cam": _plain(T_CtoI),
            "camera_model": "pinhole",
            "distortion_model": str(cam.model),
            "intrinsics": _plain(np.asarray(cam.intrinsics, float)),
            "distortion_coeffs": _plain(np.asarray(cam.distortion, float)),
            "resolution": [int(cam.resolution[0]), int(cam.resolution[1])],
            "timeshift_cam_imu": float(dt),
        }
        if cam.rostopic:
            entry["rostopic"] = str(cam.rostopic)
        out[f"cam{i}"] = entry
    return out


def write_yaml(path, data, header=""):
    """Write ``data`` as an OpenVINS-style YAML file (``%YAML:1.0`` first line)."""
    lines = ["%YAML:1.0"] + [f"# {h}" for h in header.splitlines()] + [""]
    text = "\n".join(lines) + yaml.safe_dump(_plain_tree(data), sort_keys=False, default_flow_style=None,
                                             width=120)
    Path(path).write_text(text, encoding="utf-8")
    return Path(path)


def _plain_tree(d):
    if isinstance(d, dict):
        return {str(k): _plain_tree(v) for k, v in d.items()}
    return _plain(d)


def save_config(opts, out_dir, absolute_paths=True):
    """Write ``estimator_config.yaml`` + Kalibr files for ``opts`` into ``out_dir``; returns the config path.

    ``load_config`` of the result gives options equal to ``opts`` (see :func:`diff_options`).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if not opts.cameras:
        raise ConfigError("save_config: the options have no cameras to write")
    cam_dict = calibration_to_yaml_dict(opts.cameras)
    cam_dict["cam0"]["timeshift_cam_imu"] = float(opts.calib_camimu_dt)
    source = f"saved by openvins_py from {opts.config_path or 'options built in code'}"
    write_yaml(out_dir / IMU_FILE_NAME, imu_to_yaml_dict(opts.imu_noises), source)
    write_yaml(out_dir / IMUCAM_FILE_NAME, cam_dict, source + "\nT_imu_cam: camera to IMU [R_CtoI | p_CinI]")
    return write_yaml(out_dir / CONFIG_FILE_NAME, options_to_dict(opts, absolute_paths=absolute_paths), source)


def _with_resolved_paths(opts):
    out = copy.deepcopy(opts)
    out.sim.sim_traj_path = resolve_path(opts, opts.sim.sim_traj_path)
    out.record_timing_filepath = resolve_path(opts, opts.record_timing_filepath)
    out.tracker.masks = {k: resolve_path(opts, v) for k, v in opts.tracker.masks.items()}
    return out


def diff_options(a, b, atol=1e-12, resolve_paths=True, _path=""):
    """Differences between two option trees as ``'path: a != b'`` strings (empty: equal).

    Arrays and floats compare within ``atol`` (relative for large values); ``config_path`` is
    skipped. With ``resolve_paths`` the input paths of two VioManagerOptions are compared after
    :func:`resolve_path` (the same file named relative to different folders is equal).
    """
    if resolve_paths and not _path and isinstance(a, VioManagerOptions) and isinstance(b, VioManagerOptions):
        a, b = _with_resolved_paths(a), _with_resolved_paths(b)
    diffs = []
    if dataclasses.is_dataclass(a) and dataclasses.is_dataclass(b) and type(a) is type(b):
        for f in dataclasses.fields(a):
            if f.name == "config_path" and not _path:
                continue
            diffs += diff_options(getattr(a, f.name), getattr(b, f.name), atol, False, f"{_path}{f.name}.")
        return diffs
    name = _path.rstrip(".")
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{name}: keys {sorted(a)} != {sorted(b)}"]
        for k in a:
            diffs += diff_options(a[k], b[k], atol, False, f"{_path}{k}.")
        return diffs
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)) and not (
            all(_is_number(x) for x in a) and all(_is_number(x) for x in b)):
        if len(a) != len(b):
            return [f"{name}: length {len(a)} != {len(b)}"]
        for i, (x, y) in enumerate(zip(a, b)):
            diffs += diff_options(x, y, atol, False, f"{_path}{i}.")
        return diffs
    if isinstance(a, (bool, np.bool_, str)) or isinstance(b, (bool, np.bool_, str)) or a is None or b is None:
        return [] if (type(a) is type(b) or {type(a), type(b)} <= {bool, np.bool_}) and a == b \
            else [f"{name}: {a!r} != {b!r}"]
    try:
        x, y = np.asarray(a, float), np.asarray(b, float)
    except (TypeError, ValueError):
        return [] if a == b else [f"{name}: {a!r} != {b!r}"]
    if x.shape != y.shape or not np.allclose(x, y, atol=atol, rtol=atol):
        return [f"{name}: {a!r} != {b!r}"]
    return []


def config_key_table():
    """``(group, key, default, doc)`` for every estimator_config.yaml key (for docs and help)."""
    defaults = VioManagerOptions()
    return [(k.group, k.name, _plain(_get_attr(defaults, k.targets[0])), k.doc) for k in _KEYS]
