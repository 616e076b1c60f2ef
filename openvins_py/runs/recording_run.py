"""Runs of the estimator on a recording on disk (``run_recording.py``, experiments)."""
from ..core.config import ConfigError, sync_shared_options
from .run_loop import interpolated_truth, run_stream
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


def run_on_recording(opts, rec, out_dir):
    """Run the estimator on recording ``rec``, started from its first ground-truth state."""
    truth = interpolated_truth(rec.gt_states)
    stream = recording_stream(rec, opts.calib_camimu_dt)
    return run_stream(opts, stream, truth, (rec.calib_true_dt, rec.calib_true), out_dir,
                      init_state=truth(float(rec.imu_t[0])))
