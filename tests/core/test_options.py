"""Tests of the OpenVINS config loader (estimator_config.yaml + Kalibr files)."""
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from openvins_py.core.config import (
    ConfigError, ConfigWarning, VioManagerOptions, calibration_to_yaml_dict, diff_options, load_config,
    options_to_dict, resolve_path, save_config, sync_shared_options,
)
from openvins_py.state.options import FEATURE_REPRESENTATIONS
from openvins_py.utils.quat_ops import quat_2_rot

REPO = Path(__file__).resolve().parents[2]
SHARED_CONFIGS = REPO.parent / "shared" / "data" / "openvins_configs"
OWN_CONFIGS = REPO / "configs"
OWN_NAMES = ("sim_default", "sim_stereo", "euroc_mav", "tum_vi")


def shared(name):
    path = SHARED_CONFIGS / name / "estimator_config.yaml"
    if not path.is_file():
        pytest.skip(f"shared OpenVINS config absent: {path}")
    return path


def load_quiet(path, overrides=None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConfigWarning)
        return load_config(path, overrides)


def jpl_quat_reference(R):
    """JPL quaternion of R via SciPy: the Hamilton quaternion of R^T (sign fixed to qw >= 0)."""
    q = Rotation.from_matrix(R.T).as_quat()
    return q if q[3] >= 0 else -q


def read_kalibr_matrix(path, cam, key):
    import yaml
    text = Path(path).read_text().split("\n", 1)[1]  # drop the %YAML:1.0 line
    return np.array(yaml.safe_load(text)[cam][key], float)


@pytest.fixture
def cfg(tmp_path):
    """Copy of configs/sim_default in tmp_path; returns a function to edit it and get its path."""
    folder = tmp_path / "cfg"
    shutil.copytree(OWN_CONFIGS / "sim_default", folder)
    main = folder / "estimator_config.yaml"

    def make(append="", replace=(), imucam_replace=(), imu_replace=()):
        for name, pairs in (("estimator_config.yaml", replace), ("kalibr_imucam_chain.yaml", imucam_replace),
                            ("kalibr_imu_chain.yaml", imu_replace)):
            p = folder / name
            text = p.read_text()
            for old, new in pairs:
                assert old in text, f"{old!r} not in {name}"
                text = text.replace(old, new, 1)
            p.write_text(text)
        if append:
            main.write_text(main.read_text() + "\n" + append + "\n")
        return main

    return make


def line_of(path, needle):
    for i, line in enumerate(Path(path).read_text().split("\n"), start=1):
        if line.startswith(needle):
            return i
    raise AssertionError(needle)


# ------------------------------------------------------------------------------------------------
# The shared (real OpenVINS) configs
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["euroc_mav", "rpng_sim", "tum_vi"])
def test_shared_configs_load(name):
    opts = load_quiet(shared(name))
    assert isinstance(opts, VioManagerOptions)
    assert opts.max_cameras == 2 and len(opts.cameras) == 2 and opts.state.num_cameras == 2
    for i, cam in enumerate(opts.cameras):
        assert cam.cam_id == i
        np.testing.assert_allclose(np.linalg.norm(cam.q_ItoC), 1.0, atol=1e-12)
    assert opts.state.max_clone_size == 11 and opts.state.max_slam_features == 50
    assert opts.state.do_fej is True and opts.state.integration == "rk4"
    assert opts.calib_camimu_dt == 0.0
    assert isinstance(opts.init.init_dyn_min_rec_cond, float)  # "1e-12" (no dot) read as a number


