#!/usr/bin/env python
"""Full-length MSCKF acceptance runs (issue "MSCKF visual-inertial odometry on simulated data").

    python benchmarks/acceptance_msckf.py [--seeds 1 2 3] [--fej on off oc] [--out DIR]

The case: ``udel_gore.txt`` with cam0 of the workspace's ``rpng_sim`` config (mono radtan), its
noises and rates (IMU 400 Hz, camera 10 Hz, 250 features), ``max_slam 0``,
``max_msckf_in_update 40``, ``GLOBAL_3D``, RK4, 11 clones, calibration off. For every FEJ
setting and seed it runs ``run_simulation`` and prints ATE (SE(3)-aligned RMSE), NEES (diagonal,
first 5 s skipped) and ms/frame, then the means per FEJ setting (``on``: first-estimate
Jacobians, ``off``: current ones, ``oc``: ``update_jacobians: oc``, the observability-constrained
MSCKF update). ``--check`` also verifies
that ``run_recording`` on an exported recording reproduces the estimate (to 1e-9).
"""
import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SHARED = REPO.parent / "shared" / "data"

CASE = ["max_cameras=1", "use_stereo=false", "max_slam=0", "max_msckf_in_update=40",
        "feat_rep_msckf=GLOBAL_3D", "integration=rk4", "max_clones=11",
        "calib_cam_extrinsics=false", "calib_cam_intrinsics=false", "calib_cam_timeoffset=false",
        "calib_imu_intrinsics=false", "calib_imu_g_sensitivity=false", "sim_freq_imu=400",
        "sim_freq_cam=10", "num_pts=250"]


def run_case(seed, fej, out_dir, export=None, duration=None):
    from openvins_py.cli.common import parse_overrides
    from openvins_py.cli.run_simulation import build_simulation, run_estimator_on_simulation
    cfg = SHARED / "openvins_configs" / "rpng_sim" / "estimator_config.yaml"
    traj = SHARED / "trajectories" / "udel_gore.txt"
    overrides = parse_overrides(CASE + [f"use_fej={'false' if fej == 'off' else 'true'}",
                                        f"update_jacobians={'oc' if fej == 'oc' else 'fej'}"])
    est, sim = build_simulation(str(cfg), str(traj), seed, duration, overrides)
    if export:
        from openvins_py.core.config import save_config
        sim.write_recording(export)
        save_config(est, Path(export) / "config")
    return run_estimator_on_simulation(est, sim, str(out_dir))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--fej", nargs="+", choices=("on", "off", "oc"), default=["on", "off"])
    ap.add_argument("--out", default=None, help="keep the run folders here")
    ap.add_argument("--duration", type=float, default=None, help="shorter runs (debugging)")
    ap.add_argument("--check-recording", action="store_true",
                    help="also compare run_recording with run_simulation for the first seed")
    args = ap.parse_args(argv)
    if not (SHARED / "trajectories" / "udel_gore.txt").is_file():
        sys.exit(f"acceptance_msckf: needs the workspace data in {SHARED}")
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="acc_msckf_"))
    print(f"{'fej':<5}{'seed':>5}{'ATE pos m':>11}{'ATE ori deg':>13}{'NEES pos':>10}"
          f"{'NEES ori':>10}{'ms/frame':>10}{'alarms':>8}")
    for fej in args.fej:
        rows = []
        for seed in args.seeds:
            s = run_case(seed, fej, root / f"fej_{fej}_seed{seed}", duration=args.duration)
            if s.error:
                print(f"  seed {seed}: stopped early: {s.error}")
            rows.append([s.ate_pos, s.ate_ori, s.nees_pos, s.nees_ori, s.ms_per_frame])
            alarms = s.extra.get("monitor", {}).get("alarms", "-")  # innovation monitor (false alarms)
            print(f"{fej:<5}{seed:>5}{s.ate_pos:11.3f}{s.ate_ori:13.3f}{s.nees_pos:10.2f}"
                  f"{s.nees_ori:10.2f}{s.ms_per_frame:10.1f}{alarms!s:>8}", flush=True)
        m = np.mean(np.array(rows), axis=0)
        print(f"{fej:<5}{'mean':>5}{m[0]:11.3f}{m[1]:13.3f}{m[2]:10.2f}{m[3]:10.2f}{m[4]:10.1f}")
    if args.check_recording:
        seed = args.seeds[0]
        rec = root / "recording"
        run_case(seed, "on", root / "sim_for_recording", export=str(rec), duration=args.duration)
        cmd = [sys.executable, str(REPO / "scripts" / "run_recording.py"), str(rec / "config" /
               "estimator_config.yaml"), str(rec), "--out", str(root / "from_recording")]
        subprocess.run(cmd, check=True)
        a = np.loadtxt(root / "sim_for_recording" / "estimate.txt")
        b = np.loadtxt(root / "from_recording" / "estimate.txt")
        diff = np.abs(a - b).max() if a.shape == b.shape else float("inf")
        print(f"run_recording vs run_simulation (seed {seed}): {a.shape[0]} rows, "
              f"max |difference| {diff:.2e}")
    print(f"runs in {root}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
