"""JPL quaternion and Lie-group kernels against SciPy and finite differences."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from openvins_py.utils import quat_ops as qo


def _rand_quat(rng):
    return qo.quat_normalize(rng.normal(size=4))


def _rand_rotvec(rng, max_angle=np.pi - 1e-6):
    w = rng.normal(size=3)
    return w * rng.uniform(0.0, max_angle) / np.linalg.norm(w)


@pytest.fixture
def rng():
    return np.random.default_rng(42)


def test_quat_2_rot_matches_scipy_with_explicit_jpl_hamilton_relation(rng):
    for _ in range(500):
        q = _rand_quat(rng)
        # JPL components == Hamilton components of the transposed rotation.
        np.testing.assert_allclose(qo.quat_2_rot(q), Rotation.from_quat(q).as_matrix().T, atol=1e-14)
        # jpl_to_hamilton gives the Hamilton quaternion of the same matrix.
        q_h = qo.jpl_to_hamilton(q)
        np.testing.assert_allclose(Rotation.from_quat(q_h).as_matrix(), qo.quat_2_rot(q), atol=1e-14)
        np.testing.assert_allclose(qo.hamilton_to_jpl(q_h), q, atol=0)


def test_rot_2_quat_inverts_quat_2_rot_everywhere(rng):
    qs = [_rand_quat(rng) for _ in range(500)]
    # Angles at pi (qw = 0) and at identity exercise every Shepperd branch.
    qs += [np.array([1.0, 0, 0, 0]), np.array([0, 1.0, 0, 0]), np.array([0, 0, 1.0, 0]),
           np.array([0, 0, 0, 1.0]), qo.quat_normalize(np.array([1.0, 1.0, 0, 1e-9]))]
    for q in qs:
        q2 = qo.rot_2_quat(qo.quat_2_rot(q))
        # q and -q are the same rotation; quat_normalize makes qw >= 0.
        assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-12
        assert q2[3] >= 0.0


def test_quat_multiply_composes_rotations_and_inverse(rng):
    for _ in range(300):
        q, p = _rand_quat(rng), _rand_quat(rng)
        np.testing.assert_allclose(qo.quat_2_rot(qo.quat_multiply(q, p)),
                                   qo.quat_2_rot(q) @ qo.quat_2_rot(p), atol=1e-13)
        ident = qo.quat_multiply(q, qo.quat_inverse(q))
        np.testing.assert_allclose(ident, [0, 0, 0, 1], atol=1e-14)


def test_skew_vee_round_trip(rng):
    w, v = rng.normal(size=3), rng.normal(size=3)
    # two formulas for a difference of two products: BLAS may fuse them (FMA), np.cross does
    # not, so each side carries up to ~2 eps * |w| |v| (values O(3) here: 1e-15 was < 1 bound)
    eps = np.finfo(float).eps
    np.testing.assert_allclose(qo.skew_x(w) @ v, np.cross(w, v),
                               atol=4 * eps * np.linalg.norm(w) * np.linalg.norm(v))
    np.testing.assert_allclose(qo.vee(qo.skew_x(w)), w, atol=0)


def test_exp_so3_matches_scipy_and_log_inverts(rng):
    for _ in range(500):
        w = _rand_rotvec(rng)
        R = qo.exp_so3(w)
        np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-14)
        np.testing.assert_allclose(qo.log_so3(R), w, atol=1e-10)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-9, 1e-8 * 0.5, 1e-6, 1e-3,
                                   np.pi - 1e-6, np.pi - 1e-8, np.pi - 1e-10, np.pi])
def test_exp_log_near_zero_and_near_pi(rng, angle):
    for _ in range(20):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        w = angle * axis
        R = qo.exp_so3(w)
        w2 = qo.log_so3(R)
        np.testing.assert_allclose(qo.exp_so3(w2), R, atol=1e-12)
        if angle < np.pi - 1e-7:
            np.testing.assert_allclose(w2, w, atol=1e-9)
        else:
            # At pi, w and -w are the same rotation.
            assert min(np.abs(w2 - w).max(), np.abs(w2 + w).max()) < 1e-6
        assert abs(np.linalg.norm(w2) - angle) < 1e-7


def test_rotvec_and_small_angle_quaternions(rng):
    for _ in range(200):
        th = _rand_rotvec(rng, 3.0)
        np.testing.assert_allclose(qo.quat_2_rot(qo.rotvec_2_quat(th)), qo.exp_so3(-th), atol=1e-13)
    th = 1e-5 * rng.normal(size=3)
    dq = qo.quat_from_small_angle(th)
    np.testing.assert_allclose(qo.quat_2_rot(dq), np.eye(3) - qo.skew_x(th), atol=1e-9)
    assert abs(np.linalg.norm(qo.quat_from_small_angle(np.array([5.0, 0, 0]))) - 1) < 1e-14


def _num_jac(f, w, eps=1e-6):
    """d log(f(w + dw) f(w)^-1) / d dw, column by column (central differences)."""
    J = np.zeros((3, 3))
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        J[:, i] = (qo.log_so3(f(w + d)) - qo.log_so3(f(w - d))) / (2 * eps)
    return J


def test_left_and_right_jacobians_against_finite_differences(rng):
    for scale in [1e-7, 1e-3, 0.5, 2.0, 3.0]:
        w = rng.normal(size=3)
        w *= scale / np.linalg.norm(w)
        R0 = qo.exp_so3(w)
        Jl_num = _num_jac(lambda x: qo.exp_so3(x) @ R0.T, w)
        Jr_num = _num_jac(lambda x: R0.T @ qo.exp_so3(x), w)
        np.testing.assert_allclose(qo.Jl_so3(w), Jl_num, atol=1e-8)
        np.testing.assert_allclose(qo.Jr_so3(w), Jr_num, atol=1e-8)


def test_omega_mat_is_jpl_quaternion_rate(rng):
    q = _rand_quat(rng)
    w = rng.normal(size=3)
    dt = 1e-6
    # JPL kinematics: q(t+dt) = exp(-w dt) applied on the left (R_GtoI evolves as exp(-[w dt]x) R).
    q_next = qo.quat_multiply(qo.rotvec_2_quat(w * dt), q)
    np.testing.assert_allclose((q_next - q) / dt, 0.5 * qo.omega_mat(w) @ q, atol=1e-5)


def test_se3_exp_log_round_trip(rng):
    for _ in range(200):
        v = np.concatenate([_rand_rotvec(rng), rng.normal(size=3) * 3])
        T = qo.exp_se3(v)
        np.testing.assert_allclose(T[3], [0, 0, 0, 1], atol=0)
        np.testing.assert_allclose(qo.log_se3(T), v, atol=1e-9)
    v = np.array([1e-10, 0, 0, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(qo.exp_se3(v)[:3, 3], v[3:], atol=1e-9)


@pytest.mark.parametrize("angle", [1e-9, 1e-7, 1e-6, 1e-4, 1e-3, 5e-3, 1e-2, 2e-2])
def test_small_angle_first_order_coefficients_keep_relative_precision(angle):
    # The [w]x coefficient of Jl is (1 - cos t)/t^2; the naive formula loses ~1e-16/t^2.
    w = np.array([angle, 0.0, 0.0])
    t = np.longdouble(angle)
    A_ref = float(1 / np.longdouble(2) - t**2 / 24 + t**4 / 720 - t**6 / 40320)
    A_jl = qo.Jl_so3(w)[2, 1] / angle
    assert abs(A_jl - A_ref) / A_ref < 1e-13
    # exp_so3's [w]x^2 coefficient seen through an off-diagonal entry of a generic axis.
    w = angle * np.array([0.6, 0.8, 0.0])
    R = qo.exp_so3(w)
    W2 = qo.skew_x(w) @ qo.skew_x(w)
    assert abs(R[0, 1] - (-0.0) - A_ref * W2[0, 1]) <= 1e-13 * abs(A_ref * W2[0, 1]) + 1e-300
