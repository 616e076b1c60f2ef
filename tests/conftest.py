"""Test-session set-up: single-threaded BLAS.

The estimator's matrices are small; with OpenBLAS threads on a busy 2-core machine the dense
calls are 10-100x slower. The environment variables work when numpy is not imported yet; the
threadpoolctl limit covers the case where it already is.
"""
import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from openvins_py.utils.threads import limit_blas_threads  # noqa: E402

limit_blas_threads()
