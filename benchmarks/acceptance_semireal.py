#!/usr/bin/env python
"""Semi-real acceptance runs (issue 14: SLAM landmarks on real inertial data).

    python benchmarks/acceptance_semireal.py [--seeds 1 2 3] [--cases ...] [--duration S]
                                             [--jobs N] [--out DIR] [--set KEY=VALUE ...]
                                             [--start truth|perturbed]

For every map seed, two recordings are made with ``scripts/make_semireal.py`` from the
workspace's ``euroc_micro`` (real V1_01 IMU and ground truth from 6 s after its first
ground-truth row, 150 tracks, 1 px noise): one with cam0 (mono cases) and one with cam0+cam1
(stereo cases). Every case runs the shared ``euroc_mav`` config (``run_recording.py``, filter
started from the ground truth at the first IMU reading) with:

==================  ======  =========  =====================
case                cameras max_slam   online calibration
==================  ======  =========  =====================
mono_msckf          1       0          off   (reference)
mono_msckf_calib    1       0          on
mono_slam           1       50         off
mono_slam_calib     1       50         on
stereo_msckf        2       0          off   (reference)
stereo_slam         2       50         off
stereo_slam_calib   2       50         on
==================  ======  =========  =====================

Checks per seed (each recording against its own MSCKF-only, calibration-off run):

- position and orientation NEES of every other case <= 2.0x the reference's (mono cases
  against ``mono_msckf``, stereo ones against ``stereo_msckf``);
- ``mono_slam_calib`` orientation ATE <= 0.65x ``mono_msckf``'s;
- ``stereo_slam`` orientation ATE <= 1.1x ``stereo_msckf``'s.

``--start perturbed`` starts every case of a seed from the same draw of the start covariance
(seed 1000 + map seed, as ``acceptance_slam.py``): from the exact truth, the unobservable global
position and yaw keep their start variance (5 cm, 1 deg) without any error, which makes a
reference whose position covariance is mostly that start variance (the stereo MSCKF) look
conservative; with the draw, the NEES covers the start error too.

``--cases`` picks a subset (a reference is added when a check needs it); ``--duration`` cuts
the recordings (debugging: the bounds are meant for the full length). ``--jobs N`` runs N cases
at a time in worker processes.
"""
import argparse
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SHARED = REPO.parent / "shared" / "data"
EUROC = SHARED / "euroc_micro"
CONFIG = SHARED / "openvins_configs" / "euroc_mav" / "estimator_config.yaml"

CALIB_OFF = ["calib_cam_extrinsics=false", "calib_cam_intrinsics=false",
             "calib_cam_timeoffset=false"]
CALIB_ON = ["calib_cam_extrinsics=true", "calib_cam_intrinsics=true", "calib_cam_timeoffset=true"]
MONO = ["max_cameras=1", "use_stereo=false"]
STEREO = ["max_cameras=2", "use_stereo=true"]
CASES = {   # name: (cameras, settings)
    "mono_msckf": (1, MONO + ["max_slam=0"] + CALIB_OFF),
    "mono_msckf_calib": (1, MONO + ["max_slam=0"] + CALIB_ON),
    "mono_slam": (1, MONO + ["max_slam=50"] + CALIB_OFF),
    "mono_slam_calib": (1, MONO + ["max_slam=50"] + CALIB_ON),
    "stereo_msckf": (2, STEREO + ["max_slam=0"] + CALIB_OFF),
    "stereo_slam": (2, STEREO + ["max_slam=50"] + CALIB_OFF),
    "stereo_slam_calib": (2, STEREO + ["max_slam=50"] + CALIB_ON),
}
NEES_RATIO = 2.0
MONO_ATE_RATIO = 0.65     # mono_slam_calib vs mono_msckf, orientation
STEREO_ATE_RATIO = 1.1    # stereo_slam vs stereo_msckf, orientation


def reference(case):
    return "mono_msckf" if CASES[case][0] == 1 else "stereo_msckf"


def make_recording(seed, cams, out, duration):
    from openvins_py.sim.semireal import SemirealOptions, make_semireal
    opts = SemirealOptions(cams=cams, seed=seed, start=6.0, tracks=150, sigma=1.0)
    if duration:
        opts.duration = float(duration)
    make_semireal(str(EUROC), str(out), opts)
    return out


