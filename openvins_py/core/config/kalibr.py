"""Kalibr files: ``kalibr_imu_chain.yaml`` (IMU noises) and ``kalibr_imucam_chain.yaml`` (cameras).

Reading (every number finite and in the range :mod:`.schema` gives for its key) and the
dictionaries :func:`.save.save_config` writes back.
"""
import re

import numpy as np

from ...utils.quat_ops import quat_2_rot, rot_2_quat
from ...utils.sensor_calib import IMU_MODEL_ALIASES, CameraCalib, ImuIntrinsics, ImuNoises, off_triangle
from .errors import ConfigError, warn, warn_unknown
from ...utils.input_checks import intrinsics_problem
from .schema import (KALIBR_CAM_KEY_BY_NAME, KALIBR_CAM_KEYS, KALIBR_IMU_KEY_BY_NAME,
                     KALIBR_IMU_KEYS, MAX_EXTRINSIC_TRANSLATION)
from .values import check_range, check_rotation, check_transform, checked, describe_value, matrix, numbers
from .yaml_io import YamlMapping, plain, read_yaml

DISTORTION_MODELS = ("radtan", "equidistant")
_DISTORTION_ALIASES = {"radtan": "radtan", "equidistant": "equidistant", "fisheye": "equidistant"}
CAMERA_MODELS = ("pinhole",)
IMU_MODELS = KALIBR_IMU_KEY_BY_NAME["model"].kind

IMU_NOISE_KEYS = (("gyroscope_noise_density", "sigma_w"), ("gyroscope_random_walk", "sigma_wb"),
                  ("accelerometer_noise_density", "sigma_a"), ("accelerometer_random_walk", "sigma_ab"))
_IMU_KEYS = tuple(k.name for k in KALIBR_IMU_KEYS)
_CAM_KEYS = tuple(k.name for k in KALIBR_CAM_KEYS)


def _imu_float(m, key):
    return checked(m[key], f"imu0: {key}", "float", KALIBR_IMU_KEY_BY_NAME[key].range)


# Relative size of the off-triangle part of D = T^-1 that the model cannot represent (OpenVINS
# drops it silently; refused here). Kalibr's M matrices are triangular: their inverses are exact.
TRIANGLE_TOL = 1e-9
# Largest condition number of T_w / T_a (a singular matrix has no D = T^-1).
MAX_INTRINSIC_COND = 1e6


def _imu_intrinsics(m, path):
    """:class:`ImuIntrinsics` of the ``imu0`` mapping ``m`` (OpenVINS v2.7: ``D_w = T_w^-1``,
    ``D_a = T_a^-1``, ``R_GYROtoIMU = R_IMUtoGYRO^T``, ``R_ACCtoIMU = R_IMUtoACC^T``)."""
    model = IMU_MODEL_ALIASES[checked(m["model"], "imu0: model", IMU_MODELS)] if "model" in m else "kalibr"
    mats = {"Tw": np.eye(3), "Ta": np.eye(3), "Tg": np.zeros((3, 3)), "R_IMUtoGYRO": np.eye(3),
            "R_IMUtoACC": np.eye(3)}
    for key in mats:
        if key in m:
            mats[key] = matrix(m[key], f"imu0: {key}", 3, 3)
            if key.startswith("R_"):
                check_rotation(mats[key], m[key], f"imu0: {key}")
    D = {}
    for key in ("Tw", "Ta"):
        T = mats[key]
        where = m[key].where(f"imu0: {key}") if key in m else f"{path}: imu0: {key}"
        cond = float(np.linalg.cond(T))
        if not np.isfinite(cond) or cond > MAX_INTRINSIC_COND:
            raise ConfigError(f"{where}: the matrix is singular (condition number {cond:.3g}); "
                              f"D = {key}^-1 does not exist")
        D[key] = np.linalg.inv(T)
        off = off_triangle(model, D[key])
        if off > TRIANGLE_TOL * float(np.abs(D[key]).max()):
            tri = "lower" if model == "kalibr" else "upper"
            raise ConfigError(f"{where}: {key}^-1 is not {tri} triangular (|off-triangle entry| up to "
                              f"{off:.3g}) but the '{model}' IMU model holds only its {tri} triangle")
    return ImuIntrinsics.from_matrices(model, D["Tw"], D["Ta"], mats["Tg"], mats["R_IMUtoGYRO"].T,
                                       mats["R_IMUtoACC"].T)


