#!/usr/bin/env python
"""Full-length SLAM acceptance runs (issue "SLAM features in every representation, ...").

    python benchmarks/acceptance_slam.py CASE [--seeds 1 2 3] [--duration S] [--out DIR]
                                         [--set KEY=VALUE ...]

CASE:

- ``mono``: ``udel_gore.txt`` with cam0 of the workspace's ``rpng_sim`` config, calibration
  off, ``max_slam 50``, ``feat_rep_slam ANCHORED_MSCKF_INVERSE_DEPTH``,
  ``max_msckf_in_update 40``; per seed ATE (SE(3)-aligned RMSE), NEES (first 5 s skipped) and
  ms/frame, then the mean with the acceptance bounds (ATE <= 0.083 m / 0.31 deg, NEES in
  [0.75, 6]).
- ``stereo``: mono, then the same with ``max_cameras 2``, ``use_stereo true``; the check is
  a lower mean ATE than mono (the NEES bounds are the mono case's).
- ``reps``: every representation as the SLAM one (MSCKF ``GLOBAL_3D``) and as the MSCKF one
  (SLAM ``GLOBAL_3D``) on the first seed; ATE relative to the all-``GLOBAL_3D`` run (bound 1.5).
- ``all``: the three cases.

``--start perturbed`` moves each run's start by a draw from the start covariance (the NEES
then also covers the start error; see docs/semireal.md, "The simulated SLAM position NEES").
``--set`` adds config overrides to every run (e.g. ``--set slam_delayed_init=batch``).

Runs go one after the other (the estimator is single threaded).
"""
import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SHARED = REPO.parent / "shared" / "data"

MONO = ["max_cameras=1", "use_stereo=false", "calib_cam_extrinsics=false",
        "calib_cam_intrinsics=false", "calib_cam_timeoffset=false", "calib_imu_intrinsics=false",
        "calib_imu_g_sensitivity=false", "max_slam=50",
        "feat_rep_slam=ANCHORED_MSCKF_INVERSE_DEPTH", "max_msckf_in_update=40"]
STEREO = MONO + ["max_cameras=2", "use_stereo=true"]
REPS = ["GLOBAL_3D", "GLOBAL_FULL_INVERSE_DEPTH", "ANCHORED_3D", "ANCHORED_FULL_INVERSE_DEPTH",
        "ANCHORED_MSCKF_INVERSE_DEPTH", "ANCHORED_INVERSE_DEPTH_SINGLE"]
EXTRA = []   # --set overrides, after every case's own settings
BOUNDS = {"ate_pos": 0.083, "ate_ori": 0.31, "nees": (0.75, 6.0)}
HEADER = (f"{'run':<56}{'seed':>5}{'ATE pos m':>11}{'ATE ori deg':>13}{'NEES pos':>10}"
          f"{'NEES ori':>10}{'ms/frame':>10}{'#SLAM':>7}")


def run_case(settings, seed, out_dir, duration=None, start="truth"):
    """RunSummary of one simulated run with ``--set``-style ``settings``; ``start``
    ``perturbed``: the start is moved by a draw from the start covariance (seed 1000 + seed)."""
    from openvins_py.cli.common import parse_overrides
    from openvins_py.cli.run_simulation import build_simulation, run_estimator_on_simulation
    cfg = SHARED / "openvins_configs" / "rpng_sim" / "estimator_config.yaml"
    traj = SHARED / "trajectories" / "udel_gore.txt"
    est, sim = build_simulation(str(cfg), str(traj), seed, duration,
                                parse_overrides(list(settings) + list(EXTRA)))
    return run_estimator_on_simulation(
        est, sim, str(out_dir), start_error_seed=1000 + seed if start == "perturbed" else None)


