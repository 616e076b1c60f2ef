"""Kernel warm-up before a timed run: compilation (or loading from Numba's disk cache) is never
counted as estimator time.

The Numba kernels compile lazily on first call (``cache=True``: once per machine and CPU
target, then loaded from ``__pycache__``). Without a warm-up the first frames of a run pay for
it and the run's ms/frame on a fresh clone is several times the steady figure.
:func:`warm_up` runs the estimator, untimed, on the first seconds of the same simulation set-up
(same config, so the same kernels and signatures) into a throw-away folder and reports how long
that took and how many kernels were compiled rather than loaded.
"""
import sys
import tempfile
import time
from dataclasses import dataclass


@dataclass
class WarmUp:
    seconds: float
    compiled: int  # kernel signatures compiled (not found in the disk cache)
    loaded: int  # kernel signatures loaded from the disk cache

    def line(self):
        if self.compiled:
            return (f"compiled {self.compiled} kernels in {self.seconds:.1f} s (first run only: "
                    f"cached on disk; not counted in ms/frame)")
        return (f"loaded {self.loaded} cached kernels in {self.seconds:.1f} s "
                f"(not counted in ms/frame)")


def kernel_cache_counts():
    """``(compiled, loaded)``: signatures of the loaded ``openvins_py`` Numba kernels compiled
    in this process (disk-cache misses) and loaded from the disk cache (hits)."""
    from numba.core.registry import CPUDispatcher
    compiled = loaded = 0
    seen = set()
    for name, mod in list(sys.modules.items()):
        if not name.startswith("openvins_py") or mod is None:
            continue
        for obj in list(vars(mod).values()):
            if isinstance(obj, CPUDispatcher) and id(obj) not in seen:
                seen.add(id(obj))
                compiled += sum(obj.stats.cache_misses.values())
                loaded += sum(obj.stats.cache_hits.values())
    return compiled, loaded


def warm_up(config, duration=6.0, overrides=None):
    """Run the estimator untimed on the first ``duration`` s of the simulation of ``config``
    (started from the truth) and return a :class:`WarmUp`. 6 s: past the run loop's 5 s before
    the NEES is taken, so that every kernel of the run (the NEES's too) is warm."""
    from .simulation_run import build_simulation, run_estimator_on_simulation

    c0, l0 = kernel_cache_counts()
    t0 = time.perf_counter()
    est_opts, sim = build_simulation(config, duration=duration, overrides=overrides)
    with tempfile.TemporaryDirectory(prefix="ov_warmup_") as tmp:
        run_estimator_on_simulation(est_opts, sim, tmp, init="groundtruth")
    seconds = time.perf_counter() - t0
    c1, l1 = kernel_cache_counts()
    return WarmUp(seconds, c1 - c0, l1 - l0)
