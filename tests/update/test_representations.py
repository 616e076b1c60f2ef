"""Feature representations: maps, Jacobians (central finite differences) and round trips."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from openvins_py.update import representations as rp

ALL_REPS = list(range(6))
ANCHORED = [rp.ANCHORED_3D, rp.ANCHORED_FULL_INVERSE_DEPTH, rp.ANCHORED_MSCKF_INVERSE_DEPTH,
            rp.ANCHORED_INVERSE_DEPTH_SINGLE]


def _rot(rotvec):
    return Rotation.from_rotvec(rotvec).as_matrix()


def _left_perturb(R, dtheta):
    """R = (I - [dtheta]x) R_hat to first order (exact: exp(-[dtheta]x) R_hat)."""
    return _rot(-np.asarray(dtheta)) @ R


@pytest.fixture
def setup():
    rng = np.random.default_rng(7)
    R_GtoIa = _rot(rng.normal(0, 0.3, 3))
    p_IainG = rng.normal(0, 1.0, 3)
    R_ItoC = _rot(rng.normal(0, 0.3, 3))
    p_IinC = rng.normal(0, 0.1, 3)
    # a point in front of the anchor camera
    p_FinCa = np.array([0.4, -0.3, 4.0])
    p_FinG = R_GtoIa.T @ R_ItoC.T @ (p_FinCa - p_IinC) + p_IainG
    bearing = p_FinCa / np.linalg.norm(p_FinCa)
    return dict(R_GtoIa=R_GtoIa, p_IainG=p_IainG, R_ItoC=R_ItoC, p_IinC=p_IinC,
                p_FinG=p_FinG, p_FinCa=p_FinCa, bearing=bearing)


def _args(s):
    return s["R_GtoIa"], s["p_IainG"], s["R_ItoC"], s["p_IinC"], s["bearing"]


def test_rep_codes_and_names():
    assert rp.REP_CODES == {"GLOBAL_3D": 0, "GLOBAL_FULL_INVERSE_DEPTH": 1, "ANCHORED_3D": 2,
                            "ANCHORED_FULL_INVERSE_DEPTH": 3, "ANCHORED_MSCKF_INVERSE_DEPTH": 4,
                            "ANCHORED_INVERSE_DEPTH_SINGLE": 5}
    for name, code in rp.REP_CODES.items():
        assert rp.rep_code(name) == code
        assert rp.rep_code(name.lower()) == code
        assert rp.rep_code(code) == code
        assert rp.rep_name(code) == name
        assert rp.rep_size(code) == rp.REP_SIZES[code]
        assert rp.is_anchored(code) == (code >= 2)
    with pytest.raises(ValueError, match="ANCHORED_MSCKF_INVERSE_DEPTH"):
        rp.rep_code("ANCHORED_XYZ")
    with pytest.raises(ValueError):
        rp.rep_code(6)


@pytest.mark.parametrize("rep", ALL_REPS)
def test_round_trips(rep, setup):
    args = _args(setup)
    lam = rp.lambda_from_global(rep, setup["p_FinG"], *args)
    assert lam.shape == (rp.REP_SIZES[rep],)
    p_back = rp.global_from_lambda(rep, lam, *args)
    np.testing.assert_allclose(p_back, setup["p_FinG"], atol=1e-9, rtol=0)
    lam_back = rp.lambda_from_global(rep, p_back, *args)
    np.testing.assert_allclose(lam_back, lam, atol=1e-9, rtol=0)
    p_jac, *_ = rp.representation_jacobians(rep, lam, *args)
    np.testing.assert_allclose(p_jac, setup["p_FinG"], atol=1e-9, rtol=0)


def test_lambda_values_match_definitions(setup):
    """Independent NumPy formulas of each parameterization (seed definitions)."""
    args = _args(setup)
    pg, pc = setup["p_FinG"], setup["p_FinCa"]
    np.testing.assert_allclose(rp.lambda_from_global(0, pg, *args), pg, atol=1e-12)
    for rep, p in ((1, pg), (3, pc)):
        th, ph, rho = rp.lambda_from_global(rep, pg, *args)
        sph = np.array([np.cos(th) * np.sin(ph), np.sin(th) * np.sin(ph), np.cos(ph)])
        np.testing.assert_allclose(sph / rho, p, atol=1e-9)
        assert 0 <= ph <= np.pi and rho > 0
    np.testing.assert_allclose(rp.lambda_from_global(2, pg, *args), pc, atol=1e-9)
    np.testing.assert_allclose(rp.lambda_from_global(4, pg, *args),
                               [pc[0] / pc[2], pc[1] / pc[2], 1 / pc[2]], atol=1e-9)
    np.testing.assert_allclose(rp.lambda_from_global(5, pg, *args), [1 / np.linalg.norm(pc)],
                               atol=1e-12)
    b = rp.bearing_from_global(pg, *args[:4])
    np.testing.assert_allclose(b, setup["bearing"], atol=1e-12)
    np.testing.assert_allclose(rp.anchor_point_from_global(pg, *args[:4]), pc, atol=1e-9)


@pytest.mark.parametrize("rep", ALL_REPS)
def test_jacobians_match_finite_differences(rep, setup):
    R_a, p_a, R_c, p_c, b = _args(setup)
    lam = rp.lambda_from_global(rep, setup["p_FinG"], R_a, p_a, R_c, p_c, b)
    p0, J_lam, J_anchor, J_ext = rp.representation_jacobians(rep, lam, R_a, p_a, R_c, p_c, b)
    n = lam.size
    assert J_lam.shape == (3, n) and J_anchor.shape == (3, 6) and J_ext.shape == (3, 6)
    eps = 1e-6

    def f(lam_=lam, R_a_=R_a, p_a_=p_a, R_c_=R_c, p_c_=p_c):
        return rp.global_from_lambda(rep, lam_, R_a_, p_a_, R_c_, p_c_, b)

    def fd(fun):
        cols = []
        for e in np.eye(fun.n) * eps:
            cols.append((fun(e) - fun(-e)) / (2 * eps))
        return np.array(cols).T

    class F:
        def __init__(self, n, g):
            self.n, self.g = n, g

        def __call__(self, e):
            return self.g(e)

    J_lam_fd = fd(F(n, lambda e: f(lam_=lam + e)))
    J_anchor_fd = np.hstack([fd(F(3, lambda e: f(R_a_=_left_perturb(R_a, e)))),
                             fd(F(3, lambda e: f(p_a_=p_a + e)))])
    J_ext_fd = np.hstack([fd(F(3, lambda e: f(R_c_=_left_perturb(R_c, e)))),
                          fd(F(3, lambda e: f(p_c_=p_c + e)))])
    tol = 1e-6
    np.testing.assert_allclose(J_lam, J_lam_fd, atol=tol * max(1, np.abs(J_lam).max()), rtol=0)
    np.testing.assert_allclose(J_anchor, J_anchor_fd, atol=tol * 10, rtol=0)
    np.testing.assert_allclose(J_ext, J_ext_fd, atol=tol * 10, rtol=0)
    if rep in ANCHORED:
        assert np.abs(J_anchor).max() > 0.5 and np.abs(J_ext).max() > 0.5
    else:
        assert not J_anchor.any() and not J_ext.any()


def test_single_depth_with_foreign_bearing(setup):
    """rho is the least-squares inverse depth along the fixed bearing."""
    R_a, p_a, R_c, p_c, _ = _args(setup)
    b = setup["bearing"] + np.array([0.01, -0.02, 0.0])
    b /= np.linalg.norm(b)
    (rho,) = rp.lambda_from_global(5, setup["p_FinG"], R_a, p_a, R_c, p_c, b)
    assert rho == pytest.approx(1.0 / (b @ setup["p_FinCa"]), rel=1e-12)
    p = rp.global_from_lambda(5, np.array([rho]), R_a, p_a, R_c, p_c, b)
    np.testing.assert_allclose(R_c @ R_a @ (p - p_a) + p_c, b / rho, atol=1e-9)
