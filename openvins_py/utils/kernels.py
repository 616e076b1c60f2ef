"""Small shared Numba kernels: the Givens QR (:func:`givens_qr_inplace`) and fixed-size 3x3
products without BLAS calls (for tiny matrices
the loop is faster than a NumPy/BLAS call from inside a kernel and allocates less)."""
import math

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


@njit(cache=True)
def givens_qr_inplace(H_L, H_R, res):
    """Givens QR of ``H_L`` (m x n) in place, the same rotations applied to ``H_R`` (m x k)
    and ``res`` (m,): afterwards ``H_L[:n]`` is upper triangular (R1), ``H_L[n:]`` is zero and
    ``H_R``, ``res`` hold ``Q^T H_R``, ``Q^T res``.

    Columns are zeroed one by one from the bottom row up (Golub & Van Loan Alg. 5.2.4, as
    OpenVINS): the rotation of rows ``(i-1, i)`` is ``[c s; -s c]`` with
    ``c = a / hypot(a, b)``, ``s = b / hypot(a, b)``. The single Givens kernel of the package:
    the MSCKF nullspace projection (``H_L = H_f``), the compression of a tall system
    (``H_L = H_x``, ``H_R`` with no columns) and the landmark initialization split of
    ``StateHelper.initialize`` all use it. ``m < n`` is allowed (the first ``m`` columns end
    up triangular).
    """
    m, n = H_L.shape
    nr = H_R.shape[1]
    for col in range(n):
        for row in range(m - 1, col, -1):
            b = H_L[row, col]
            if b == 0.0:
                continue
            a = H_L[row - 1, col]
            h = math.hypot(a, b)
            c = a / h
            s = b / h
            for j in range(col, n):
                x0 = H_L[row - 1, j]
                x1 = H_L[row, j]
                H_L[row - 1, j] = c * x0 + s * x1
                H_L[row, j] = -s * x0 + c * x1
            H_L[row, col] = 0.0
            for j in range(nr):
                x0 = H_R[row - 1, j]
                x1 = H_R[row, j]
                H_R[row - 1, j] = c * x0 + s * x1
                H_R[row, j] = -s * x0 + c * x1
            x0 = res[row - 1]
            x1 = res[row]
            res[row - 1] = c * x0 + s * x1
            res[row] = -s * x0 + c * x1
