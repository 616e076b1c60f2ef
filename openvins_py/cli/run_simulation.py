"""Simulate a config's trajectory and run the estimator on it (or export a recording).

    python scripts/run_simulation.py CONFIG [--traj FILE] [--seed N] [--out DIR]
                                     [--duration S] [--export DIR] [--set KEY=VALUE ...]
                                     [--init {groundtruth,static,dynamic,oracle}]

Writes the run outputs into ``--out`` (see README "Outputs") and prints one summary line
``ATE pos X m ori Y deg | NEES pos A ori B | Z ms/frame``. ``--seed`` replaces
``sim_seed_measurements`` (IMU and pixel noise; the map and the calibration perturbation keep
their own seeds). ``--export DIR`` also writes the measurement recording; with ``--no-estimate``
only the recording is written.

``--init`` chooses how the filter starts: ``groundtruth`` (the true state at the first IMU
reading), ``static`` (the static initializer: the platform at rest, then a jerk; use
``--set sim_distance_threshold=0`` to keep a stationary start of the trajectory) or ``dynamic``
(the dynamic initializer while moving, OpenVINS's choice of static/dynamic from the image
disparity) or ``oracle`` (the config's initializer picks the hand-over time and covariance,
the filter starts from the true state there: the filter's behaviour after a cold start without
the initializer's error). Default: ``dynamic`` if the config's ``init_dyn_use`` is true, else
``static``. The outputs begin at the first initialized image.
"""
import argparse
import logging
import sys
from pathlib import Path

from ..core.config import ConfigError, save_config
from ..runs.simulation_run import INIT_MODES, build_simulation, run_estimator_on_simulation  # noqa: F401
from .common import add_common_args, parse_overrides, run_cli, setup_logging, start_run_folder, summary_numbers

log = logging.getLogger("openvins_py")
PROG = "run_simulation"


def _body(argv, report):
    ap = argparse.ArgumentParser(prog="run_simulation.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", help="estimator_config.yaml (Kalibr files beside it)")
    ap.add_argument("--traj", help="trajectory file (TUM layout); replaces sim_traj_path")
    ap.add_argument("--seed", type=int, help="measurement seed; replaces sim_seed_measurements")
    ap.add_argument("--duration", type=float, help="simulate only this many seconds")
    ap.add_argument("--out", default="output/run_simulation", help="output folder of the run")
    ap.add_argument("--export", help="also write the measurement recording into this folder")
    ap.add_argument("--no-estimate", action="store_true", help="only export the recording")
    ap.add_argument("--init", choices=INIT_MODES, default=None,
                    help="how the filter starts (default: dynamic if init_dyn_use, else static; "
                         "oracle: the initializer's time and covariance, the true state)")
    add_common_args(ap)
    args = ap.parse_args(argv)
    setup_logging(args.verbose)
    report.json = args.json
    if not args.no_estimate:
        start_run_folder(report, args.out, args.json)
    est_opts, sim = build_simulation(args.config, args.traj, args.seed, args.duration,
                                     parse_overrides(args.set), clear_outputs=not args.no_estimate)
    if est_opts.tracker.use_aruco and not args.no_estimate:
        raise ConfigError("use_aruco: ArUco tags need images (render a sequence with "
                          "sim_render_aruco_tags and run run_euroc.py on it); the simulator gives "
                          "feature tracks only")
    if args.export:
        sim.write_recording(args.export, info={"config": str(Path(args.config).resolve())})
        save_config(est_opts, Path(args.export) / "config")
        print(f"recording: {sim.num_imu} IMU readings, {sim.num_frames} frames x "
              f"{sim.num_cameras} camera(s) -> {args.export}")
    if args.no_estimate:
        return 0
    init = args.init or ("dynamic" if est_opts.init.init_dyn_use else "static")
    if init in ("static", "dynamic"):  # the saved config says which initializer ran
        est_opts.init.init_dyn_use = init == "dynamic"
    save_config(est_opts, Path(args.out) / "config")
    summary = run_estimator_on_simulation(est_opts, sim, args.out, init=init, quiet=args.quiet)
    report.summary = summary_numbers(summary)
    if summary.frames == 0 and init != "groundtruth":
        print(f"run_simulation: the {init} initializer never initialized (see the "
              f"'initialization waiting' log lines)", file=sys.stderr)
    print(summary.line())
    if summary.error:
        print(f"run_simulation: stopped early: {summary.error} (outputs up to then are in "
              f"{args.out})", file=sys.stderr)
        return 1
    return 0


def main(argv=None):
    """Exit status: 0 done, 1 the run stopped at an error (outputs up to then kept), 2 bad input,
    130 / 143 interrupted by SIGINT / SIGTERM. ``<out>/summary.json`` and ``--json`` are written
    on every exit path (with ``status`` and ``error``)."""
    return run_cli(PROG, _body, argv)


if __name__ == "__main__":
    sys.exit(main())
