"""Shared synthetic feature scenario for the update tests (not a test module)."""
import numpy as np
from scipy.spatial.transform import Rotation

from openvins_py.update import jacobians as jc
from openvins_py.update import representations as rp


def _rot(rotvec):
    return Rotation.from_rotvec(rotvec).as_matrix()


def _left_perturb(R, dtheta):
    return _rot(-np.asarray(dtheta)) @ R


def make_scenario(models=(0, 1), rep=0, seed=3, K=4, C=2, M=10):
    """K clones near the origin looking along +z at a point ~5 m ahead, C cameras."""
    rng = np.random.default_rng(seed)
    R_GtoI = np.stack([_rot(rng.normal(0, 0.15, 3)) for _ in range(K)])
    p_IinG = rng.normal(0, 0.4, (K, 3))
    R_ItoC = np.stack([_rot(rng.normal(0, 0.1, 3)) for _ in range(C)])
    p_IinC = rng.normal(0, 0.08, (C, 3))
    calib_by_model = {0: [455.0, 457.0, 367.0, 248.0, -0.28, 0.07, 2e-4, 1.8e-5],
                      1: [190.0, 191.0, 254.0, 256.0, 0.0034, 0.0007, -0.0020, 0.0003]}
    calib8 = np.array([calib_by_model[m] for m in models[:C]], float)
    calib8[:, :4] += rng.normal(0, 2, (C, 4))
    model_codes = np.array(models[:C], dtype=np.int64)
    p_FinG = np.array([0.5, -0.4, 5.0])
    obs_clone = np.concatenate([np.arange(K), rng.integers(0, K, M - K)])
    obs_cam = np.concatenate([np.arange(C), rng.integers(0, C, M - C)])
    rng.shuffle(obs_cam)
    anchor_clone, anchor_cam = 1, C - 1
    bearing = rp.bearing_from_global(p_FinG, R_GtoI[anchor_clone], p_IinG[anchor_clone],
                                     R_ItoC[anchor_cam], p_IinC[anchor_cam])
    lam = rp.lambda_from_global(rep, p_FinG, R_GtoI[anchor_clone], p_IinG[anchor_clone],
                                R_ItoC[anchor_cam], p_IinC[anchor_cam], bearing)
    w_I = rng.normal(0, 0.5, (K, 3))
    v_IinG = rng.normal(0, 1.0, (K, 3))
    s = dict(rep=rep, lam=lam, R_GtoI=R_GtoI, p_IinG=p_IinG, obs_clone=obs_clone,
             obs_cam=obs_cam, uv=np.zeros((M, 2)), R_ItoC=R_ItoC, p_IinC=p_IinC,
             calib8=calib8, model_codes=model_codes, anchor_clone=anchor_clone,
             anchor_cam=anchor_cam, bearing=bearing, w_I=w_I, v_IinG=v_IinG)
    # measurements: prediction + 1 px noise
    pred = -run(s).r.reshape(M, 2)
    s["uv"] = pred + rng.normal(0, 1.0, (M, 2))
    s["p_FinG"] = p_FinG
    return s


def run(s, ext=True, intr=True, td=True, **over):
    a = dict(s)
    a.pop("p_FinG", None)
    a.update(over)
    return jc.get_feature_jacobian_full(
        a["rep"], a["lam"], a["R_GtoI"], a["p_IinG"], a["obs_clone"], a["obs_cam"], a["uv"],
        a["R_ItoC"], a["p_IinC"], a["calib8"], a["model_codes"], calib_extrinsics=ext,
        calib_intrinsics=intr, calib_timeoffset=td, anchor_clone=a["anchor_clone"],
        anchor_cam=a["anchor_cam"], bearing=a["bearing"], w_I=a["w_I"], v_IinG=a["v_IinG"],
        R_GtoI_lin=a.get("R_GtoI_lin"), p_IinG_lin=a.get("p_IinG_lin"))
