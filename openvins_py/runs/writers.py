"""Run outputs: TUM trajectories, full-state / std files for NEES, timing CSV.

Every writer flushes after each row so a run that fails part-way leaves valid files with
everything estimated up to the failure.

A run owns the files named in :data:`RUN_FILES`, :data:`SUMMARY_FILE` and the
:data:`CONFIG_FOLDER` copy of its configuration: :func:`clear_run_outputs` removes them (and
only them) before a run writes into a folder, so no file of an earlier run is left beside the
new ones (e.g. a ``groundtruth.txt`` that a later evaluation would use).

The config can name more outputs, as in OpenVINS (:func:`config_output_paths`):
``record_timing_information: true`` writes OpenVINS's timing CSV at ``record_timing_filepath``,
``save_total_state: true`` writes the full-state estimate, its std and the ground truth at
``filepath_est`` / ``filepath_std`` / ``filepath_gt`` (besides the copies in ``--out``). The run
owns those files the same way: :func:`clear_config_outputs` removes them when the config is read
(the command-line tools), :class:`RunWriter` truncates them when the estimator starts and removes
one it will not write (``filepath_gt`` without ground truth), so none is left from an earlier run.
"""
import os

import numpy as np

TUM_HEADER = "# timestamp tx ty tz qx qy qz qw\n"
RUN_FILES = ("estimate.txt", "groundtruth.txt", "state_estimate.txt", "state_groundtruth.txt",
             "state_std.txt", "timing.csv")
SUMMARY_FILE = "summary.json"
CONFIG_FOLDER = "config"
CONFIG_FILES = ("estimator_config.yaml", "kalibr_imu_chain.yaml", "kalibr_imucam_chain.yaml")


def clear_run_outputs(out_dir, estimator_files_only=False):
    """Remove the files a run owns from ``out_dir`` (other files stay); returns the removed paths.

    ``estimator_files_only``: just :data:`RUN_FILES` (what :class:`RunWriter` writes)."""
    names = list(RUN_FILES)
    if not estimator_files_only:
        names += [SUMMARY_FILE] + [os.path.join(CONFIG_FOLDER, n) for n in CONFIG_FILES]
    return _remove_files([os.path.join(out_dir, name) for name in names])


def _remove_files(paths):
    """Remove the files (and links) among ``paths``; returns those removed."""
    removed = []
    for path in paths:
        if os.path.isfile(path) or os.path.islink(path):
            os.remove(path)
            removed.append(path)
    return removed


# OpenVINS's ov_msckf timing columns (VioManager with record_timing_information) and the
# TIMING_COMPONENTS of core/vio_manager.py summed into each; the SLAM columns only with SLAM
# features, as OpenVINS writes them. "total" is the sum of every component (zupt included).
OV_TIMING_COLUMNS = (("tracking", ("tracking",)), ("propagation", ("propagation",)),
                     ("msckf update", ("msckf_update",)), ("slam update", ("slam_update",)),
                     ("slam delayed", ("slam_delayed",)), ("re-tri & marg", ("marginalization",)))
OV_SLAM_COLUMNS = ("slam update", "slam delayed")


def config_output_paths(options):
    """``{writer key: absolute path}`` of the outputs the config asks for besides ``--out``.

    Keys: ``ov_timing`` (``record_timing_information``), ``state_estimate``, ``state_std``,
    ``state_groundtruth`` (``save_total_state``). Relative paths are resolved against the config
    folder (:func:`~openvins_py.core.config.resolve_path`)."""
    from ..core.config import resolve_path
    out = {}
    if options.record_timing_information:
        out["ov_timing"] = resolve_path(options, options.record_timing_filepath)
    if options.save_total_state:
        out["state_estimate"] = resolve_path(options, options.filepath_est)
        out["state_std"] = resolve_path(options, options.filepath_std)
        out["state_groundtruth"] = resolve_path(options, options.filepath_gt)
    return out


def clear_config_outputs(options):
    """Remove the files the config names (:func:`config_output_paths`) as soon as the config is
    read, so a run that stops before writing leaves none of an earlier run; returns the removed
    paths."""
    return _remove_files(config_output_paths(options).values())


def ov_timing_header(with_slam):
    cols = [name for name, _ in OV_TIMING_COLUMNS if with_slam or name not in OV_SLAM_COLUMNS]
    return "# timestamp (sec)," + ",".join(cols) + ",total\n"


# OpenVINS's IMU-intrinsics columns after the camera blocks (the model as its enum number:
# 0 kalibr, 1 rpng); the std file has 3 per rotation.
IMU_INTRINSIC_COLUMNS = (["imu_model"] + [f"dw{i}" for i in range(1, 7)] + [f"da{i}" for i in range(1, 7)]
                         + [f"tg{i}" for i in range(1, 10)])
IMU_ROT_COLUMNS = (["q_GYROtoIMU_" + k for k in ("x", "y", "z", "w")]
                   + ["q_ACCtoIMU_" + k for k in ("x", "y", "z", "w")])
IMU_ROT_STD_COLUMNS = (["th_GYROtoIMU_" + k for k in ("x", "y", "z")]
                       + ["th_ACCtoIMU_" + k for k in ("x", "y", "z")])


