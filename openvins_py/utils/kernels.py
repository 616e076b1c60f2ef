"""Small shared Numba kernels: fixed-size 3x3 products without BLAS calls (for tiny matrices
the loop is faster than a NumPy/BLAS call from inside a kernel and allocates less)."""
import numpy as np
from numba import njit


@njit(cache=True)
def mat3_vec(A, x):
    """``A @ x`` for a 3x3 ``A``."""
    out = np.empty(3)
    for i in range(3):
        out[i] = A[i, 0] * x[0] + A[i, 1] * x[1] + A[i, 2] * x[2]
    return out


@njit(cache=True)
def mat3T_vec(A, x):
    """``A.T @ x`` for a 3x3 ``A``."""
    out = np.empty(3)
    for i in range(3):
        out[i] = A[0, i] * x[0] + A[1, i] * x[1] + A[2, i] * x[2]
    return out


@njit(cache=True)
def mat_mat(A, B):
    """``A @ B`` for small dense matrices of any compatible shape."""
    n, k = A.shape
    m = B.shape[1]
    out = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for l in range(k):
                s += A[i, l] * B[l, j]
            out[i, j] = s
    return out
