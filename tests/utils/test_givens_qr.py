"""The one Givens QR kernel against LAPACK's QR (numpy.linalg.qr)."""
import numpy as np
import pytest

from openvins_py.utils.kernels import givens_qr_inplace


@pytest.mark.parametrize("m, n", [(9, 3), (12, 12), (4, 1), (30, 7)])
def test_givens_qr_matches_numpy_qr(m, n):
    rng = np.random.default_rng(m * 100 + n)
    A0 = rng.normal(size=(m, n))
    B0 = rng.normal(size=(m, 4))
    r0 = rng.normal(size=m)
    A, B, r = A0.copy(), B0.copy(), r0.copy()
    givens_qr_inplace(A, B, r)
    # R is unique up to the row signs; LAPACK's Householder R and the Givens R agree after
    # fixing the signs. The random matrices are well conditioned (cond < 1e2), so entries of
    # size O(1) agree to ~1e2 * eps * sqrt(m); 1e-12 leaves margin for AVX2/AVX-512 rounding.
    Q_np, R_np = np.linalg.qr(A0, mode="complete")
    sign = np.sign(np.diag(R_np)[:n]) * np.sign(np.diag(A)[:n])
    np.testing.assert_allclose(A[:n], sign[:, None] * R_np[:n], atol=1e-12)
    assert np.all(A[n:] == 0.0) and np.all(np.tril(A[:n], -1) == 0.0)
    # The same rotations reached B and r: Q^T B and Q^T r with Q^T from A = Q R, i.e. the first
    # n rows are (sign * Q_np[:, :n])^T times them; the rest span the same orthogonal
    # complement (compare the projector built from it).
    Q1 = Q_np[:, :n] * sign[None, :]
    np.testing.assert_allclose(B[:n], Q1.T @ B0, atol=1e-12)
    np.testing.assert_allclose(r[:n], Q1.T @ r0, atol=1e-12)
    # Orthogonality: norms of every column of B (and of r) are kept.
    np.testing.assert_allclose(np.linalg.norm(B, axis=0), np.linalg.norm(B0, axis=0), rtol=1e-13)
    np.testing.assert_allclose(np.linalg.norm(r), np.linalg.norm(r0), rtol=1e-13)
    # Rows n: of B are Q2^T B: their Gram matrix equals B0^T (I - Q1 Q1^T) B0.
    P2 = np.eye(m) - Q_np[:, :n] @ Q_np[:, :n].T
    np.testing.assert_allclose(B[n:].T @ B[n:], B0.T @ P2 @ B0, atol=1e-12)


def test_givens_qr_leaves_zero_entries_alone():
    # A column that is already zero below the diagonal needs no rotation: B stays as it is.
    A = np.triu(np.arange(1.0, 13.0).reshape(4, 3))
    B = np.eye(4)
    r = np.arange(4.0)
    givens_qr_inplace(A, B, r)
    np.testing.assert_array_equal(B, np.eye(4))
    np.testing.assert_array_equal(r, np.arange(4.0))
