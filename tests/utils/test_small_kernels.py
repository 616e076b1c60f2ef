"""Fixed-size product kernels against NumPy."""
import numpy as np

from openvins_py.utils.kernels import mat3T_vec, mat3_vec, mat_mat


def test_small_products_match_numpy():
    rng = np.random.default_rng(7)
    A, x = rng.normal(size=(3, 3)), rng.normal(size=3)
    # A k-term dot product in any summation order (BLAS, FMA or not) is within
    # k eps sum|a_i x_i| of the exact one: the tolerance per entry, from |A| |x|.
    eps = np.finfo(float).eps
    np.testing.assert_array_less(np.abs(mat3_vec(A, x) - A @ x),
                                 2 * 3 * eps * (np.abs(A) @ np.abs(x)) + 1e-300)
    np.testing.assert_array_less(np.abs(mat3T_vec(A, x) - A.T @ x),
                                 2 * 3 * eps * (np.abs(A).T @ np.abs(x)) + 1e-300)
    B, C = rng.normal(size=(3, 5)), rng.normal(size=(5, 2))
    np.testing.assert_array_less(np.abs(mat_mat(B, C) - B @ C),
                                 2 * 5 * eps * (np.abs(B) @ np.abs(C)) + 1e-300)
    # and a wrong product is far outside it
    assert np.abs(mat3_vec(A, x) - A.T @ x).max() > 1e-3
