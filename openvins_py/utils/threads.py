"""BLAS thread control.

The filter's matrices are small (tens to a few hundred rows): a multi-threaded BLAS spends
more time synchronizing than computing, and on a busy machine it is many times slower than
one thread. The estimator therefore limits BLAS to one thread (unless told otherwise).
"""
import os
from contextlib import contextmanager

_limiter = None


def limit_blas_threads(n=1):
    """Limit the BLAS libraries loaded by NumPy/SciPy to ``n`` threads (process-wide)."""
    global _limiter
    if os.environ.get("OPENVINS_PY_BLAS_THREADS"):
        n = int(os.environ["OPENVINS_PY_BLAS_THREADS"])
    from threadpoolctl import threadpool_limits
    _limiter = threadpool_limits(limits=n, user_api="blas")
    return _limiter


def helpful_threads(max_threads, cores=None, load=None):
    """Threads worth giving a dense solve: ``max_threads`` capped at the idle cores.

    Idle cores = ``cores - load`` (``os.cpu_count()`` and the 1-minute load average by default),
    at least 1. On a busy machine extra BLAS threads only wait for a core: measured here (2 cores,
    load ~10) a 4000x800 ``J^T J`` + Cholesky took 0.18 s with 1 thread and 1.4-1.7 s with 2.
    """
    if cores is None:
        cores = os.cpu_count() or 1
    if load is None:
        try:
            load = os.getloadavg()[0]
        except (OSError, AttributeError):
            return 1
    idle = int(cores - float(load) + 0.5)
    return max(1, min(int(max_threads), idle))


@contextmanager
def blas_threads(n):
    """BLAS limited to ``n`` threads inside the block (the previous limit restored after)."""
    from threadpoolctl import threadpool_limits
    with threadpool_limits(limits=int(n), user_api="blas"):
        yield