def test_euroc_spot_checks():
    path = shared("euroc_mav")
    opts = load_quiet(path)
    cam0, cam1 = opts.cameras
    assert cam0.intrinsics.tolist() == [458.654, 457.296, 367.215, 248.375]
    assert cam1.intrinsics.tolist() == [457.587, 456.134, 379.999, 255.238]
    np.testing.assert_array_equal(cam0.distortion, [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05])
    assert cam0.model == "radtan" and cam0.resolution == (752, 480) and cam0.rostopic == "/cam0/image_raw"
    assert opts.imu_noises.sigma_w == 1.6968e-04 and opts.imu_noises.sigma_wb == 1.9393e-05
    assert opts.imu_noises.sigma_a == 2.0e-3 and opts.imu_noises.sigma_ab == 3.0e-3
    assert opts.imu_noises.update_rate == 200.0
    assert opts.init.init_dyn_min_rec_cond == 1e-12
    assert opts.state.feat_rep_slam == "ANCHORED_MSCKF_INVERSE_DEPTH"
    assert opts.state.max_msckf_in_update == 40 and opts.dt_slam_delay == 1.0
    assert opts.tracker.num_pts == 200 and opts.tracker.track_frequency == 21.0
    assert opts.zupt.zupt_noise_multiplier == 10.0 and opts.zupt.zupt_max_disparity == 0.5
    np.testing.assert_array_equal(opts.init.init_dyn_bias_g, np.zeros(3))
    # T_imu_cam = T_CtoI: compare with an independent inversion and SciPy's quaternion.
    T_CtoI = read_kalibr_matrix(path.parent / "kalibr_imucam_chain.yaml", "cam0", "T_imu_cam")
    T_ItoC = np.linalg.inv(T_CtoI)
    np.testing.assert_allclose(cam0.p_IinC, T_ItoC[:3, 3], atol=1e-9)
    np.testing.assert_allclose(cam0.q_ItoC, jpl_quat_reference(T_ItoC[:3, :3]), atol=1e-9)
    # shared values copied into the sub-records (as copies)
    assert opts.sim.num_pts == 200 and opts.init.gravity_mag == 9.81 and opts.sim.max_cameras == 2
    assert opts.init.cameras[0] is not cam0 and opts.sim.cameras[1] is not cam1
    assert opts.init.imu_noises is not opts.imu_noises and opts.init.imu_noises == opts.imu_noises


def test_tum_vi_uses_t_cam_imu_directly():
    path = shared("tum_vi")
    opts = load_quiet(path)
    assert opts.gravity_mag == 9.80766 and opts.sim.gravity_mag == 9.80766
    for cam in opts.cameras:
        T_ItoC = read_kalibr_matrix(path.parent / "kalibr_imucam_chain.yaml", f"cam{cam.cam_id}", "T_cam_imu")
        assert cam.model == "equidistant" and cam.resolution == (512, 512)
        np.testing.assert_array_equal(cam.p_IinC, T_ItoC[:3, 3])
        np.testing.assert_allclose(quat_2_rot(cam.q_ItoC), T_ItoC[:3, :3], atol=1e-12)
        np.testing.assert_allclose(cam.q_ItoC, jpl_quat_reference(T_ItoC[:3, :3]), atol=1e-12)
    assert opts.imu_noises.sigma_a == 0.0028 and opts.imu_noises.sigma_wb == 2.2e-05
    assert opts.tracker.use_mask is True
    assert opts.tracker.masks == {0: "mask_tumvi0.png", 1: "mask_tumvi1.png"}
    assert resolve_path(opts, opts.tracker.masks[1]) == str(path.parent / "mask_tumvi1.png")
    assert opts.zupt.zupt_only_at_beginning is True and opts.init.init_imu_thresh == 0.45


