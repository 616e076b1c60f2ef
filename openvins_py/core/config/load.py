"""``load_config``: an OpenVINS ``estimator_config.yaml`` and its Kalibr files -> options."""
import copy
import dataclasses
import os

from .errors import ConfigError, warn_unknown
from .kalibr import load_imu_chain, load_imucam_chain
from .options import VioManagerOptions
from .schema import (CROSS_CHECKS, FILE_KEY_DEFAULTS, FILE_KEYS, KEY_BY_NAME, KEYS, KNOWN_KEYS,
                     MASK_KEY_PATTERN, OUTPUT_PATH_GROUPS, REFUSED_VALUES, get_attr, set_attr)
from .values import checked
from .yaml_io import OVERRIDES, YamlEntry, read_yaml


def sync_shared_options(opts):
    """Copy the values that several records share (sim, init, state) from their owners."""
    sim, init = opts.sim, opts.init
    sim.num_pts = opts.tracker.num_pts
    sim.sigma_pix = opts.msckf.sigma_pix
    sim.gravity_mag = opts.gravity_mag
    sim.use_stereo = opts.use_stereo
    sim.max_cameras = opts.max_cameras
    sim.imu_noises = dataclasses.replace(opts.imu_noises)
    sim.imu_intrinsics = opts.imu_intrinsics.copy()
    sim.calib_imu_intrinsics = opts.state.do_calib_imu_intrinsics
    sim.calib_imu_g_sensitivity = opts.state.do_calib_imu_g_sensitivity
    sim.cameras = [c.copy() for c in opts.cameras]
    init.gravity_mag = opts.gravity_mag
    init.sigma_pix = opts.msckf.sigma_pix
    init.imu_noises = dataclasses.replace(opts.imu_noises)
    init.cameras = [c.copy() for c in opts.cameras]
    for key in ("prior_std_ext_ori", "prior_std_ext_pos", "prior_std_focal_center",
                "prior_std_distortion", "prior_std_timeoffset"):
        setattr(init, key, getattr(opts.state, key))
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
        if key not in KEY_BY_NAME and key not in FILE_KEYS and not MASK_KEY_PATTERN.fullmatch(key):
            warn_unknown(key, entry, KNOWN_KEYS)

    opts = VioManagerOptions()
    opts.config_path = path
    for spec in KEYS:
        entry = entries.get(spec.name)
        if entry is None:
            continue
        value = checked(entry, spec.name, spec.kind, spec.range)
        for target in spec.targets:
            set_attr(opts, target, copy.copy(value))

    for key, entry in entries.items():
        match = MASK_KEY_PATTERN.fullmatch(key)
        if match:
            opts.tracker.masks[int(match.group(1))] = checked(entry, key, "str")
    if opts.tracker.use_mask:
        for i in range(opts.max_cameras):
            if i not in opts.tracker.masks:
                raise ConfigError(f"{entries['use_mask'].where('use_mask')}: use_mask is true but the key "
                                  f"'mask{i}' (mask image of cam{i}) is missing")

    for key_lo, key_hi, strict in CROSS_CHECKS:
        lo = get_attr(opts, KEY_BY_NAME[key_lo].targets[0])
        hi = get_attr(opts, KEY_BY_NAME[key_hi].targets[0])
        if (hi <= lo) if strict else (hi < lo):
            entry = entries.get(key_hi) or entries.get(key_lo)
            key = key_hi if key_hi in entries else key_lo
            raise ConfigError(f"{entry.where(key)}: {key_hi} ({hi}) must be {'>' if strict else '>='} "
                              f"{key_lo} ({lo})")
    for key, value, reason in REFUSED_VALUES:
        if get_attr(opts, KEY_BY_NAME[key].targets[0]) == value:
            where = entries[key].where(key) if key in entries else f"{path}: key '{key}'"
            shown = str(value).lower() if isinstance(value, bool) else repr(value)
            raise ConfigError(f"{where}: {shown} is not supported: {reason}")
    check_output_paths(opts, entries)
    check_imu_intrinsic_keys(opts, entries)

    folder = os.path.dirname(path)
    kalibr_paths = {}
    for key in FILE_KEYS:
        default = FILE_KEY_DEFAULTS[key]
        entry = entries.get(key)
        name = checked(entry, key, "str") if entry is not None else default
        full = os.path.normpath(os.path.join(folder, os.path.expanduser(name)))
        if not os.path.isfile(full):
            where = entry.where(key) if entry is not None else f"{path}: key '{key}' (absent, default '{default}')"
            raise ConfigError(f"{where}: Kalibr file not found: {full}")
        kalibr_paths[key] = full
    opts.imu_noises, opts.imu_intrinsics = load_imu_chain(kalibr_paths["relative_config_imu"],
                                                          with_intrinsics=True)
    if opts.zupt.try_zupt and not opts.imu_intrinsics.is_ideal():
        e = entries["try_zupt"]
        raise ConfigError(f"{e.where('try_zupt')}: true is not supported with the IMU intrinsics of "
                          f"{kalibr_paths['relative_config_imu']} (Tw/Ta/Tg/R_IMUto* not ideal): the "
                          "zero-velocity update reads the raw IMU")
    mc = entries.get("max_cameras")
    mc_where = "default" if mc is None else (f"line {mc.line} of {mc.source}" if mc.line else mc.source)
    opts.cameras = load_imucam_chain(kalibr_paths["relative_config_imucam"], opts.max_cameras, mc_where)
    opts.calib_camimu_dt = float(opts.cameras[0].timeshift_cam_imu)
    return sync_shared_options(opts)


