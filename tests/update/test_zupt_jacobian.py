"""ZUPT synthetic measurement: residual vs NumPy formula, Jacobian vs finite differences."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from openvins_py.update import kernels as kn

GRAVITY = np.array([0.0, 0.0, 9.81])
SIGMA_W, SIGMA_A = 1.7e-4, 2.0e-3
MODES = [(False, False), (True, False), (True, True)]  # (with_velocity, replace_accel)


def _left_perturb(R, dtheta):
    return Rotation.from_rotvec(-np.asarray(dtheta)).as_matrix() @ R


def _window(seed=5, n=12):
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(0, 0.4, 3)).as_matrix()
    b_g = rng.normal(0, 0.01, 3)
    b_a = rng.normal(0, 0.05, 3)
    v = rng.normal(0, 0.05, 3)
    t = np.cumsum(rng.uniform(0.004, 0.006, n))
    # near-static readings (a_m = R g + b_a + noise) with some motion left in them
    w_m = b_g + rng.normal(0, 0.02, (n, 3))
    a_m = (R @ GRAVITY + b_a) + rng.normal(0, 0.1, (n, 3))
    return dict(R=R, b_g=b_g, b_a=b_a, v=v, t=t, w_m=w_m, a_m=a_m)


def _call(w, mode, R=None, b_g=None, b_a=None, v=None, R_lin=None):
    R = w["R"] if R is None else R
    return kn.zupt_jacobian_kernel(R, R if R_lin is None else R_lin,
                                   w["v"] if v is None else v,
                                   w["b_g"] if b_g is None else b_g,
                                   w["b_a"] if b_a is None else b_a, GRAVITY, w["t"],
                                   w["w_m"], w["a_m"], SIGMA_W, SIGMA_A, mode[0], mode[1])


def _reference_residual(w, mode):
    rows = []
    R = w["R"]
    for i in range(len(w["t"]) - 1):
        dt = w["t"][i + 1] - w["t"][i]
        wh = w["w_m"][i] - w["b_g"]
        ah = w["a_m"][i] - w["b_a"]
        rows.append(-np.sqrt(dt) / SIGMA_W * wh)
        if not (mode[0] and mode[1]):
            rows.append(-np.sqrt(dt) / SIGMA_A * (ah - R @ GRAVITY))
        if mode[0]:
            rows.append(-(w["v"] - GRAVITY * dt + R.T @ ah * dt) / (np.sqrt(dt) * SIGMA_A))
    return np.concatenate(rows)


@pytest.mark.parametrize("mode", MODES)
def test_residual_matches_formula(mode):
    w = _window()
    res, H = _call(w, mode)
    n_int = len(w["t"]) - 1
    rows_per = {(False, False): 6, (True, False): 9, (True, True): 6}[mode]
    assert res.shape == (rows_per * n_int,)
    assert H.shape == (rows_per * n_int, 12 if mode[0] else 9)
    np.testing.assert_allclose(res, _reference_residual(w, mode), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("mode", MODES)
def test_jacobian_matches_finite_differences(mode):
    w = _window()
    _, H = _call(w, mode)
    eps = 1e-6

    def h(**kw):  # measurement function = -residual
        return -_call(w, mode, **kw)[0]

    def fd(fun):
        return np.array([(fun(e) - fun(-e)) / (2 * eps) for e in np.eye(3) * eps]).T

    blocks = [fd(lambda e: h(R=_left_perturb(w["R"], e))),
              fd(lambda e: h(b_g=w["b_g"] + e)),
              fd(lambda e: h(b_a=w["b_a"] + e))]
    if mode[0]:
        blocks.append(fd(lambda e: h(v=w["v"] + e)))
    H_fd = np.hstack(blocks)
    for j in range(0, H.shape[1], 3):
        blk, ref = H[:, j:j + 3], H_fd[:, j:j + 3]
        scale = max(1.0, np.abs(ref).max())
        assert np.abs(blk - ref).max() < 1e-7 * scale, (j, np.abs(blk - ref).max(), scale)
        assert np.abs(blk).max() > 1e-3  # each block is non-trivial


def test_static_window_has_zero_residual():
    w = _window()
    w["w_m"] = np.tile(w["b_g"], (len(w["t"]), 1))
    w["a_m"] = np.tile(w["R"] @ GRAVITY + w["b_a"], (len(w["t"]), 1))
    res, _ = _call(w, (False, False))
    assert np.abs(res).max() < 1e-9


def test_fej_rotation_used_for_jacobian_only():
    w = _window()
    R_lin = _left_perturb(w["R"], [0.02, -0.01, 0.03])
    res0, H0 = _call(w, (True, False))
    res1, H1 = _call(w, (True, False), R_lin=R_lin)
    np.testing.assert_array_equal(res0, res1)
    assert np.abs(H1[:, :3] - H0[:, :3]).max() > 1e-3
    np.testing.assert_array_equal(H1[:, 3:6], H0[:, 3:6])


def test_bad_window_raises():
    w = _window(n=2)
    w["t"] = w["t"][:1]
    with pytest.raises(ValueError):
        _call(w, (False, False))