def test_rpng_sim_four_cameras_and_sim_keys():
    path = shared("rpng_sim")
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # the IMU intrinsics keys act: no warning
        opts = load_config(path, overrides={"max_cameras": 4})
    assert opts.state.do_calib_imu_intrinsics and opts.state.do_calib_imu_g_sensitivity
    assert len(opts.cameras) == 4 and opts.state.num_cameras == 4 and opts.sim.max_cameras == 4
    assert len(opts.sim.cameras) == 4 and len(opts.init.cameras) == 4
    T_CtoI = read_kalibr_matrix(path.parent / "kalibr_imucam_chain.yaml", "cam1", "T_imu_cam")
    T_ItoC = np.linalg.inv(T_CtoI)
    cam1 = opts.cameras[1]
    np.testing.assert_allclose(cam1.p_IinC, T_ItoC[:3, 3], atol=1e-9)
    np.testing.assert_allclose(quat_2_rot(cam1.q_ItoC), T_ItoC[:3, :3], atol=1e-9)
    # p_CinI recovered from the stored extrinsics equals the file's translation column
    np.testing.assert_allclose(-quat_2_rot(cam1.q_ItoC).T @ cam1.p_IinC, T_CtoI[:3, 3], atol=1e-12)
    assert opts.cameras[3].p_IinC[0] != opts.cameras[1].p_IinC[0]  # cam3 is a different camera
    sim = opts.sim
    assert sim.sim_distance_threshold == 1.1 and sim.sim_freq_cam == 10.0 and sim.sim_freq_imu == 400.0
    assert sim.sim_max_feature_gen_dist == 7.0 and sim.num_pts == 250 and sim.sigma_pix == 1.0
    assert sim.sim_traj_path == "src/open_vins/ov_data/sim/tum_corridor1_512_16_okvis.txt"  # not checked
    assert opts.init.init_dyn_use is True and opts.init.init_dyn_min_rec_cond == 1e-15
    with pytest.raises(ConfigError, match=r"cam4.*missing"):
        load_quiet(path, overrides={"max_cameras": 5})