def full_state_header(num_cams):
    cols = ["timestamp", "qx", "qy", "qz", "qw", "px", "py", "pz", "vx", "vy", "vz",
            "bgx", "bgy", "bgz", "bax", "bay", "baz", "t_offset", "num_cams"]
    for c in range(num_cams):
        cols += [f"cam{c}_{k}" for k in ("fx", "fy", "cx", "cy", "d0", "d1", "d2", "d3",
                                         "qx", "qy", "qz", "qw", "px", "py", "pz")]
    cols += IMU_INTRINSIC_COLUMNS + IMU_ROT_COLUMNS
    return "# " + " ".join(cols) + "\n"


def full_std_header(num_cams):
    cols = ["timestamp", "thx", "thy", "thz", "px", "py", "pz", "vx", "vy", "vz",
            "bgx", "bgy", "bgz", "bax", "bay", "baz", "t_offset", "num_cams"]
    for c in range(num_cams):
        cols += [f"cam{c}_{k}" for k in ("fx", "fy", "cx", "cy", "d0", "d1", "d2", "d3",
                                         "thx", "thy", "thz", "px", "py", "pz")]
    cols += IMU_INTRINSIC_COLUMNS + IMU_ROT_STD_COLUMNS
    return "# " + " ".join(cols) + "\n"


def _fmt(values):
    # Python floats format faster than NumPy scalars (same text)
    vals = np.asarray(values, dtype=np.float64).ravel().tolist()
    return " ".join([f"{v:.9f}" if abs(v) >= 1e-3 or v == 0 else f"{v:.9e}" for v in vals])


class RunWriter:
    """Writes the files of one run into ``out_dir``.

    Files: ``estimate.txt``, ``groundtruth.txt`` (TUM), ``state_estimate.txt``,
    ``state_groundtruth.txt``, ``state_std.txt`` and ``timing.csv``; the two ground-truth
    files only with ``with_groundtruth`` (real data without ground truth has none).
    ``extra_paths`` (:func:`config_output_paths`): the same full-state rows also go to those
    paths, and ``ov_timing`` gets OpenVINS's timing CSV (SLAM columns with ``with_slam``).
    """

    def __init__(self, out_dir, num_cams, timing_components, with_groundtruth=True, extra_paths=None,
                 with_slam=True):
        os.makedirs(out_dir, exist_ok=True)
        # no file of an earlier run stays (e.g. its groundtruth.txt beside a run without truth)
        clear_run_outputs(out_dir, estimator_files_only=True)
        self.out_dir = out_dir
        self.num_cams = num_cams
        self.timing_components = list(timing_components)
        self._files = {}
        self._extra = {}   # writer key -> extra file with the same rows
        self._ov_timing = None
        self._ov_columns = [(name, comps) for name, comps in OV_TIMING_COLUMNS
                            if with_slam or name not in OV_SLAM_COLUMNS]
        extra_paths = dict(extra_paths or {})
        if not with_groundtruth and "state_groundtruth" in extra_paths:
            _remove_files([extra_paths.pop("state_groundtruth")])   # not written: no earlier run's file stays
        own = {os.path.realpath(os.path.join(out_dir, n)) for n in RUN_FILES}
        for key, path in extra_paths.items():
            if os.path.realpath(path) in own:
                continue   # the --out file itself (already written)
            os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
            f = open(path, "w")
            if key == "ov_timing":
                f.write(ov_timing_header(with_slam))
                self._ov_timing = f
            else:
                f.write(full_state_header(num_cams) if key != "state_std" else full_std_header(num_cams))
                self._extra[key] = f
            f.flush()
        self._open("estimate", "estimate.txt", TUM_HEADER)
        if with_groundtruth:
            self._open("groundtruth", "groundtruth.txt", TUM_HEADER)
        self._open("state_estimate", "state_estimate.txt", full_state_header(num_cams))
        if with_groundtruth:
            self._open("state_groundtruth", "state_groundtruth.txt", full_state_header(num_cams))
        self._open("state_std", "state_std.txt", full_std_header(num_cams))
        self._open("timing", "timing.csv", "timestamp," + ",".join(self.timing_components) + ",total\n")

    def _open(self, key, name, header):
        f = open(os.path.join(self.out_dir, name), "w")
        f.write(header)
        f.flush()
        self._files[key] = f

    def _row(self, key, t, values):
        line = f"{t:.9f} " + _fmt(values) + "\n"
        for f in (self._files[key], self._extra.get(key)):
            if f is not None:
                f.write(line)
                f.flush()

    def write_pose(self, key, t, q_GtoI, p_IinG):
        # TUM's Hamilton body-in-global quaternion has the components of the JPL q_GtoI.
        self._row(key, t, np.concatenate([p_IinG, q_GtoI]))

    def write_full_state(self, key, t, values):
        self._row(key, t, values)

    def write_timing(self, t, component_seconds):
        vals = [component_seconds.get(c, 0.0) for c in self.timing_components]
        f = self._files["timing"]
        f.write(f"{t:.9f}," + ",".join(f"{v:.9f}" for v in vals) + f",{sum(vals):.9f}\n")
        f.flush()
        if self._ov_timing is not None:
            cols = [sum(component_seconds.get(c, 0.0) for c in comps) for _, comps in self._ov_columns]
            total = sum(vals)   # as timing.csv's total
            self._ov_timing.write(f"{t:.9f}," + ",".join(f"{v:.9f}" for v in cols) + f",{total:.9f}\n")
            self._ov_timing.flush()

    def close(self):
        for f in list(self._files.values()) + list(self._extra.values()) + [self._ov_timing]:
            if f is None:
                continue
            if not f.closed:
                f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