def load_imu_chain(path, with_intrinsics=False):
    """:class:`ImuNoises` of ``imu0`` in a Kalibr IMU chain file (and its :class:`ImuIntrinsics`
    with ``with_intrinsics``: returns ``(noises, intrinsics)``)."""
    entries = read_yaml(path)
    for key, entry in entries.items():
        if key != "imu0":
            if re.fullmatch(r"imu\d+", key):
                warn(f"{entry.place()}: only imu0 is used; '{key}' ignored")
            else:
                warn_unknown(key, entry, ["imu0"])
    if "imu0" not in entries:
        raise ConfigError(f"{path}: no 'imu0' entry (a Kalibr IMU chain file is expected)")
    imu = entries["imu0"]
    if not isinstance(imu.value, YamlMapping):
        raise ConfigError(f"{imu.where('imu0')}: expected a mapping of IMU parameters, got "
                          f"{describe_value(imu.value)}")
    m = imu.value
    noises = ImuNoises()
    for key, attr in IMU_NOISE_KEYS:
        if key not in m:
            raise ConfigError(f"{path}, line {imu.line}: 'imu0' lacks the required key '{key}'")
        setattr(noises, attr, _imu_float(m, key))
    if "update_rate" in m:
        noises.update_rate = _imu_float(m, "update_rate")
    if "rostopic" in m:
        checked(m["rostopic"], "imu0: rostopic", "str")
    if "time_offset" in m:
        _imu_float(m, "time_offset")
    if "T_i_b" in m:
        check_transform(matrix(m["T_i_b"], "imu0: T_i_b", 4, 4), m["T_i_b"], "imu0: T_i_b")
    intrinsics = _imu_intrinsics(m, path)
    for key, entry in m.items():
        if key not in _IMU_KEYS:
            warn_unknown(f"{key}", entry, _IMU_KEYS, what="imu0 key")
    return (noises, intrinsics) if with_intrinsics else noises


def _cam_range(key):
    return KALIBR_CAM_KEY_BY_NAME[key].range


def parse_camera(path, cam_id, entry):
    """:class:`CameraCalib` of the ``cam<cam_id>`` entry of a Kalibr camera chain file."""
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
            warn_unknown(key, e, _CAM_KEYS, what=f"{name} key")
    if "camera_model" in m:
        model = checked(m["camera_model"], f"{name}: camera_model", "str")
        if model not in CAMERA_MODELS:
            raise ConfigError(f"{m['camera_model'].where(name + ': camera_model')}: camera model '{model}' is not "
                              f"supported; allowed: {', '.join(CAMERA_MODELS)}")
    e = required("distortion_model")
    dist_model = checked(e, f"{name}: distortion_model", "str")
    if dist_model not in _DISTORTION_ALIASES:
        raise ConfigError(f"{e.where(name + ': distortion_model')}: distortion model '{dist_model}' is not "
                          f"supported; allowed: {', '.join(DISTORTION_MODELS)} (fisheye = equidistant)")
    e_intr = required("intrinsics")
    intrinsics = numbers(e_intr, f"{name}: intrinsics", 4, rng=_cam_range("intrinsics"))
    if not (intrinsics[0] > 0 and intrinsics[1] > 0):
        raise ConfigError(f"{e_intr.where(name + ': intrinsics')}: focal lengths fx, fy must be > 0, got "
                          f"{intrinsics[:2].tolist()}")
    distortion = numbers(required("distortion_coeffs"), f"{name}: distortion_coeffs", 4,
                         rng=_cam_range("distortion_coeffs"))
    e = required("resolution")
    resolution = numbers(e, f"{name}: resolution", 2, kind="int")
    if not (resolution > 0).all():
        raise ConfigError(f"{e.where(name + ': resolution')}: width and height must be > 0, got "
                          f"{resolution.tolist()}")
    check_range(resolution, _cam_range("resolution"), e.where(name + ": resolution"))
    problem = intrinsics_problem(intrinsics, resolution)
    if problem:
        raise ConfigError(f"{e_intr.where(name + ': intrinsics')}: {problem}")

    if "T_imu_cam" in m:
        e = m["T_imu_cam"]
        T_CtoI = matrix(e, f"{name}: T_imu_cam", 4, 4)
        check_transform(T_CtoI, e, f"{name}: T_imu_cam", MAX_EXTRINSIC_TRANSLATION)
        R_ItoC = np.ascontiguousarray(T_CtoI[:3, :3].T)
        q_ItoC = rot_2_quat(R_ItoC)
        p_IinC = -quat_2_rot(q_ItoC) @ T_CtoI[:3, 3]
        if "T_cam_imu" in m:
            T_ItoC = matrix(m["T_cam_imu"], f"{name}: T_cam_imu", 4, 4)
            if not np.allclose(T_ItoC @ T_CtoI, np.eye(4), atol=1e-6, rtol=0.0):
                raise ConfigError(f"{m['T_cam_imu'].where(name + ': T_cam_imu')}: T_cam_imu is not the inverse "
                                  f"of T_imu_cam (line {e.line}); give only one of them")
    elif "T_cam_imu" in m:
        e = m["T_cam_imu"]
        T_ItoC = matrix(e, f"{name}: T_cam_imu", 4, 4)
        check_transform(T_ItoC, e, f"{name}: T_cam_imu", MAX_EXTRINSIC_TRANSLATION)
        q_ItoC = rot_2_quat(np.ascontiguousarray(T_ItoC[:3, :3]))
        p_IinC = T_ItoC[:3, 3].copy()
    else:
        raise ConfigError(f"{path}, line {entry.line}: '{name}' lacks the extrinsics: give 'T_imu_cam' "
                          "(camera to IMU) or 'T_cam_imu' (IMU to camera)")
    if "T_cn_cnm1" in m:
        matrix(m["T_cn_cnm1"], f"{name}: T_cn_cnm1", 4, 4)
    timeshift = checked(m["timeshift_cam_imu"], f"{name}: timeshift_cam_imu", "float",
                        _cam_range("timeshift_cam_imu")) if "timeshift_cam_imu" in m else 0.0
    rostopic = checked(m["rostopic"], f"{name}: rostopic", "str") if "rostopic" in m else ""
    return CameraCalib(cam_id=cam_id, model=_DISTORTION_ALIASES[dist_model], intrinsics=intrinsics,
                       distortion=distortion, resolution=(int(resolution[0]), int(resolution[1])),
                       q_ItoC=np.asarray(q_ItoC, float), p_IinC=np.asarray(p_IinC, float),
                       timeshift_cam_imu=timeshift, rostopic=rostopic)