# ------------------------------------------------------------------------------------------------
# The project's own configs
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", OWN_NAMES)
def test_own_configs_load_without_warnings(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        opts = load_config(OWN_CONFIGS / name / "estimator_config.yaml")
    assert len(opts.cameras) == opts.max_cameras


def test_sim_default_values():
    opts = load_config(OWN_CONFIGS / "sim_default" / "estimator_config.yaml")
    assert opts.max_cameras == 1 and len(opts.cameras) == 1
    cam = opts.cameras[0]
    assert cam.intrinsics.tolist() == [458.654, 457.296, 367.215, 248.375] and cam.model == "radtan"
    assert opts.imu_noises.update_rate == 400.0 and opts.imu_noises.sigma_w == 1.6968e-04
    st = opts.state
    assert (st.max_clone_size, st.max_slam_features, st.max_msckf_in_update) == (11, 0, 40)
    assert st.feat_rep_msckf == st.feat_rep_slam == "GLOBAL_3D" and st.do_fej and st.integration == "rk4"
    assert not (st.do_calib_camera_pose or st.do_calib_camera_intrinsics or st.do_calib_camera_timeoffset)
    sim = opts.sim
    assert (sim.sim_freq_cam, sim.sim_freq_imu) == (10.0, 400.0)
    assert (sim.sim_min_feature_gen_dist, sim.sim_max_feature_gen_dist, sim.sim_distance_threshold) == (5, 7, 1.2)
    assert sim.sim_seed_state_init == sim.sim_seed_preturb == sim.sim_seed_measurements == 0
    assert sim.num_pts == 250 and opts.msckf.sigma_pix == 1.0 and opts.msckf.chi2_multipler == 1.0
    assert resolve_path(opts, sim.sim_traj_path) == str(REPO / "data" / "trajectories" / "handheld_walk.txt")
    stereo = load_config(OWN_CONFIGS / "sim_stereo" / "estimator_config.yaml")
    assert stereo.max_cameras == 2 and stereo.use_stereo and stereo.sim.use_stereo
    assert diff_options(stereo.cameras[0], cam) == []
    assert stereo.cameras[1].intrinsics.tolist() == [457.587, 456.134, 379.999, 255.238]


@pytest.mark.parametrize("name", ["euroc_mav", "tum_vi"])
def test_own_calibration_matches_shared(name):
    theirs = load_quiet(shared(name))
    ours = load_config(OWN_CONFIGS / name / "estimator_config.yaml")
    assert diff_options(ours.cameras, theirs.cameras) == []
    assert diff_options(ours.imu_noises, theirs.imu_noises) == []


# ------------------------------------------------------------------------------------------------
# Round trip
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", OWN_NAMES)
def test_save_load_round_trip(name, tmp_path):
    opts = load_config(OWN_CONFIGS / name / "estimator_config.yaml", overrides={"max_slam": 7, "use_fej": False})
    assert opts.state.max_slam_features == 7 and opts.state.do_fej is False
    # a calibration that is not a round number, and a time offset
    opts.cameras[0].q_ItoC = jpl_quat_reference(Rotation.from_rotvec([0.3, -1.2, 2.0]).as_matrix())
    opts.cameras[0].p_IinC = np.array([0.01, -0.2, 0.03])
    opts.cameras[0].timeshift_cam_imu = opts.calib_camimu_dt = -0.0123
    opts.tracker.masks = {0: "masks/m0.png"}
    sync_shared_options(opts)  # sim/init hold copies of the cameras
    out = save_config(opts, tmp_path / "saved")
    assert out == tmp_path / "saved" / "estimator_config.yaml"
    assert out.read_text().startswith("%YAML:1.0")
    assert "T_imu_cam" in (tmp_path / "saved" / "kalibr_imucam_chain.yaml").read_text()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        back = load_config(out)
    assert diff_options(opts, back) == []
    assert back.calib_camimu_dt == -0.0123 and back.state.max_slam_features == 7
    # input paths were made absolute so that the saved config works from its new folder
    assert back.tracker.masks[0] == resolve_path(opts, "masks/m0.png")
    # without absolute paths the strings are kept exactly
    out2 = save_config(opts, tmp_path / "saved2", absolute_paths=False)
    back2 = load_config(out2)
    assert diff_options(opts, back2, resolve_paths=False) == []


def test_diff_options_detects_changes():
    opts = load_config(OWN_CONFIGS / "sim_stereo" / "estimator_config.yaml")
    other = load_config(OWN_CONFIGS / "sim_stereo" / "estimator_config.yaml")
    assert diff_options(opts, other) == []
    other.cameras[1].p_IinC = other.cameras[1].p_IinC + 1e-9
    other.state.integration = "discrete"
    diffs = diff_options(opts, other)
    assert len(diffs) == 2 and any("cameras.1.p_IinC" in d for d in diffs)


def test_calibration_to_yaml_dict():
    opts = load_config(OWN_CONFIGS / "sim_stereo" / "estimator_config.yaml")
    d = calibration_to_yaml_dict(opts.cameras, calib_camimu_dt=0.005)
    assert list(d) == ["cam0", "cam1"]
    assert d["cam0"]["timeshift_cam_imu"] == d["cam1"]["timeshift_cam_imu"] == 0.005
    T_CtoI = np.array(d["cam1"]["T_imu_cam"])
    expected = read_kalibr_matrix(OWN_CONFIGS / "sim_stereo" / "kalibr_imucam_chain.yaml", "cam1", "T_imu_cam")
    np.testing.assert_allclose(T_CtoI, expected, atol=1e-9)
    assert d["cam0"]["intrinsics"] == [458.654, 457.296, 367.215, 248.375]
    assert calibration_to_yaml_dict(opts.cameras)["cam1"]["timeshift_cam_imu"] == 0.0
    flat = options_to_dict(opts)
    assert flat["max_clones"] == 11 and flat["relative_config_imu"] == "kalibr_imu_chain.yaml"


# ------------------------------------------------------------------------------------------------
# Parsing details
# ------------------------------------------------------------------------------------------------
def test_header_variants(cfg):
    path = cfg()
    text = path.read_text()
    assert text.startswith("%YAML:1.0")
    path.write_text(text.replace("%YAML:1.0", "%YAML:1.0\n---", 1))
    assert load_config(path).state.max_clone_size == 11
    path.write_text(text.split("\n", 1)[1])  # no header at all
    assert load_config(path).state.max_clone_size == 11


def test_overrides_applied_and_checked(cfg):
    path = cfg()
    opts = load_config(path, overrides={"max_slam": 0, "use_fej": False, "num_pts": 99, "feat_rep_slam":
                                        "ANCHORED_3D", "init_dyn_bias_a": np.array([0.1, 0.2, 0.3])})
    assert opts.state.do_fej is False and opts.tracker.num_pts == 99 and opts.sim.num_pts == 99
    assert opts.state.feat_rep_slam == "ANCHORED_3D"
    np.testing.assert_array_equal(opts.init.init_dyn_bias_a, [0.1, 0.2, 0.3])
    with pytest.raises(ConfigError, match=r"overrides.*max_clones.*integer"):
        load_config(path, overrides={"max_clones": "x"})
    with pytest.warns(ConfigWarning, match=r"overrides.*'max_slams'.*did you mean 'max_slam'"):
        load_config(path, overrides={"max_slams": 3})


def test_numbers_ints_and_bools(cfg):
    path = cfg(replace=[("gravity_mag: 9.81", "gravity_mag: 9")])
    opts = load_config(path)
    assert opts.gravity_mag == 9.0 and isinstance(opts.gravity_mag, float)
    for bad, key, expect in [("max_clones: 11.5", "max_clones", "integer"),
                             ("max_clones: 11.0", "max_clones", "integer"),
                             ("use_fej: 1", "use_fej", "boolean"),
                             ('use_fej: "true"', "use_fej", "boolean"),
                             ('gravity_mag: "9.81"', "gravity_mag", "number"),
                             ("init_dyn_bias_g: [0.0, 0.0]", "init_dyn_bias_g", "3 numbers")]:
        original = {"max_clones": "max_clones: 11", "use_fej": "use_fej: true",
                    "gravity_mag": "gravity_mag: 9", "init_dyn_bias_g": "init_dyn_bias_g: [0.0, 0.0, 0.0]"}[key]
        path = cfg(replace=[(original, bad)])
        line = line_of(path, bad)
        with pytest.raises(ConfigError) as err:
            load_config(path)
        msg = str(err.value)
        assert str(path) in msg and f"'{key}'" in msg and f"line {line}" in msg and expect in msg, msg
        cfg(replace=[(bad, original)])


def test_mistyped_value_names_key_and_line(cfg):
    path = cfg(replace=[("max_clones: 11", 'max_clones: "eleven"')])
    line = line_of(path, "max_clones:")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert "max_clones" in msg and f"line {line}" in msg and "eleven" in msg and "estimator_config.yaml" in msg


@pytest.mark.parametrize("bad,fragment", [
    ("max_clones: 1", ">= 2"), ("num_pts: 0", "> 0"), ("sim_freq_cam: -10.0", "> 0"),
    ("up_msckf_sigma_px: 0.0", "> 0"), ("init_dyn_num_pose: 2", ">= 3"), ("knn_ratio: 1.5", "(0, 1]"),
])
def test_range_checks(cfg, bad, fragment):
    key = bad.split(":")[0]
    path = cfg(append=f"# override\n{bad}")
    # the appended key duplicates an existing one: remove the original first
    text = path.read_text().split("\n")
    first = next(i for i, l in enumerate(text) if l.startswith(key + ":"))
    del text[first]
    path.write_text("\n".join(text))
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert f"'{key}'" in msg and fragment in msg and f"line {line_of(path, bad)}" in msg, msg


def test_noise_range_and_cross_checks(cfg):
    path = cfg(imu_replace=[("gyroscope_noise_density: 1.6968e-04", "gyroscope_noise_density: -1.0e-4")])
    with pytest.raises(ConfigError, match=r"kalibr_imu_chain.yaml, line \d+: key 'imu0: gyroscope_noise_density'"):
        load_config(path)
    cfg(imu_replace=[("gyroscope_noise_density: -1.0e-4", "gyroscope_noise_density: 1.6968e-04")])
    path = cfg(replace=[("sim_max_feature_gen_dist: 7.0", "sim_max_feature_gen_dist: 4.0")])
    with pytest.raises(ConfigError, match="sim_max_feature_gen_dist.*sim_min_feature_gen_dist"):
        load_config(path)


@pytest.mark.parametrize("key,bad,valid", [
    ("integration", "euler", ("discrete", "rk4", "analytical")),
    ("histogram_method", "EQUALIZE", ("NONE", "HISTOGRAM", "CLAHE")),
    ("verbosity", "LOUD", ("ALL", "DEBUG", "INFO", "WARNING", "ERROR", "SILENT")),
    ("feat_rep_msckf", "GLOBAL_4D", FEATURE_REPRESENTATIONS),
])
def test_enumerations_list_valid_names(cfg, key, bad, valid):
    path = cfg()
    text = path.read_text().split("\n")
    i = next(i for i, l in enumerate(text) if l.startswith(key + ":"))
    text[i] = f'{key}: "{bad}"'
    path.write_text("\n".join(text))
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert bad in msg and f"'{key}'" in msg and f"line {i + 1}" in msg
    assert all(v in msg for v in valid), msg


def test_malformed_yaml(cfg):
    path = cfg(append="broken: [1, 2\nnext_key: 3")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert "estimator_config.yaml" in msg and "line" in msg and "malformed" in msg
    # the reported line is at or just after the broken flow sequence
    n = line_of(path, "broken:")
    reported = int(msg.split("line ")[1].split(":")[0])
    assert n <= reported <= n + 2


def test_malformed_kalibr_yaml(cfg):
    path = cfg(imucam_replace=[("  camera_model: pinhole", "  camera_model: : pinhole")])
    with pytest.raises(ConfigError, match=r"kalibr_imucam_chain.yaml, line \d+: malformed YAML"):
        load_config(path)


def test_unknown_key_warns_with_closest_match(cfg):
    path = cfg(append="max_clone: 11")
    with pytest.warns(ConfigWarning) as record:
        opts = load_config(path)
    msgs = [str(w.message) for w in record]
    assert any("max_clone'" in m and "max_clones" in m and "estimator_config.yaml" in m
               and f"line {line_of(path, 'max_clone:')}" in m for m in msgs), msgs
    assert opts.state.max_clone_size == 11


def test_unknown_camera_key_warns(cfg):
    path = cfg(imucam_replace=[("  rostopic: /cam0/image_raw", "  rostopic: /cam0/image_raw\n  intrinsic: [1, 2]")])
    with pytest.warns(ConfigWarning, match="intrinsics"):
        load_config(path)


def test_duplicate_key(cfg):
    path = cfg(append="max_clones: 12")
    with pytest.raises(ConfigError, match=r"max_clones' given twice"):
        load_config(path)


def test_missing_files(cfg, tmp_path):
    missing = tmp_path / "nowhere" / "estimator_config.yaml"
    with pytest.raises(ConfigError, match=str(missing)):
        load_config(missing)
    path = cfg(replace=[('relative_config_imucam: "kalibr_imucam_chain.yaml"',
                         'relative_config_imucam: "calib/cams.yaml"')])
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert str(path.parent / "calib" / "cams.yaml") in msg and "relative_config_imucam" in msg
    assert f"line {line_of(path, 'relative_config_imucam')}" in msg


def test_too_few_cameras(cfg):
    path = cfg(replace=[("max_cameras: 1", "max_cameras: 2")])
    with pytest.raises(ConfigError, match=r"max_cameras is 2 .*'cam1' is missing"):
        load_config(path)


def test_distortion_and_camera_models(cfg):
    path = cfg(imucam_replace=[("distortion_model: radtan", "distortion_model: fov")])
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert "kalibr_imucam_chain.yaml" in msg and "distortion_model" in msg and "fov" in msg
    assert "radtan" in msg and "equidistant" in msg and "line" in msg
    cfg(imucam_replace=[("distortion_model: fov", "distortion_model: fisheye")])
    assert load_config(path).cameras[0].model == "equidistant"
    cfg(imucam_replace=[("camera_model: pinhole", "camera_model: omni")])
    with pytest.raises(ConfigError, match=r"camera_model.*'omni' is not supported; allowed: pinhole"):
        load_config(path)


def test_non_orthonormal_rotation(cfg):
    path = cfg(imucam_replace=[("[0.0148655429818, -0.999880929698,", "[0.0248655429818, -0.999880929698,")])
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert "kalibr_imucam_chain.yaml" in msg and "T_imu_cam" in msg and "orthonormal" in msg


def test_camera_field_checks(cfg):
    path = cfg(imucam_replace=[("resolution: [752, 480]", "resolution: [752.5, 480]")])
    with pytest.raises(ConfigError, match=r"resolution.*2 integers"):
        load_config(path)
    cfg(imucam_replace=[("resolution: [752.5, 480]", "resolution: [752, 480]"),
                        ("  intrinsics: [458.654, 457.296, 367.215, 248.375]", "  intrinsics: [458.654, 457.296]")])
    with pytest.raises(ConfigError, match=r"intrinsics.*4 numbers"):
        load_config(path)
    cfg(imucam_replace=[("  intrinsics: [458.654, 457.296]", "  intrinsics: [458.654, 457.296, 367.215, 248.375]"),
                        ("  T_imu_cam:", "  T_other:")])
    with pytest.raises(ConfigError, match=r"'cam0' lacks the extrinsics"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConfigWarning)
            load_config(path)


def test_missing_imu_noise_key(cfg):
    path = cfg(imu_replace=[("  gyroscope_random_walk:", "  gyroscope_random_walks:")])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConfigWarning)
        with pytest.raises(ConfigError, match=r"'imu0' lacks the required key 'gyroscope_random_walk'"):
            load_config(path)


