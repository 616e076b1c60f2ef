"""Runs of the estimator on a recording on disk (``run_recording.py``, experiments)."""
import numpy as np

from ..core.config import ConfigError, sync_shared_options
from ..core.vio_manager import GT_INIT_STD
from .progress import Progress
from .run_loop import interpolated_truth, run_stream
from .simulation_run import perturbed_start
from .streams import recording_stream

CALIB_SOURCES = ("recording", "config")


def prepare_recording_options(opts, rec, calib="recording"):
    """Options for a run on recording ``rec``: its number of cameras and, with
    ``calib="recording"``, its ``calibration_perturbed.yaml`` as the initial calibration
    (``"config"`` keeps the config's). Raises ``ConfigError`` when the config has too few
    cameras."""
    if calib not in CALIB_SOURCES:
        raise ValueError(f"prepare_recording_options: calib must be one of {CALIB_SOURCES}")
    if calib == "recording":
        opts.cameras = [c.copy() for c in rec.calib_perturbed]
        for c in opts.cameras:
            c.timeshift_cam_imu = rec.calib_perturbed_dt
        opts.calib_camimu_dt = rec.calib_perturbed_dt
    if len(opts.cameras) < rec.num_cameras:
        raise ConfigError(f"{rec.path}: the recording has {rec.num_cameras} cameras, the config "
                          f"{len(opts.cameras)}")
    opts.cameras = opts.cameras[:rec.num_cameras]
    opts.max_cameras = rec.num_cameras
    opts.state.num_cameras = rec.num_cameras
    sync_shared_options(opts)
    return opts


def run_on_recording(opts, rec, out_dir, quiet=True, start_error_seed=None):
    """Run the estimator on recording ``rec``, started from its first ground-truth state.
    ``start_error_seed``: the start is moved by one draw from the start covariance
    (:data:`~openvins_py.core.vio_manager.GT_INIT_STD`, :func:`.simulation_run.perturbed_start`
    with ``default_rng(start_error_seed)``), so the NEES also covers the start error (from the
    exact truth, the unobservable global position and yaw keep their start variance without
    any error, and the NEES reads low)."""
    truth = interpolated_truth(rec.gt_states)
    stream = recording_stream(rec, opts.calib_camimu_dt)
    n_frames = len(np.unique(np.concatenate([tr.timestamps_ns for tr in rec.tracks]))) if rec.tracks else 0
    progress = Progress(n_frames, desc="recording", quiet=quiet)
    init_state = truth(float(rec.imu_t[0]))
    if start_error_seed is not None:
        init_state = perturbed_start(init_state, GT_INIT_STD,
                                     np.random.default_rng(int(start_error_seed)))
    return run_stream(opts, stream, truth, (rec.calib_true_dt, rec.calib_true), out_dir,
                      init_state=init_state, progress=progress)