def run_case(job):
    """``(seed, case, figures dict)`` of one run (worker-process entry point)."""
    seed, case, rec_dir, out_dir, extra, start = job
    from openvins_py.utils.threads import limit_blas_threads
    limit_blas_threads()
    from openvins_py.cli.common import parse_overrides
    from openvins_py.core.config import load_config
    from openvins_py.datasets.recording import load_recording
    from openvins_py.runs.recording_run import prepare_recording_options, run_on_recording
    opts = load_config(str(CONFIG), overrides=parse_overrides(CASES[case][1] + list(extra)))
    rec = load_recording(rec_dir)
    prepare_recording_options(opts, rec, "recording")
    s = run_on_recording(opts, rec, str(out_dir),
                         start_error_seed=1000 + seed if start == "perturbed" else None)
    return seed, case, {"ate_pos": s.ate_pos, "ate_ori": s.ate_ori, "nees_pos": s.nees_pos,
                        "nees_ori": s.nees_ori, "ms": s.ms_per_frame, "error": s.error}


def checks(res):
    """``[(text, ok)]`` of the issue's criteria for one seed's results ``{case: figures}``."""
    out = []
    for case, f in res.items():
        ref = reference(case)
        if case == ref or ref not in res:
            continue
        r = res[ref]
        for key in ("nees_pos", "nees_ori"):
            ratio = f[key] / r[key]
            out.append((f"{case} {key} {f[key]:.2f} / {ref} {r[key]:.2f} = {ratio:.2f} "
                        f"<= {NEES_RATIO}", ratio <= NEES_RATIO and not f["error"]))
    for case, ref, bound in (("mono_slam_calib", "mono_msckf", MONO_ATE_RATIO),
                             ("stereo_slam", "stereo_msckf", STEREO_ATE_RATIO)):
        if case in res and ref in res:
            ratio = res[case]["ate_ori"] / res[ref]["ate_ori"]
            out.append((f"{case} ATE ori {res[case]['ate_ori']:.3f} / {ref} "
                        f"{res[ref]['ate_ori']:.3f} deg = {ratio:.2f} <= {bound}",
                        ratio <= bound and not res[case]["error"]))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--cases", nargs="+", choices=sorted(CASES), default=list(CASES))
    ap.add_argument("--duration", type=float, default=None, help="shorter recordings (debugging)")
    ap.add_argument("--jobs", type=int, default=1, help="cases run at a time")
    ap.add_argument("--out", default=None, help="keep the recordings and run folders here")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="extra config override for every case (e.g. a variant)")
    ap.add_argument("--start", choices=("truth", "perturbed"), default="truth",
                    help="perturbed: every case of a seed starts from the same draw of the start "
                         "covariance (seed 1000 + map seed)")
    args = ap.parse_args(argv)
    if not (EUROC / "mav0").is_dir() or not CONFIG.is_file():
        print(f"acceptance_semireal: needs {EUROC} and {CONFIG}", file=sys.stderr)
        return 2
    cases = list(args.cases)
    for c in list(cases):
        if c != reference(c) and reference(c) not in cases:
            cases.insert(0, reference(c))
    tmp = None
    if args.out:
        root = Path(args.out)
        root.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="acceptance_semireal_")
        root = Path(tmp.name)
    jobs = []
    for seed in args.seeds:
        for cams in sorted({CASES[c][0] for c in cases}):
            rec = root / f"seed{seed}_{'mono' if cams == 1 else 'stereo'}"
            if not (rec / "imu.csv").is_file():
                make_recording(seed, cams, rec, args.duration)
            for c in cases:
                if CASES[c][0] == cams:
                    jobs.append((seed, c, str(rec), str(root / f"run_seed{seed}_{c}"), args.set,
                                 args.start))
    print(f"{'case':<20}{'seed':>5}{'ATE pos m':>11}{'ATE ori deg':>13}{'NEES pos':>10}"
          f"{'NEES ori':>10}{'ms/frame':>10}", flush=True)
    results = {}

    def show(seed, case, f):
        results.setdefault(seed, {})[case] = f
        line = (f"{case:<20}{seed:>5}{f['ate_pos']:11.3f}{f['ate_ori']:13.3f}"
                f"{f['nees_pos']:10.2f}{f['nees_ori']:10.2f}{f['ms']:10.1f}")
        print(line + (f"  STOPPED: {f['error']}" if f["error"] else ""), flush=True)
    if args.jobs > 1:
        with ProcessPoolExecutor(max_workers=args.jobs) as ex:
            for seed, case, f in ex.map(run_case, jobs):
                show(seed, case, f)
    else:
        for job in jobs:
            show(*run_case(job))
    all_ok = True
    for seed in args.seeds:
        print(f"seed {seed}:")
        for text, ok in checks(results.get(seed, {})):
            all_ok &= ok
            print(f"  {text}: {'PASS' if ok else 'FAIL'}")
    print(f"acceptance_semireal: {'PASS' if all_ok else 'FAIL'}"
          + (f" (recordings cut to {args.duration} s)" if args.duration else "")
          + (" (perturbed start)" if args.start == "perturbed" else ""))
    if tmp is not None:
        tmp.cleanup()
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
