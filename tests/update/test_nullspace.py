"""Givens nullspace projection and measurement compression vs NumPy QR; chi2 distance vs NumPy."""
import numpy as np
import pytest
from _feature_scenario import make_scenario, run

from openvins_py.update import kernels as kn


def _system(rng, m=40, n_f=3, n_x=50, scale=300.0):
    H_f = rng.normal(0, scale, (m, n_f))
    H_x = rng.normal(0, scale, (m, n_x))
    res = rng.normal(0, 1.0, m)
    return H_f, H_x, res


def _givens_Q_T(H_f):
    """Q^T accumulated by applying the same rotations to the identity."""
    m = H_f.shape[0]
    H_f2 = H_f.copy()
    QT = np.eye(m)
    kn.nullspace_project_inplace(H_f2, QT, np.zeros(m))
    return QT, H_f2


@pytest.mark.parametrize("n_f", [1, 3])
def test_nullspace_is_left_nullspace_of_H_f(n_f):
    rng = np.random.default_rng(11)
    H_f, H_x, res = _system(rng, n_f=n_f)
    QT, H_f_rot = _givens_Q_T(H_f)
    np.testing.assert_allclose(QT @ QT.T, np.eye(H_f.shape[0]), atol=1e-12)
    Q2T = QT[n_f:]
    assert np.abs(Q2T @ H_f).max() < 1e-10
    assert np.abs(H_f_rot[n_f:]).max() < 1e-10
    # the projected system equals Q2^T applied to the original one
    H_o, r_o = kn.nullspace_project_inplace(H_f.copy(), H_x.copy(), res.copy())
    assert H_o.shape == (H_f.shape[0] - n_f, H_x.shape[1]) and r_o.shape == (H_f.shape[0] - n_f,)
    np.testing.assert_allclose(H_o, Q2T @ H_x, atol=1e-9)
    np.testing.assert_allclose(r_o, Q2T @ res, atol=1e-12)


@pytest.mark.parametrize("n_f", [1, 3])
def test_nullspace_matches_numpy_qr(n_f):
    rng = np.random.default_rng(12)
    H_f, H_x, res = _system(rng, m=30, n_f=n_f, n_x=20)
    H_o, r_o = kn.nullspace_project_inplace(H_f.copy(), H_x.copy(), res.copy())
    Q, _ = np.linalg.qr(H_f, mode="complete")
    Q2 = Q[:, n_f:]
    H_ref, r_ref = Q2.T @ H_x, Q2.T @ res
    # Q2 is unique up to an orthogonal factor: compare invariants
    scale = np.abs(H_ref.T @ H_ref).max()
    np.testing.assert_allclose(H_o.T @ H_o, H_ref.T @ H_ref, atol=1e-12 * scale)
    np.testing.assert_allclose(H_o.T @ r_o, H_ref.T @ r_ref, atol=1e-9)
    assert r_o @ r_o == pytest.approx(r_ref @ r_ref, rel=1e-12)


@pytest.mark.parametrize("rep", [0, 2, 4, 5])
def test_nullspace_on_real_feature_jacobian(rep):
    s = make_scenario(rep=rep, M=20)
    out = run(s)
    n_f = out.H_f.shape[1]
    QT, _ = _givens_Q_T(out.H_f)
    assert np.abs(QT[n_f:] @ out.H_f).max() < 1e-10
    H_o, r_o = kn.nullspace_project_inplace(out.H_f.copy(), out.H_x.copy(), out.r.copy())
    Q, _ = np.linalg.qr(out.H_f, mode="complete")
    H_ref = Q[:, n_f:].T @ out.H_x
    scale = np.abs(H_ref.T @ H_ref).max()
    np.testing.assert_allclose(H_o.T @ H_o, H_ref.T @ H_ref, atol=1e-11 * scale)


def test_nullspace_rejects_too_few_rows():
    with pytest.raises(ValueError):
        kn.nullspace_project_inplace(np.ones((2, 3)), np.ones((2, 4)), np.ones(2))


def test_compression_preserves_normal_equations():
    rng = np.random.default_rng(13)
    H = rng.normal(0, 100, (37, 12))
    r = rng.normal(0, 1, 37)
    H_c, r_c = kn.measurement_compress_inplace(H.copy(), r.copy())
    assert H_c.shape == (12, 12) and r_c.shape == (12,)
    scale = np.abs(H.T @ H).max()
    np.testing.assert_allclose(H_c.T @ H_c, H.T @ H, atol=1e-12 * scale)
    np.testing.assert_allclose(H_c.T @ r_c, H.T @ r, atol=1e-9)
    assert np.abs(np.tril(H_c, -1)).max() < 1e-10  # R1 is upper triangular


def test_compression_skips_fat_system():
    rng = np.random.default_rng(14)
    H = rng.normal(size=(8, 12))
    r = rng.normal(size=8)
    H_c, r_c = kn.measurement_compress_inplace(H.copy(), r.copy())
    np.testing.assert_array_equal(H_c, H)
    np.testing.assert_array_equal(r_c, r)


def test_chi2_distance_matches_numpy():
    rng = np.random.default_rng(15)
    m, n = 9, 14
    H = rng.normal(0, 50, (m, n))
    A = rng.normal(0, 0.01, (n, n))
    P = A @ A.T + 1e-6 * np.eye(n)
    res = rng.normal(0, 2, m)
    sigma2 = 1.5 ** 2
    S = H @ P @ H.T + sigma2 * np.eye(m)
    ref = res @ np.linalg.solve(S, res)
    # cond(S) ~ 1e2: a few hundred ulps between the kernel's Cholesky and LAPACK's LU
    assert kn.chi2_distance(res, H, P, sigma2) == pytest.approx(ref, rel=1e-10)
    # not positive definite -> infinite distance -> rejected
    assert kn.chi2_distance(res, H, -P, 0.0) == np.inf