def check_imu_intrinsic_keys(opts, entries):
    """ConfigError for IMU intrinsic settings the estimator cannot honour: g-sensitivity without
    the intrinsics (OpenVINS calibrates T_g only with them) and the zero-velocity update with
    intrinsics calibration (it reads the raw IMU, without the intrinsics)."""
    st = opts.state

    def where(key):
        return entries[key].where(key) if key in entries else f"{opts.config_path}: key '{key}'"
    if st.do_calib_imu_g_sensitivity and not st.do_calib_imu_intrinsics:
        raise ConfigError(f"{where('calib_imu_g_sensitivity')}: true needs calib_imu_intrinsics: true "
                          "(T_g is estimated with the IMU intrinsics, as in OpenVINS)")
    if st.do_calib_imu_intrinsics and opts.zupt.try_zupt:
        raise ConfigError(f"{where('try_zupt')}: true is not supported with calib_imu_intrinsics: true "
                          "(the zero-velocity update reads the raw IMU, without the intrinsics)")


def check_output_paths(opts, entries):
    """ConfigError if two enabled output path keys (filepath_*, record_timing_filepath) name the
    same file, or one is empty."""
    seen = {}
    for switch, keys in OUTPUT_PATH_GROUPS:
        if not get_attr(opts, KEY_BY_NAME[switch].targets[0]):
            continue
        for key in keys:
            entry = entries.get(key)
            where = entry.where(key) if entry is not None else f"{opts.config_path}: key '{key}' (default)"
            p = str(get_attr(opts, KEY_BY_NAME[key].targets[0]))
            if not p.strip():
                raise ConfigError(f"{where}: {switch} is true but the path is empty")
            full = resolve_path(opts, p)
            if full in seen:
                raise ConfigError(f"{where}: {full} is also the file of '{seen[full]}'; each output needs "
                                  f"its own file")
            seen[full] = key


def resolve_path(options, p):
    """``p`` made absolute against the folder of ``options.config_path`` (absolute paths unchanged)."""
    p = os.path.expanduser(str(p))
    if not p or os.path.isabs(p):
        return p
    base = os.path.dirname(os.path.abspath(options.config_path)) if options.config_path else os.getcwd()
    return os.path.normpath(os.path.join(base, p))
