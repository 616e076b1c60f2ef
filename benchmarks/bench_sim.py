#!/usr/bin/env python
"""Speed benchmark of the estimator on a fixed simulated case: ms/frame per component.

    python benchmarks/bench_sim.py [--case rpng_mono|default] [--duration S] [--seed N]
                                   [--set KEY=VALUE ...]

``rpng_mono`` is the MSCKF acceptance case (the workspace's rpng_sim cam0, udel_gore.txt, IMU
400 Hz, camera 10 Hz, 250 features, 11 clones, 40 MSCKF features per update, RK4, FEJ);
``default`` is ``configs/sim_default`` on the shipped ``handheld_walk.txt`` (needs nothing
from outside). The kernels are compiled (or loaded from the cache) in a warm-up run first, so
the figures are steady-state. Prints mean per-component ms/frame, the 99th percentile of the
total, the whole-process wall time per frame and the ATE/NEES line. ``--set`` overrides
config keys after the case's own (e.g. ``--set update_jacobians=oc``).
"""
import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SHARED = REPO.parent / "shared" / "data"

RPNG_MONO = ["max_cameras=1", "use_stereo=false", "max_slam=0", "max_msckf_in_update=40",
             "feat_rep_msckf=GLOBAL_3D", "use_fej=true", "integration=rk4", "max_clones=11",
             "calib_cam_extrinsics=false", "calib_cam_intrinsics=false",
             "calib_cam_timeoffset=false", "calib_imu_intrinsics=false",
             "calib_imu_g_sensitivity=false", "sim_freq_imu=400", "sim_freq_cam=10", "num_pts=250"]


def case_args(case):
    if case == "rpng_mono":
        cfg = SHARED / "openvins_configs" / "rpng_sim" / "estimator_config.yaml"
        traj = SHARED / "trajectories" / "udel_gore.txt"
        if not cfg.is_file() or not traj.is_file():
            sys.exit(f"bench_sim: case rpng_mono needs {cfg} and {traj}")
        return str(cfg), str(traj), RPNG_MONO
    cfg = REPO / "configs" / "sim_default" / "estimator_config.yaml"
    traj = REPO / "data" / "trajectories" / "handheld_walk.txt"
    return str(cfg), str(traj), []


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", choices=("rpng_mono", "default"), default="rpng_mono")
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (default: all)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override after the case's own (repeatable)")
    args = ap.parse_args(argv)

    from openvins_py.cli.run_simulation import build_simulation, run_estimator_on_simulation
    from openvins_py.cli.common import parse_overrides
    from openvins_py.eval.loaders import load_timing
    from openvins_py.eval.timing import timing_stats

    cfg, traj, sets = case_args(args.case)
    overrides = parse_overrides(sets + list(args.set))
    with tempfile.TemporaryDirectory() as tmp:
        # Warm-up: compile or load every kernel once.
        est, sim = build_simulation(cfg, traj, args.seed, 8.0, overrides)
        run_estimator_on_simulation(est, sim, os.path.join(tmp, "warm"))
        wall0 = time.perf_counter()
        est, sim = build_simulation(cfg, traj, args.seed, args.duration, overrides)
        summary = run_estimator_on_simulation(est, sim, os.path.join(tmp, "run"))
        wall = time.perf_counter() - wall0
        timing = load_timing(os.path.join(tmp, "run", "timing.csv"))
        stats = timing_stats(timing)

    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, text=True,
                                capture_output=True).stdout.strip()
    except OSError:
        commit = "?"
    print(f"machine: {platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores, "
          f"python {platform.python_version()}, numpy {np.__version__}; commit {commit}")
    print(f"case {args.case}: {summary.frames} frames, {summary.line()}")
    print(f"{'component':<18}{'mean ms':>9}{'std':>8}{'p99':>8}{'max':>8}")
    for name, s in stats.items():
        print(f"{name:<18}{1e3 * s['mean']:9.3f}{1e3 * s['std']:8.3f}{1e3 * s['p99']:8.3f}"
              f"{1e3 * s['max']:8.3f}")
    print(f"whole run (simulation + estimator + outputs): {wall:.1f} s, "
          f"{1e3 * wall / max(summary.frames, 1):.2f} ms/frame wall")
    return 0


if __name__ == "__main__":
    sys.exit(main())
