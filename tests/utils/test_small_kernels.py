"""Fixed-size product kernels against NumPy."""
import numpy as np

from openvins_py.utils.kernels import mat3T_vec, mat3_vec, mat_mat


def test_small_products_match_numpy():
    rng = np.random.default_rng(7)
    A, x = rng.normal(size=(3, 3)), rng.normal(size=3)
    np.testing.assert_allclose(mat3_vec(A, x), A @ x, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(mat3T_vec(A, x), A.T @ x, rtol=1e-15, atol=1e-15)
    B, C = rng.normal(size=(3, 5)), rng.normal(size=(5, 2))
    np.testing.assert_allclose(mat_mat(B, C), B @ C, rtol=1e-14, atol=1e-14)