def _row(name, seed, s):
    vio = s.extra.get("vio")
    n_slam = len(vio.state.features_SLAM) if vio is not None else -1
    line = (f"{name:<56}{seed:>5}{s.ate_pos:11.3f}{s.ate_ori:13.3f}{s.nees_pos:10.2f}"
            f"{s.nees_ori:10.2f}{s.ms_per_frame:10.1f}{n_slam:>7}")
    if s.error:
        line += f"  STOPPED: {s.error}"
    print(line, flush=True)
    return [s.ate_pos, s.ate_ori, s.nees_pos, s.nees_ori, s.ms_per_frame]


def _mean_line(name, rows):
    m = np.mean(np.array(rows), axis=0)
    print(f"{name:<56}{'mean':>5}{m[0]:11.3f}{m[1]:13.3f}{m[2]:10.2f}{m[3]:10.2f}{m[4]:10.1f}")
    return m


def case_mono(args, root, label="mono", settings=MONO, check=True):
    rows = [_row(label, seed, run_case(settings, seed, root / f"{label}_seed{seed}", args.duration,
                                       args.start))
            for seed in args.seeds]
    m = _mean_line(label, rows)
    if not check:
        return m
    lo, hi = BOUNDS["nees"]
    ok = (m[0] <= BOUNDS["ate_pos"] and m[1] <= BOUNDS["ate_ori"] and lo <= m[2] <= hi
          and lo <= m[3] <= hi)
    print(f"{label}: bounds ATE <= {BOUNDS['ate_pos']} m / {BOUNDS['ate_ori']} deg, NEES in "
          f"[{lo}, {hi}]: {'PASS' if ok else 'FAIL'}")
    return m


def case_stereo(args, root):
    mono = case_mono(args, root)
    stereo = case_mono(args, root, "stereo", STEREO, check=False)
    better = stereo[0] < mono[0]
    print(f"stereo mean ATE {stereo[0]:.3f} m vs mono {mono[0]:.3f} m: "
          f"{'PASS' if better else 'FAIL'} (stereo lower)")


def case_reps(args, root):
    seed = args.seeds[0]
    base = MONO + ["feat_rep_slam=GLOBAL_3D", "feat_rep_msckf=GLOBAL_3D"]
    ref = _row("slam GLOBAL_3D / msckf GLOBAL_3D", seed,
               run_case(base, seed, root / "reps_ref", args.duration))
    results = []
    for role in ("slam", "msckf"):
        other = "msckf" if role == "slam" else "slam"
        for rep in REPS[1:]:
            name = f"{role} {rep} / {other} GLOBAL_3D"
            s = run_case(base + [f"feat_rep_{role}={rep}"], seed, root / f"reps_{role}_{rep}",
                         args.duration)
            r = _row(name, seed, s)
            results.append((name, r[0] / ref[0], not s.error))
    print(f"ATE pos relative to GLOBAL_3D ({ref[0]:.3f} m), bound 1.5:")
    for name, ratio, finished in results:
        ok = finished and ratio <= 1.5
        print(f"  {name:<52}{ratio:6.2f}  {'PASS' if ok else 'FAIL'}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("case", choices=("mono", "stereo", "reps", "all"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--duration", type=float, default=None, help="shorter runs (debugging)")
    ap.add_argument("--out", default=None, help="keep the run folders here")
    ap.add_argument("--start", choices=("truth", "perturbed"), default="truth",
                    help="filter start: the true state (default), or the true state moved by "
                         "a draw from the start covariance (seed 1000 + seed): with the exact "
                         "truth the unobservable position and yaw keep their start variance "
                         "without any error, and the position NEES reads low")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override after every case's own (repeatable)")
    args = ap.parse_args(argv)
    EXTRA[:] = args.set
    if not (SHARED / "trajectories" / "udel_gore.txt").is_file():
        sys.exit(f"acceptance_slam: needs the workspace data in {SHARED}")
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="acc_slam_"))
    print(HEADER)
    if args.case == "mono":  # "all" gets mono through the stereo case
        case_mono(args, root)
    if args.case in ("stereo", "all"):
        case_stereo(args, root)
    if args.case in ("reps", "all"):
        case_reps(args, root)
    print(f"runs in {root}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
