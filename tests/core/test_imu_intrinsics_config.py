"""IMU intrinsics in the configs (issue 17 item 1): the Kalibr IMU chain's model, Tw, Ta, Tg,
R_IMUtoGYRO, R_IMUtoACC as OpenVINS v2.7 reads them, the state layout and priors, the keys that
cannot be honoured (one-line ConfigError) and the save/load round trip."""
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from openvins_py.core.config import ConfigError, ConfigWarning, load_config, save_config
from openvins_py.core.config.save import diff_options
from openvins_py.state import State
from openvins_py.state.options import StateOptions
from openvins_py.utils.quat_ops import exp_so3, quat_2_rot

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data" / "openvins_configs"


def _shared(name):
    path = SHARED / name / "estimator_config.yaml"
    if not path.is_file():
        pytest.skip(f"shared OpenVINS config absent: {path}")
    return path


def _load(path, overrides=None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConfigWarning)
        return load_config(path, overrides)


def _yaml_matrix(M):
    return "\n" + "".join(f"    - [{', '.join(repr(float(v)) for v in row)}]\n" for row in M)


def _config_with_imu(tmp_path, model, mats, name="rpng_sim"):
    """A copy of a shared config whose Kalibr IMU file has ``model`` and the matrices ``mats``."""
    src = _shared(name).parent
    dst = tmp_path / name
    shutil.copytree(src, dst)
    lines = (dst / "kalibr_imu_chain.yaml").read_text().splitlines()
    keep, skip = [], False
    for line in lines:   # drop the file's own model and matrices
        key = line.strip().split(":")[0]
        if line.startswith("  ") and not line.startswith("    "):
            skip = key in ("model", "Tw", "Ta", "Tg", "R_IMUtoGYRO", "R_IMUtoACC")
        if not skip:
            keep.append(line)
    keep.append(f'  model: "{model}"')
    for key, M in mats.items():
        keep.append(f"  {key}:" + _yaml_matrix(M).rstrip("\n"))
    (dst / "kalibr_imu_chain.yaml").write_text("\n".join(keep) + "\n")
    return dst / "estimator_config.yaml"


@pytest.mark.parametrize("name", ("euroc_mav", "rpng_sim", "tum_vi"))
def test_shared_kalibr_files_give_the_ideal_kalibr_imu(name):
    opts = _load(_shared(name))
    intr = opts.imu_intrinsics
    assert intr.model == "kalibr" and intr.is_ideal()   # every shared file: identity / zero
    assert opts.state.do_calib_imu_intrinsics == (name == "rpng_sim")
    assert opts.sim.imu_intrinsics.is_ideal() and opts.sim.calib_imu_intrinsics == (name == "rpng_sim")


@pytest.mark.parametrize("model", ("kalibr", "rpng"))
def test_kalibr_matrices_as_openvins_reads_them(tmp_path, model):
    rng = np.random.default_rng(0)
    lower = np.tril(np.ones((3, 3))) if model == "kalibr" else np.triu(np.ones((3, 3)))
    Tw = np.eye(3) + 0.02 * rng.normal(size=(3, 3)) * lower
    Ta = np.eye(3) + 0.02 * rng.normal(size=(3, 3)) * lower
    Tg = 0.003 * rng.normal(size=(3, 3))
    R_IMUtoGYRO = exp_so3(np.array([0.01, -0.02, 0.015]))
    R_IMUtoACC = exp_so3(np.array([-0.01, 0.005, 0.02]))
    path = _config_with_imu(tmp_path, model, {"Tw": Tw, "Ta": Ta, "Tg": Tg, "R_IMUtoGYRO": R_IMUtoGYRO,
                                              "R_IMUtoACC": R_IMUtoACC})
    intr = _load(path).imu_intrinsics
    assert intr.model == model and not intr.is_ideal()
    # D = T^-1 (triangular, cond ~1: a few ulps), stored column-wise over the model's triangle
    Dw, Da = np.linalg.inv(Tw), np.linalg.inv(Ta)
    order = ([(0, 0), (1, 0), (2, 0), (1, 1), (2, 1), (2, 2)] if model == "kalibr"
             else [(0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2)])
    np.testing.assert_allclose(intr.dw, [Dw[i, j] for i, j in order], rtol=0, atol=1e-14)
    np.testing.assert_allclose(intr.da, [Da[i, j] for i, j in order], rtol=0, atol=1e-14)
    np.testing.assert_array_equal(intr.tg, Tg.T.ravel())          # column-wise
    # rotation -> quaternion -> rotation, unit-size entries: a few ulps
    np.testing.assert_allclose(quat_2_rot(intr.q_GYROtoIMU), R_IMUtoGYRO.T, rtol=0, atol=1e-14)
    np.testing.assert_allclose(quat_2_rot(intr.q_ACCtoIMU), R_IMUtoACC.T, rtol=0, atol=1e-14)


