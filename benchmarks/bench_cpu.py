#!/usr/bin/env python
"""Estimator CPU time per frame on the rpng_mono case, for A/B comparisons on a loaded machine.

    python benchmarks/bench_cpu.py [--slam] [--duration S] [--seed N] [--set KEY=VALUE ...]

Same case as ``bench_sim.py --case rpng_mono`` (``--slam`` adds ``max_slam=50``,
``feat_rep_slam=ANCHORED_MSCKF_INVERSE_DEPTH``). After an 8 s warm-up run (kernels compiled or
loaded from the cache) it sums the calling thread's CPU time (``time.thread_time``) over
``VioManager.feed_measurement_simulation`` and ``feed_measurement_imu_batch``: the estimator's
own work per frame, which other processes competing for the cores change much less than the
wall time (BLAS runs single-threaded). Prints the mean and median per frame, the wall time of
the same calls, the process CPU time of the whole run per frame, the load average and the
summary line. Compare two checkouts by running both at the same time.
"""
import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

SLAM = ["max_slam=50", "feat_rep_slam=ANCHORED_MSCKF_INVERSE_DEPTH"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--slam", action="store_true", help="50 SLAM landmarks (the SLAM case)")
    ap.add_argument("--duration", type=float, default=30.0, help="simulated seconds (default 30)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override after the case's (e.g. calib_imu_intrinsics=true)")
    args = ap.parse_args(argv)

    from bench_sim import case_args
    from openvins_py.cli.common import parse_overrides
    from openvins_py.cli.run_simulation import build_simulation, run_estimator_on_simulation
    from openvins_py.core.vio_manager import VioManager

    cfg, traj, sets = case_args("rpng_mono")
    overrides = parse_overrides(sets + (SLAM if args.slam else []) + args.set)
    acc = {"cpu": [], "wall": 0.0, "imu_cpu": 0.0}

    def timed(fn, per_frame):
        def inner(*a, **k):
            c0, w0 = time.thread_time(), time.perf_counter()
            out = fn(*a, **k)
            c = time.thread_time() - c0
            acc["wall"] += time.perf_counter() - w0
            if per_frame:
                acc["cpu"].append(c)
            else:
                acc["imu_cpu"] += c
            return out
        return inner

    with tempfile.TemporaryDirectory() as tmp:
        est, sim = build_simulation(cfg, traj, args.seed, 8.0, overrides)
        run_estimator_on_simulation(est, sim, os.path.join(tmp, "warm"))
        est, sim = build_simulation(cfg, traj, args.seed, args.duration, overrides)
        VioManager.feed_measurement_simulation = timed(VioManager.feed_measurement_simulation, True)
        VioManager.feed_measurement_imu_batch = timed(VioManager.feed_measurement_imu_batch, False)
        c0 = time.process_time()
        summary = run_estimator_on_simulation(est, sim, os.path.join(tmp, "run"))
        proc = time.process_time() - c0
    n = max(len(acc["cpu"]), 1)
    per = np.array(acc["cpu"])
    total = per.sum() + acc["imu_cpu"]
    print(f"case rpng_mono{' + SLAM' if args.slam else ''}{' ' + ' '.join(args.set) if args.set else ''}: "
          f"{n} frames, {summary.line()}")
    print(f"estimator CPU {1e3 * total / n:.3f} ms/frame (median frame "
          f"{1e3 * np.median(per):.3f}), estimator wall {1e3 * acc['wall'] / n:.3f} ms/frame, "
          f"whole-run CPU {1e3 * proc / n:.3f} ms/frame, load {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
