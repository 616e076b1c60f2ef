"""Run the estimator on a measurement recording (the simulator's export, or tracks from your
own front-end in the same layout).

    python scripts/run_recording.py CONFIG RECORDING_DIR [--out DIR] [--set KEY=VALUE ...]

The estimator starts from the recording's calibration_perturbed.yaml (its initial guess) unless
``--calib config`` is given, which keeps the camera calibration of CONFIG. The filter is started
from the recording's first ground-truth state.
"""
import argparse
import sys
from pathlib import Path

from ..core.config import load_config, save_config
from ..datasets.recording import load_recording
from ..runs.recording_run import CALIB_SOURCES, prepare_recording_options, run_on_recording
from ..runs.writers import clear_config_outputs
from .common import add_common_args, parse_overrides, run_cli, setup_logging, start_run_folder, summary_numbers

PROG = "run_recording"


def _body(argv, report):
    ap = argparse.ArgumentParser(prog="run_recording.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", help="estimator_config.yaml (Kalibr files beside it)")
    ap.add_argument("recording", help="recording folder (imu.csv, tracks_camK.csv, ...)")
    ap.add_argument("--out", default="output/run_recording", help="output folder of the run")
    ap.add_argument("--calib", choices=CALIB_SOURCES, default="recording",
                    help="initial camera calibration: the recording's perturbed one, or CONFIG's")
    add_common_args(ap)
    args = ap.parse_args(argv)
    setup_logging(args.verbose)
    start_run_folder(report, args.out, args.json)
    opts = load_config(args.config, overrides=parse_overrides(args.set))
    clear_config_outputs(opts)   # the files the config names, like --out's
    rec = load_recording(args.recording, imu_max_gyro=opts.imu_max_gyro, imu_max_accel=opts.imu_max_accel,
                         imu_max_gap=opts.state.imu_max_gap)
    prepare_recording_options(opts, rec, args.calib)
    save_config(opts, Path(args.out) / "config")
    summary = run_on_recording(opts, rec, args.out, quiet=args.quiet)
    report.summary = summary_numbers(summary)
    print(summary.line())
    if summary.error:
        print(f"run_recording: stopped early: {summary.error}", file=sys.stderr)
        return 1
    return 0


def main(argv=None):
    """Exit status as run_simulation: 0, 1 (stopped at an error), 2 (bad input), 130 / 143."""
    return run_cli(PROG, _body, argv)


if __name__ == "__main__":
    sys.exit(main())