def test_calibrated_is_the_kalibr_model(tmp_path):
    path = _config_with_imu(tmp_path, "calibrated", {})
    assert _load(path).imu_intrinsics.model == "kalibr"


@pytest.mark.parametrize("model, g_sens", [("kalibr", True), ("rpng", True), ("rpng", False)])
def test_state_layout_and_priors(model, g_sens):
    opt = StateOptions(do_calib_imu_intrinsics=True, do_calib_imu_g_sensitivity=g_sens,
                       do_calib_camera_timeoffset=True)
    from openvins_py.utils.sensor_calib import ImuIntrinsics
    st = State(opt, imu_intrinsics=ImuIntrinsics.identity(model))
    names = [st.variable_name(v) for v in st.variables]
    rot = "calib_imu_GYROtoIMU" if model == "kalibr" else "calib_imu_ACCtoIMU"
    expect = ["IMU", "calib_imu_dw", "calib_imu_da"] + (["calib_imu_tg"] if g_sens else []) + [rot,
                                                                                               "calib_dt_CAMtoIMU"]
    assert names == expect
    assert st.calib_imu_dw.id == 15 and st.calib_imu_da.id == 21
    d = np.sqrt(np.diag(st.Cov))
    np.testing.assert_array_equal(d[15:21], 0.005)    # OpenVINS's priors
    np.testing.assert_array_equal(d[21:27], 0.008)
    if g_sens:
        np.testing.assert_array_equal(d[27:36], 0.005)
    var = getattr(st, rot)
    np.testing.assert_array_equal(d[var.id:var.id + 3], 0.005)
    assert st.use_imu_intrinsics
    # off and ideal: nothing added, the plain propagation
    plain = State(StateOptions())
    assert [plain.variable_name(v) for v in plain.variables] == ["IMU"] and not plain.use_imu_intrinsics


def test_keys_that_cannot_be_honoured_are_refused(tmp_path):
    path = _shared("rpng_sim")
    with pytest.raises(ConfigError, match=r"'calib_imu_g_sensitivity'.*needs calib_imu_intrinsics") as e:
        _load(path, {"calib_imu_intrinsics": False, "calib_imu_g_sensitivity": True})
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match=r"'try_zupt'.*not supported with calib_imu_intrinsics"):
        _load(path, {"try_zupt": True})
    skew = np.eye(3)
    skew[0, 2] = 0.01   # upper entry: not the kalibr model's lower triangle
    bad = _config_with_imu(tmp_path, "kalibr", {"Tw": skew})
    with pytest.raises(ConfigError, match=r"kalibr_imu_chain.yaml, line \d+: key 'imu0: Tw'.*not lower "
                                          r"triangular") as e:
        _load(bad)
    assert "\n" not in str(e.value)
    sing = _config_with_imu(tmp_path / "b", "rpng", {"Ta": np.diag([1.0, 1.0, 0.0])})
    with pytest.raises(ConfigError, match=r"key 'imu0: Ta'.*singular"):
        _load(sing)
    fixed = _config_with_imu(tmp_path / "c", "kalibr", {"Tg": 0.001 * np.ones((3, 3))})
    with pytest.raises(ConfigError, match=r"'try_zupt'.*not ideal"):   # fixed non-ideal intrinsics too
        _load(fixed, {"try_zupt": True, "calib_imu_intrinsics": False, "calib_imu_g_sensitivity": False})


def test_save_config_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    Tw = np.eye(3) + 0.02 * np.triu(rng.normal(size=(3, 3)))
    path = _config_with_imu(tmp_path, "rpng", {"Tw": Tw, "Tg": 0.002 * rng.normal(size=(3, 3)),
                                               "R_IMUtoACC": exp_so3(np.array([0.02, 0.0, -0.01]))})
    opts = _load(path)
    saved = save_config(opts, tmp_path / "saved")
    again = _load(saved)
    # Tw written as D_w^-1 and inverted again: a few ulps (atol of diff_options 1e-12)
    assert diff_options(opts, again) == []
