"""Run the estimator on a EuRoC sequence in ASL layout (images + IMU, ground truth if present).

    python scripts/run_euroc.py CONFIG EUROC_DIR [--out DIR] [--start S] [--end S]
                                [--init {groundtruth,auto}] [--set KEY=VALUE ...]
    python scripts/run_euroc.py CONFIG --bag BAG [--gt GROUNDTRUTH] [--imu-topic T]
                                [--cam-topic K=TOPIC ...] [same options]

EUROC_DIR is the sequence folder holding ``mav0/`` (or ``mav0/`` itself). The configured tracker
(``use_klt``: KLT, else ORB) runs on the images at ``track_frequency``; stereo when
``use_stereo`` and ``max_cameras >= 2``. ``--start`` / ``--end`` are seconds after the first
image. ``--init groundtruth`` (default) starts the filter from the ground-truth IMU state at the
first image (biases from the ground-truth columns; the run starts where the ground truth does);
``--init auto`` lets VioManager initialize itself from the measurements.

Writes the run outputs into ``--out`` (estimate.txt in TUM, state files, timing.csv with a
'tracking' column; groundtruth.txt and state_groundtruth.txt when the sequence has ground
truth) and prints ``ATE pos X m ori Y deg | NEES pos A ori B | Z ms/frame`` (ATE after SE(3)
alignment; without ground truth only the frame count and ms/frame).

``--bag`` reads a ROS1 ``.bag`` file or a ROS2 bag folder instead (optional package rosbags:
``pip install rosbags``): IMU from ``--imu-topic`` (default /imu0), camera K from the Kalibr
``rostopic`` of camK (``--cam-topic K=TOPIC`` overrides), times from the header stamps. Bags carry
no ground truth: ``--init groundtruth`` needs ``--gt`` (a EuRoC ``state_groundtruth_estimate0``
csv, its folder or the sequence folder); else use ``--init auto``.
"""
import argparse
import sys
import warnings
from pathlib import Path

from ..runs.dataset_run import (INIT_MODES, EurocRunError, open_euroc, prepare_options,
                                 run_euroc)
from ..runs.writers import clear_config_outputs
from ..core.config import load_config, save_config
from ..datasets.rosbag import DEFAULT_IMU_TOPIC
from .common import add_common_args, parse_overrides, run_cli, setup_logging, start_run_folder, summary_numbers

PROG = "run_euroc"