def load_imucam_chain(path, max_cameras, max_cameras_where):
    """``[CameraCalib]`` of cam0 .. cam{max_cameras-1} of a Kalibr camera chain file."""
    entries = read_yaml(path)
    cams = {}
    for key, entry in entries.items():
        match = re.fullmatch(r"cam(\d+)", key)
        if match:
            cams[int(match.group(1))] = entry
        else:
            warn_unknown(key, entry, ["cam0", "cam1"])
    missing = [i for i in range(max_cameras) if i not in cams]
    if missing:
        present = ", ".join(f"cam{i}" for i in sorted(cams)) or "none"
        raise ConfigError(f"{path}: max_cameras is {max_cameras} ({max_cameras_where}) but 'cam{missing[0]}' "
                          f"is missing (cameras present: {present})")
    return [parse_camera(path, i, cams[i]) for i in range(max_cameras)]


def imu_to_yaml_dict(imu_noises, imu_intrinsics=None):
    """Kalibr ``kalibr_imu_chain.yaml`` content for ``imu_noises`` (and the IMU intrinsics as
    OpenVINS spells them: ``Tw = D_w^-1``, ``R_IMUtoGYRO``, ``Ta = D_a^-1``, ``R_IMUtoACC``, ``Tg``)."""
    imu = {key: float(getattr(imu_noises, attr)) for key, attr in IMU_NOISE_KEYS}
    intr = imu_intrinsics if imu_intrinsics is not None else ImuIntrinsics.identity()
    imu.update(update_rate=float(imu_noises.update_rate), rostopic="/imu0", time_offset=0.0,
               model=str(intr.model))
    if imu_intrinsics is not None:
        imu.update(Tw=plain(np.linalg.inv(intr.Dw())), R_IMUtoGYRO=plain(intr.R_GYROtoIMU().T),
                   Ta=plain(np.linalg.inv(intr.Da())), R_IMUtoACC=plain(intr.R_ACCtoIMU().T),
                   Tg=plain(intr.Tg()))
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
            "T_imu_cam": plain(T_CtoI),
            "camera_model": "pinhole",
            "distortion_model": str(cam.model),
            "intrinsics": plain(np.asarray(cam.intrinsics, float)),
            "distortion_coeffs": plain(np.asarray(cam.distortion, float)),
            "resolution": [int(cam.resolution[0]), int(cam.resolution[1])],
            "timeshift_cam_imu": float(dt),
        }
        if cam.rostopic:
            entry["rostopic"] = str(cam.rostopic)
        out[f"cam{i}"] = entry
    return out
