#!/usr/bin/env python
"""Thread CPU time of the innovation monitor's drift test per update (issue 15).

    python benchmarks/bench_monitor.py [--updates N] [--code REPO]

Feeds ``N`` seeded corrections ``(dx, C)`` of ``[v, bg, ba]`` to
``InnovationMonitor._observe_drift`` (thresholds out of reach: no alarm, the statistics only)
and prints the mean thread CPU time per update. ``--code REPO`` times another checkout's
monitor (A/B: run both side by side, the machine is shared).
"""
import argparse
import sys
import time
from pathlib import Path

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--updates", type=int, default=2000)
    ap.add_argument("--code", default=str(Path(__file__).resolve().parents[1]))
    args = ap.parse_args(argv)
    sys.path.insert(0, args.code)
    from openvins_py.update.innovation_monitor import InnovationMonitor
    from openvins_py.update.options import RobustOptions

    class _Imu:
        id = 0

        @staticmethod
        def bias_g():
            return np.zeros(3)

        @staticmethod
        def bias_a():
            return np.zeros(3)

    class _State:
        timestamp = 0.0
        imu = _Imu()

    mon = InnovationMonitor(RobustOptions(monitor_drift_threshold=1e9))
    rng = np.random.default_rng(0)
    A = rng.normal(size=(9, 9))
    C = A @ A.T
    dxs = rng.normal(size=(args.updates, 9))
    st = _State()
    t0 = time.thread_time()
    for d in dxs:
        mon._observe_drift(st, d, C)
    us = (time.thread_time() - t0) / args.updates * 1e6
    print(f"{args.code}: {us:.1f} us per update (drift test, {args.updates} updates)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
