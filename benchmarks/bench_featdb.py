#!/usr/bin/env python
"""CPU time of the feature database per frame on the rpng_mono case, for A/B comparisons.

    python benchmarks/bench_featdb.py [--slam] [--duration S] [--keep DIR]

Same case as ``bench_cpu.py`` (``--slam``: 50 SLAM landmarks). After an 8 s warm-up run it wraps
the entry points of the feature database that code outside ``feat/`` calls (FeatureDatabase
insertion, queries and cleaning; Feature cleaning, counts and public arrays; the stacking read
by the updaters and the triangulation; the disparity; ``materialize_features`` /
``feature_summaries`` where the checkout has them) and sums the calling thread's CPU time
inside them (nested calls counted once), per frame, next to the estimator's CPU per frame.
Prints the total and one row per entry point (calls, ms per frame, us per call). The wrapper
costs ~1 us per call and is counted. ``--keep DIR`` keeps the run outputs (to compare estimate
files of two checkouts byte for byte). ``BENCH_REPO=DIR`` measures the checkout at DIR (e.g. a
``git archive`` of the base) with this script.
"""
import argparse
import importlib
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(os.environ.get("BENCH_REPO", Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

SLAM = ["max_slam=50", "feat_rep_slam=ANCHORED_MSCKF_INVERSE_DEPTH"]
DB_METHODS = ("update_features", "update_feature", "features_not_containing_newer",
              "features_containing_older", "features_containing", "get_feature",
              "get_internal_data", "get_oldest_timestamp", "cleanup", "cleanup_measurements",
              "cleanup_measurements_exact")
FEATURE_METHODS = ("clean_old_measurements", "clean_invalid_measurements",
                   "clean_older_measurements", "num_measurements", "newest_timestamp",
                   "max_track_length")
MODULE_FUNCTIONS = (("openvins_py.update.updater_helper", "stack_measurements"),
                    ("openvins_py.feat.feature_initializer", "_stack_features"),
                    ("openvins_py.update.updater_msckf", "materialize_features"),
                    ("openvins_py.update.updater_zupt", "compute_disparity"),
                    ("openvins_py.init.inertial_initializer", "compute_disparity"),
                    ("openvins_py.core.vio_manager", "feature_summaries"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--slam", action="store_true", help="50 SLAM landmarks (the SLAM case)")
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default 60)")
    ap.add_argument("--keep", help="keep the run outputs in this folder")
    args = ap.parse_args(argv)

    from bench_sim import case_args
    from openvins_py.cli.common import parse_overrides
    from openvins_py.cli.run_simulation import build_simulation, run_estimator_on_simulation
    from openvins_py.core.vio_manager import VioManager
    from openvins_py.feat.feature import Feature
    from openvins_py.feat.feature_database import FeatureDatabase

    cfg, traj, sets = case_args("rpng_mono")
    overrides = parse_overrides(sets + (SLAM if args.slam else []))
    out = args.keep or tempfile.mkdtemp(prefix="bench_featdb_")
    est, sim = build_simulation(cfg, traj, 1, 8.0, overrides)
    run_estimator_on_simulation(est, sim, os.path.join(out, "warm"))

    acc = {"depth": 0, "frames": 0, "est": 0.0}
    per = {}

    def wrap(fn, label):
        def inner(*a, **k):
            if acc["depth"]:
                return fn(*a, **k)
            acc["depth"] = 1
            c0 = time.thread_time()
            try:
                return fn(*a, **k)
            finally:
                e = per.setdefault(label, [0, 0.0])
                e[0] += 1
                e[1] += time.thread_time() - c0
                acc["depth"] = 0
        return inner

    for name in DB_METHODS:
        setattr(FeatureDatabase, name, wrap(getattr(FeatureDatabase, name), name))
    for name in FEATURE_METHODS:
        setattr(Feature, name, wrap(getattr(Feature, name), name))
    for name in ("timestamps", "uvs", "uvs_norm"):
        prop = getattr(Feature, name)
        setattr(Feature, name, property(wrap(prop.fget, name), prop.fset))
    for mod, name in MODULE_FUNCTIONS:
        m = importlib.import_module(mod)
        if hasattr(m, name):
            setattr(m, name, wrap(getattr(m, name), name))

    feed = VioManager.feed_measurement_simulation

    def timed(*a, **k):
        c0 = time.thread_time()
        r = feed(*a, **k)
        acc["est"] += time.thread_time() - c0
        acc["frames"] += 1
        return r

    VioManager.feed_measurement_simulation = timed
    est, sim = build_simulation(cfg, traj, 1, args.duration, overrides)
    summary = run_estimator_on_simulation(est, sim, os.path.join(out, "run"))
    n = max(acc["frames"], 1)
    total = sum(d for _, d in per.values())
    calls = sum(c for c, _ in per.values())
    print(f"case rpng_mono{' + SLAM' if args.slam else ''}: {n} frames, {summary.line()}")
    print(f"feature-database CPU {1e3 * total / n:.3f} ms/frame ({calls / n:.0f} entry calls per "
          f"frame) of estimator CPU {1e3 * acc['est'] / n:.3f} ms/frame, load "
          f"{os.getloadavg()[0]:.1f}")
    for k, (c, d) in sorted(per.items(), key=lambda kv: -kv[1][1]):
        print(f"  {k:<32}{c / n:8.1f} calls/frame {1e3 * d / n:8.3f} ms/frame "
              f"{1e6 * d / max(c, 1):8.2f} us/call")
    return 0


if __name__ == "__main__":
    sys.exit(main())
