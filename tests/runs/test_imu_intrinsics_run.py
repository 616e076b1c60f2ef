"""IMU intrinsics end to end (issue 17 item 1): a short simulated run through true non-ideal
intrinsics, with a perturbed start, shrinks the intrinsic errors; the full-state files carry
OpenVINS's columns (``imu_model dw da tg q_GYROtoIMU q_ACCtoIMU``; 3 sigmas per rotation in the
std file) and the eval loaders read them back."""
import warnings
from pathlib import Path

import numpy as np
import pytest

from openvins_py.cli.common import parse_overrides
from openvins_py.cli.run_simulation import build_simulation, run_estimator_on_simulation
from openvins_py.eval.loaders import load_state, load_state_std
from openvins_py.runs.writers import full_state_header, full_std_header
from openvins_py.utils.quat_ops import exp_so3, log_so3, quat_2_rot
from openvins_py.utils.sensor_calib import ImuIntrinsics

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
CONFIG = DATA / "openvins_configs" / "rpng_sim" / "estimator_config.yaml"
TRAJ = DATA / "trajectories" / "udel_gore.txt"
# sim_do_perturbation perturbs the camera calibration too: it is estimated as well
CASE = ["max_cameras=1", "use_stereo=false", "max_slam=0", "max_msckf_in_update=40",
        "calib_cam_extrinsics=true", "calib_cam_intrinsics=true", "calib_cam_timeoffset=true",
        "calib_imu_intrinsics=true", "calib_imu_g_sensitivity=true", "sim_do_perturbation=true",
        "sim_seed_preturb=2", "num_pts=150"]
needs_data = pytest.mark.skipif(not (CONFIG.is_file() and TRAJ.is_file()),
                                reason=f"workspace data not found in {DATA}")


def _true_intrinsics(model):
    """A clearly non-ideal IMU (1-2 % scale and skew, 3e-3 g-sensitivity, 0.5 deg rotations)."""
    rng = np.random.default_rng(11)
    tri = np.tril(np.ones((3, 3))) if model == "kalibr" else np.triu(np.ones((3, 3)))
    Dw = np.eye(3) + 0.015 * rng.normal(size=(3, 3)) * tri
    Da = np.eye(3) + 0.015 * rng.normal(size=(3, 3)) * tri
    return ImuIntrinsics.from_matrices(model, Dw, Da, 0.003 * rng.normal(size=(3, 3)),
                                       exp_so3(0.008 * rng.normal(size=3)), exp_so3(0.008 * rng.normal(size=3)))


def _config_with_truth(tmp_path, true):
    """A copy of the rpng_sim config whose Kalibr IMU file holds ``true`` as OpenVINS spells it
    (``Tw = D_w^-1``, ``R_IMUtoGYRO = R_GYROtoIMU^T``, ...)."""
    from openvins_py.core.config import write_yaml
    from openvins_py.core.config.kalibr import imu_to_yaml_dict
    from openvins_py.utils.sensor_calib import ImuNoises
    dst = tmp_path / "config"
    dst.mkdir()
    for name in ("estimator_config.yaml", "kalibr_imucam_chain.yaml"):
        (dst / name).write_text((CONFIG.parent / name).read_text())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from openvins_py.core.config import load_config
        noises = load_config(CONFIG).imu_noises
    write_yaml(dst / "kalibr_imu_chain.yaml", imu_to_yaml_dict(noises, true), "test")
    return dst / "estimator_config.yaml"


@needs_data
@pytest.mark.parametrize("model", ("kalibr", "rpng"))
def test_short_run_shrinks_the_intrinsic_errors_and_writes_the_columns(tmp_path, model):
    true = _true_intrinsics(model)
    config = _config_with_truth(tmp_path, true)
    out = tmp_path / "run"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est, sim = build_simulation(str(config), str(TRAJ), 3, 25.0, parse_overrides(CASE))
        s = run_estimator_on_simulation(est, sim, str(out))
    assert not s.error and s.frames > 100
    # the simulator measured through the true intrinsics and started the filter off them
    assert not sim.true_imu_intrinsics.is_ideal()
    assert np.abs(sim.perturbed_imu_intrinsics.dw - true.dw).max() > 1e-3

    E, G = load_state(out / "state_estimate.txt"), load_state(out / "state_groundtruth.txt")
    S = load_state_std(out / "state_std.txt")
    assert E.has_imu_intrinsics and G.has_imu_intrinsics and S.has_imu_intrinsics
    code = 0 if model == "kalibr" else 1
    assert set(E.imu_model) == {code} and set(S.imu_model) == {code}
    # round trip: the ground-truth columns are the simulator's truth (written with 9 digits)
    assert sim.true_imu_intrinsics.model == model
    np.testing.assert_allclose(G.dw[0], true.dw, atol=1e-9)
    np.testing.assert_allclose(G.tg[0], true.tg, atol=1e-9)
    np.testing.assert_allclose(G.q_GYROtoIMU[0], true.q_GYROtoIMU, atol=1e-9)
    np.testing.assert_allclose(E.dw[0], sim.perturbed_imu_intrinsics.dw, atol=1e-8)
    # headers: one name per column
    ncol_e = len((out / "state_estimate.txt").read_text().splitlines()[1].split())
    ncol_s = len((out / "state_std.txt").read_text().splitlines()[1].split())
    assert len(full_state_header(1).split()) - 1 == ncol_e
    assert len(full_std_header(1).split()) - 1 == ncol_s
    assert full_state_header(1).split()[-30:-29] == ["imu_model"]
    # std columns: positive where estimated, zero for the rotation the model does not estimate
    fixed, estimated = ("q_ACCtoIMU", "q_GYROtoIMU") if model == "kalibr" else ("q_GYROtoIMU", "q_ACCtoIMU")
    assert np.all(getattr(S, fixed) == 0) and np.all(getattr(S, estimated) > 0)
    assert np.all(S.dw > 0) and np.all(S.tg > 0)

    def errors(k):
        rot = log_so3(quat_2_rot(getattr(G, estimated)[k]) @ quat_2_rot(getattr(E, estimated)[k]).T)
        return {"dw": E.dw[k] - G.dw[k], "da": E.da[k] - G.da[k], "tg": E.tg[k] - G.tg[k], "rot": rot}
    e0, e1 = errors(0), errors(-1)
    # 25 s of udel_gore: the gyro intrinsics and the g-sensitivity are well excited and their
    # errors (0.004 per entry at the start) shrink; D_a converges more slowly (OpenVINS's final
    # D_a error is 3x its D_w one on the whole run): it must not grow
    for k, factor in (("dw", 0.6), ("tg", 0.6), ("da", 1.0)):
        assert np.linalg.norm(e1[k]) < factor * np.linalg.norm(e0[k]), (k, e0[k], e1[k])
    # and ends inside 4 sigma (a rough bound: a 25 s run is short of converged)
    sig = {"dw": S.dw[-1], "da": S.da[-1], "tg": S.tg[-1], "rot": getattr(S, estimated)[-1]}
    for k in sig:
        assert np.all(np.abs(e1[k]) < 4 * sig[k]), (k, e1[k], sig[k])
    assert s.ate_pos < 0.2
