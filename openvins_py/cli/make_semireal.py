"""Make a semi-real recording: the real IMU and ground truth of an ASL (EuRoC) folder with
simulated feature tracks (see ``openvins_py/sim/semireal.py`` and docs/semireal.md).

    python scripts/make_semireal.py EUROC_DIR --out DIR [--cams N] [--start S] [--seed N]
                                    [--tracks N] [--sigma PX] [--duration S] [--calib KALIBR]

The result is read by ``run_recording.py CONFIG DIR`` (the filter starts from the ground truth
at the first IMU reading of the recording).
"""
import argparse
import math
import sys

from ..datasets.euroc import EurocError
from ..datasets.recording import RecordingError, parse_calibration_yaml
from ..sim.semireal import SemirealError, SemirealOptions, make_semireal


def main(argv=None):
    ap = argparse.ArgumentParser(prog="make_semireal.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("euroc_dir", help="ASL sequence folder (holding mav0/) or mav0/ itself")
    ap.add_argument("--out", required=True, help="recording folder to write")
    ap.add_argument("--cams", type=int, default=1, help="number of cameras (default 1)")
    ap.add_argument("--start", type=float, default=6.0,
                    help="start [s] after the first ground-truth row (default 6)")
    ap.add_argument("--duration", type=float, default=math.inf,
                    help="length [s] (default: to the end of the ground truth)")
    ap.add_argument("--seed", type=int, default=1, help="map and pixel-noise seed (default 1)")
    ap.add_argument("--tracks", type=int, default=150,
                    help="active tracks wanted in cam0 per frame (default 150)")
    ap.add_argument("--sigma", type=float, default=1.0, help="pixel noise [px] (default 1)")
    ap.add_argument("--calib", help="Kalibr imucam chain to use instead of the camK/sensor.yaml "
                                    "files (e.g. openvins_configs/euroc_mav/kalibr_imucam_chain.yaml)")
    args = ap.parse_args(argv)
    opts = SemirealOptions(cams=args.cams, start=args.start, duration=args.duration,
                           seed=args.seed, tracks=args.tracks, sigma=args.sigma)
    try:
        calib = parse_calibration_yaml(args.calib) if args.calib else None
        info = make_semireal(args.euroc_dir, args.out, opts, calib)
    except (SemirealError, EurocError, RecordingError, OSError) as exc:
        print(f"make_semireal: {exc}", file=sys.stderr)
        return 2
    print(f"make_semireal: {info['num_frames']} frames, {info['num_tracks']} tracks "
          f"(mean {info['mean_active_tracks_cam0']:.1f} active in cam0, mean length "
          f"{info['mean_track_length_cam0']:.1f} frames), {info['num_cameras']} camera(s), "
          f"{info['end_time'] - info['start_time']:.1f} s -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
