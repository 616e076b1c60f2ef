"""BLAS thread control.

The filter's matrices are small (tens to a few hundred rows): a multi-threaded BLAS spends
more time synchronizing than computing, and on a busy machine it is many times slower than
one thread. The estimator therefore limits BLAS to one thread (unless told otherwise).
"""
import os

_limiter = None


def limit_blas_threads(n=1):
    """Limit the BLAS libraries loaded by NumPy/SciPy to ``n`` threads (process-wide)."""
    global _limiter
    if os.environ.get("OPENVINS_PY_BLAS_THREADS"):
        n = int(os.environ["OPENVINS_PY_BLAS_THREADS"])
    from threadpoolctl import threadpool_limits
    _limiter = threadpool_limits(limits=n, user_api="blas")
    return _limiter