def _body(argv, report):
    ap = argparse.ArgumentParser(prog="run_euroc.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", help="estimator_config.yaml (Kalibr files beside it), e.g. configs/euroc_mav/")
    ap.add_argument("euroc_dir", nargs="?", help="EuRoC sequence folder (ASL layout: holds mav0/); "
                    "omit with --bag")
    ap.add_argument("--out", default="output/run_euroc", help="output folder of the run")
    ap.add_argument("--start", type=float, help="skip the images before this many seconds after the first")
    ap.add_argument("--end", type=float, help="stop after this many seconds after the first image")
    ap.add_argument("--init", choices=INIT_MODES, default="groundtruth",
                    help="filter start: ground-truth state at the first image, or VioManager's own")
    ap.add_argument("--plots", action="store_true",
                    help="write OUT/plots/ (trajectory vs aligned ground truth, errors with "
                    "3-sigma bounds, component timing)")
    bag = ap.add_argument_group("ROS bag input (instead of EUROC_DIR; needs: pip install rosbags)")
    bag.add_argument("--bag", help="ROS1 .bag file or ROS2 bag folder")
    bag.add_argument("--gt", help="ground truth for the bag: EuRoC state_groundtruth_estimate0 csv "
                     "(or its folder, or the EuRoC sequence folder)")
    bag.add_argument("--imu-topic", help=f"sensor_msgs/Imu topic (default {DEFAULT_IMU_TOPIC})")
    bag.add_argument("--cam-topic", metavar="K=TOPIC", action="append", default=[],
                     help="image topic of camera K (default: camK's Kalibr rostopic); repeatable")
    add_common_args(ap)
    args = ap.parse_args(argv)
    setup_logging(args.verbose)
    config = Path(args.config)
    if config.is_dir():
        config = config / "estimator_config.yaml"
    start_run_folder(report, args.out, args.json)
    ds = None
    try:
        if args.start is not None and args.end is not None and args.end <= args.start:
            raise EurocRunError(f"--end ({args.end}) must be after --start ({args.start})")
        if (args.euroc_dir is None) == (args.bag is None):
            raise EurocRunError("give either EUROC_DIR or --bag BAG")
        if args.bag is None and (args.gt or args.imu_topic or args.cam_topic):
            raise EurocRunError("--gt, --imu-topic and --cam-topic go with --bag")
        opts = load_config(config, overrides=parse_overrides(args.set))
        clear_config_outputs(opts)   # the files the config names, like --out's
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            ds = open_euroc(args.euroc_dir, opts) if args.bag is None else open_bag(args, opts)
        for w in caught:
            print(f"run_euroc: warning: {w.message}", file=sys.stderr)
        save_config(opts, Path(args.out) / "config")
        opts = prepare_options(opts)
        summary = run_euroc(opts, ds, args.out, args.start, args.end, args.init, quiet=args.quiet)
    finally:
        if args.bag is not None and ds is not None:
            ds.close()
    report.summary = summary_numbers(summary)
    comps = summary.extra.get("ms_components", {})
    track_ms = comps.get("tracking", float("nan"))
    if summary.extra.get("has_groundtruth") and summary.frames >= 3:
        print(summary.line())
    elif summary.frames:
        print(f"{summary.frames} frames | {summary.ms_per_frame:.1f} ms/frame")
    mode = ("stereo" if summary.extra["stereo"] else
            "mono" if summary.extra["cameras"] == 1 else "mono per camera")
    if summary.frames:
        print(f"{summary.frames} frames ({summary.extra['tracker']}, {mode}, "
              f"{summary.extra['cameras']} camera(s)): "
              f"tracking {track_ms:.1f} + filter {summary.ms_per_frame - track_ms:.1f} ms/frame "
              f"(image reading {summary.extra['image_read_ms']:.1f} ms/frame not counted) -> {args.out}")
    if args.plots and summary.frames:
        from ..runs.plots import write_run_plots
        paths = write_run_plots(args.out)
        print(f"{len(paths)} plots -> {Path(args.out) / 'plots'}")
    if summary.error:
        print(f"run_euroc: stopped early: {summary.error} (outputs up to then are in {args.out})",
              file=sys.stderr)
        return 1
    return 0


def main(argv=None):
    """Exit status as run_simulation: 0, 1 (stopped at an error), 2 (bad input), 130 / 143."""
    return run_cli(PROG, _body, argv)


def open_bag(args, opts):
    """The :class:`RosbagDataset` of ``--bag`` with the cameras ``opts`` uses (topics from the
    config, sizes checked against it) and the ``--gt`` ground truth."""
    from ..runs.dataset_run import num_used_cameras, open_bag as open_bag_dataset
    from ..datasets.rosbag import camera_topics
    cams = opts.cameras[:num_used_cameras(opts)]
    cam_topics = None
    if args.cam_topic:
        cam_topics = camera_topics(cams)
        for item in args.cam_topic:
            key, sep, topic = item.partition("=")
            if not sep or not key.strip().isdigit() or int(key) not in cam_topics or not topic.strip():
                raise EurocRunError(f"--cam-topic expects K=TOPIC with K in {sorted(cam_topics)}, "
                                    f"got {item!r}")
            cam_topics[int(key)] = topic.strip()
    ds = open_bag_dataset(args.bag, opts, args.gt, args.imu_topic or DEFAULT_IMU_TOPIC, cam_topics)
    if ds.groundtruth is None and args.init == "groundtruth":
        ds.close()
        raise EurocRunError(f"{args.bag}: a bag has no ground truth: --init groundtruth needs "
                            "--gt FILE (EuRoC state_groundtruth_estimate0 csv); or use --init auto")
    return ds


if __name__ == "__main__":
    sys.exit(main())
