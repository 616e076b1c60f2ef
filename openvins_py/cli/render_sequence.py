"""Render a photometric image sequence of a config's trajectory as a EuRoC ASL folder.

    python scripts/render_sequence.py CONFIG [--traj FILE] [--seed N] [--duration S] --out DIR
                                      [--set KEY=VALUE ...]

Writes ``DIR/mav0/`` exactly like a EuRoC sequence: ``camK/data/<ns>.png`` + ``data.csv`` +
``sensor.yaml`` for each of the config's ``max_cameras`` cameras (true calibration),
``imu0/data.csv`` + ``sensor.yaml`` (the config's noises), ``state_groundtruth_estimate0/data.csv``
(EuRoC columns, IMU frame, at the IMU times) and ``body.yaml``; beside ``mav0/`` the true
calibration as Kalibr files (``kalibr_imu_chain.yaml``, ``kalibr_imucam_chain.yaml``) with an
``estimator_config.yaml`` naming them, ``aruco_tags.csv`` (true tag corners, with
``sim_render_aruco_tags``), ``scene.json`` and ``render_info.json``.

The IMU readings, image times and ground truth come from the same spline and IMU simulator as
``run_simulation.py``: with the same CONFIG, ``--traj``, ``--seed`` and ``--duration`` the IMU
readings are identical. Rates: ``sim_freq_cam`` / ``sim_freq_imu``. ``--seed`` replaces
``sim_seed_measurements`` (IMU noise and image noise); the scene has its own ``sim_render_seed``.
A DIR holding an earlier rendering is cleared first; any other non-empty DIR is refused.
"""
import argparse
import copy
import sys
from pathlib import Path

from ..core.config import ConfigError, save_config, sync_shared_options
from ..runs.simulation_run import build_simulation
from ..sim.render import RenderError, Renderer, prepare_output, write_asl
from ..sim.simulator import SimulationError
from ..sim.trajectory import TrajectoryError
from ..runs.progress import Progress
from .common import (add_debug_arg, add_quiet_arg, add_set_arg, input_error_types,
                     parse_overrides, setup_logging)
from ..utils.cli_guard import run_guarded


def _body(argv):
    ap = argparse.ArgumentParser(prog="render_sequence.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", help="estimator_config.yaml (Kalibr files beside it) or its folder")
    ap.add_argument("--traj", help="trajectory file (TUM layout); replaces sim_traj_path")
    ap.add_argument("--seed", type=int, help="measurement seed; replaces sim_seed_measurements")
    ap.add_argument("--duration", type=float, help="render only this many seconds")
    ap.add_argument("--out", required=True, help="output folder (the sequence folder holding mav0/)")
    add_set_arg(ap)
    add_quiet_arg(ap)
    add_debug_arg(ap)
    args = ap.parse_args(argv)
    setup_logging(False)
    config = Path(args.config)
    if config.is_dir():
        config = config / "estimator_config.yaml"
    try:
        if args.duration is not None and not args.duration > 0:
            raise RenderError(f"--duration must be positive, got {args.duration}")
        if args.traj is not None and not Path(args.traj).is_file():
            raise RenderError(f"--traj: trajectory file not found: {args.traj}")
        if not config.is_file():
            raise RenderError(f"config not found: {config}")
        try:
            overrides = parse_overrides(args.set)
        except SystemExit as exc:
            raise RenderError(str(exc)) from None
        out = Path(args.out)
        # Check the output before the (long) set-up, then clear it.
        if out.exists() and not out.is_dir():
            raise RenderError(f"--out {out}: exists and is not a folder")
        est_opts, sim = build_simulation(config, args.traj, args.seed, args.duration, overrides)
        renderer = Renderer(sim)
        prepare_output(out)
    except (ConfigError, SimulationError, TrajectoryError, RenderError, FileNotFoundError) as exc:
        print(f"render_sequence: {exc}", file=sys.stderr)
        return 2
    # The true calibration beside mav0/ (a config that run_euroc.py reads directly).
    true_opts = copy.deepcopy(est_opts)
    true_opts.cameras = [c.copy() for c in sim.true_cameras]
    true_opts.max_cameras = len(sim.true_cameras)
    true_opts.calib_camimu_dt = sim.true_calib_dt
    sync_shared_options(true_opts)
    save_config(true_opts, out)
    bar = Progress(sim.num_frames, desc="render_sequence", unit="frame", quiet=args.quiet)
    meta = write_asl(renderer, out, info={"config": str(config.resolve()),
                     # the arguments this rendering was made with (also when called in process)
                     "command": [sys.argv[0]] + list(sys.argv[1:] if argv is None else argv)},
                     progress=lambda k, n: bar.update(1))
    bar.close()
    print(f"{meta['frames']} frames x {meta['cameras']} camera(s), {meta['imu_readings']} IMU readings "
          f"-> {out / 'mav0'} | render {meta['ms_per_image_render']:.1f} + noise "
          f"{meta['ms_per_image_noise']:.1f} + png {meta['ms_per_image_png']:.1f} ms/image "
          f"(CPU {meta['cpu_ms_per_image']:.1f} ms/image)")
    return 0


def main(argv=None):
    """Exit status: 0, 2 (bad input), 130 / 143 (interrupted); ``--debug`` shows tracebacks."""
    return run_guarded("render_sequence", _body, argv, input_error_types())


if __name__ == "__main__":
    sys.exit(main())
