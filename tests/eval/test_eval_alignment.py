"""Alignment modes: exact recovery of known transforms, evo's Umeyama, posyaw keeps roll."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from openvins_py.eval import alignment as A
from openvins_py.eval import metrics as M
from openvins_py.eval import synthetic as S


def _rand_transform(seed, kind):
    rng = np.random.default_rng(seed)
    if kind == "yaw":
        R = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix()
    else:
        R = S.random_rotation(rng)
    t = rng.normal(0, 5, 3)
    s = rng.uniform(0.3, 3.0) if kind == "sim3" else 1.0
    return R, t, s


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("kind,modes", [("se3", ["se3", "se3single", "sim3"]),
                                        ("sim3", ["sim3"]),
                                        ("yaw", ["posyaw", "posyawsingle", "se3", "se3single",
                                                 "sim3"])])
def test_known_transform_recovered(seed, kind, modes):
    gt = S.synthetic_trajectory(n=300, seed=seed)
    R, t, s = _rand_transform(seed + 10, kind)
    # est = T^-1 gt, so the alignment est -> gt must be (R, t, s)
    Rinv, sinv = R.T, 1.0 / s
    est = S.transform_trajectory(gt, Rinv, -sinv * Rinv @ t, sinv)
    for mode in modes:
        est_a, a = A.align_trajectory(est, gt, mode)
        np.testing.assert_allclose(a.R, R, atol=1e-9, err_msg=mode)
        np.testing.assert_allclose(a.t, t, atol=1e-9 * max(1, np.abs(t).max()), err_msg=mode)
        assert abs(a.s - s) < 1e-9, mode
        ate = M.ate(est_a, gt)
        assert ate["rmse_pos"] < 1e-9 and ate["rmse_ori"] < 1e-6, (mode, ate)


def test_wrong_mode_leaves_error():
    gt = S.synthetic_trajectory(n=300, seed=4)
    R, t, s = _rand_transform(5, "sim3")
    est = S.transform_trajectory(gt, R.T, -R.T @ t / s, 1.0 / s)
    assert M.ate(A.align_trajectory(est, gt, "se3")[0], gt)["rmse_pos"] > 1e-2
    R, t, _ = _rand_transform(6, "se3")
    est = S.transform_trajectory(gt, R.T, -R.T @ t)
    assert M.ate(A.align_trajectory(est, gt, "posyaw")[0], gt)["rmse_pos"] > 1e-2
    assert M.ate(A.align_trajectory(est, gt, "none")[0], gt)["rmse_pos"] > 1.0


def test_posyaw_keeps_roll_error():
    gt = S.synthetic_trajectory(n=300, seed=7)
    roll = np.radians(3.0)
    Rg = gt.rotations()
    Rr = np.einsum("nij,jk->nik", Rg, Rotation.from_euler("x", roll).as_matrix())
    est = S.Trajectory(gt.timestamps, gt.positions, S.rotations_to_quats(Rr))
    R, t, _ = _rand_transform(8, "yaw")
    est = S.transform_trajectory(est, R, t)
    est_a, a = A.align_trajectory(est, gt, "posyaw")  # positions only: exact
    np.testing.assert_allclose(a.R, R.T, atol=1e-9)
    ori, pos = M.pose_errors(est_a, gt)
    np.testing.assert_allclose(ori, 3.0, atol=1e-7)  # roll not absorbed
    assert pos.max() < 1e-9
    # posyawsingle takes the yaw of the first relative orientation: still a pure yaw, so the
    # roll error stays (its yaw is only slightly disturbed by the rolled first pose)
    est_a, a = A.align_trajectory(est, gt, "posyawsingle")
    assert abs(a.R[2, 2] - 1.0) < 1e-12
    assert M.pose_errors(est_a, gt)[0].min() > 2.9
    # se3single does absorb a body-frame roll of the first pose
    est_a, _ = A.align_trajectory(est, gt, "se3single")
    assert M.pose_errors(est_a, gt)[0][0] < 1e-6


def test_umeyama_matches_evo():
    from evo.core import geometry
    rng = np.random.default_rng(11)
    x = rng.normal(size=(100, 3))
    y = 1.7 * x @ S.random_rotation(rng).T + rng.normal(size=3) + 0.05 * rng.normal(size=(100, 3))
    for with_scale in (False, True):
        R, t, s = A.umeyama(x, y, with_scale=with_scale)
        r2, t2, s2 = geometry.umeyama_alignment(x.T, y.T, with_scale)
        np.testing.assert_allclose(R, r2, atol=1e-12)
        np.testing.assert_allclose(t, t2, atol=1e-12)
        assert abs(s - s2) < 1e-12


def test_yaw_only_is_best_yaw():
    """The closed-form yaw beats any perturbed yaw (least squares optimum)."""
    rng = np.random.default_rng(12)
    x = rng.normal(size=(60, 3))
    Rz = Rotation.from_euler("zx", [0.7, 0.05]).as_matrix()
    y = x @ Rz.T + 0.02 * rng.normal(size=(60, 3))
    R, t, _ = A.umeyama(x, y, with_scale=False, yaw_only=True)

    def cost(Rm):
        tt = y.mean(0) - Rm @ x.mean(0)
        return np.sum((y - x @ Rm.T - tt) ** 2)
    c0 = cost(R)
    for d in (-1e-3, 1e-3):
        assert cost(Rotation.from_euler("z", d).as_matrix() @ R) > c0
    assert abs(R[2, 2] - 1.0) < 1e-15


def test_unknown_mode_rejected():
    gt = S.synthetic_trajectory(n=10)
    with pytest.raises(ValueError, match="unknown alignment mode 'se4'"):
        A.align(gt, gt, "se4")
