"""Writing options back as OpenVINS files (:func:`save_config`) and comparing option trees."""
import copy
import dataclasses
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .kalibr import calibration_to_yaml_dict, imu_to_yaml_dict
from .load import resolve_path
from .options import VioManagerOptions
from .schema import (CONFIG_FILE_NAME, IMU_FILE_NAME, IMUCAM_FILE_NAME, INPUT_PATH_KEYS, KEYS,
                     MASK_KEY_PATTERN, get_attr)
from .values import is_number
from .yaml_io import plain, write_yaml


def options_to_dict(opts, absolute_paths=False, imu_file=IMU_FILE_NAME, imucam_file=IMUCAM_FILE_NAME):
    """The ``estimator_config.yaml`` content of ``opts`` as a flat dict of OpenVINS keys.

    With ``absolute_paths`` the input paths (``sim_traj_path``, ``record_timing_filepath``,
    masks) are resolved against the original config folder, so the dict works from anywhere.
    """
    out = {}
    for spec in KEYS:
        out[spec.name] = plain(get_attr(opts, spec.targets[0]))
    for cam_id in sorted(opts.tracker.masks):
        out[f"mask{cam_id}"] = str(opts.tracker.masks[cam_id])
    if absolute_paths:
        for key in list(INPUT_PATH_KEYS) + [k for k in out if MASK_KEY_PATTERN.fullmatch(k)]:
            if out[key]:
                out[key] = resolve_path(opts, out[key])
    out["relative_config_imu"] = imu_file
    out["relative_config_imucam"] = imucam_file
    return out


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
    write_yaml(out_dir / IMU_FILE_NAME, imu_to_yaml_dict(opts.imu_noises, opts.imu_intrinsics), source)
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
            all(is_number(x) for x in a) and all(is_number(x) for x in b)):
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