def test_use_mask_requires_mask_paths(cfg):
    path = cfg(replace=[("use_mask: false", "use_mask: true")])
    with pytest.raises(ConfigError, match=r"use_mask.*'mask0'"):
        load_config(path)
    cfg(append='mask0: "masks/cam0.png"')
    opts = load_config(path)
    assert opts.tracker.masks == {0: "masks/cam0.png"}
    assert resolve_path(opts, opts.tracker.masks[0]) == str(path.parent / "masks" / "cam0.png")
    assert resolve_path(opts, "/abs/file.txt") == "/abs/file.txt"


def test_opencv_matrix_and_kalibr_timeshift(cfg):
    path = cfg(imucam_replace=[("timeshift_cam_imu: 0.0", "timeshift_cam_imu: 1e-3")])
    opts = load_config(path)
    assert opts.calib_camimu_dt == 1e-3 and opts.cameras[0].timeshift_cam_imu == 1e-3
    path = cfg(imu_replace=[("  T_i_b:  # IMU to body frame (identity: the IMU is the body)\n"
                             "    - [1.0, 0.0, 0.0, 0.0]\n    - [0.0, 1.0, 0.0, 0.0]\n"
                             "    - [0.0, 0.0, 1.0, 0.0]\n    - [0.0, 0.0, 0.0, 1.0]",
                             "  T_i_b: !!opencv-matrix\n    rows: 4\n    cols: 4\n    dt: d\n"
                             "    data: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]")])
    assert load_config(path).imu_noises.update_rate == 400.0
