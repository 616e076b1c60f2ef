#!/usr/bin/env python
"""Filter cost on real tracks: the camera path against the same tracks fed as tracks.

    python benchmarks/bench_realtracks.py [--data DIR] [--mono] [--repeat R]

Runs ``run_euroc`` (``configs/euroc_mav``, ground-truth start) on the EuRoC folder through
``VioManager.feed_measurement_camera`` while recording the tracker's observations of every
frame, then replays exactly those tracks with the same IMU through ``feed_measurement_simulation``
(the path of simulated and recorded tracks). Prints the median per-frame filter time (total
minus tracking) of both and whether the two estimates are identical (they must be: the same
tracks, the same filter). Alternating passes; medians over the passes.
"""
import argparse
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from openvins_py.core.config import load_config
from openvins_py.core.vio_manager import VioManager
from openvins_py.runs import dataset_run
from openvins_py.runs.run_loop import run_stream
from openvins_py.runs.streams import merge_stream

REPO = Path(__file__).resolve().parents[1]


def _filter_ms(out, components=False):
    with open(out / "timing.csv") as f:
        head = f.readline().strip().split(",")
    v = np.loadtxt(out / "timing.csv", delimiter=",", skiprows=1, ndmin=2)
    if components:
        return {n: round(1e3 * float(np.median(v[:, i])), 3) for i, n in enumerate(head)
                if 0 < i < len(head) - 1 and np.any(v[:, i] > 0)}
    return 1e3 * np.median(v[:, -1] - v[:, head.index("tracking")])


def camera_pass(data, opts_over, out):
    opts = dataset_run.prepare_options(load_config(REPO / "configs/euroc_mav/estimator_config.yaml",
                                                   overrides=opts_over))
    ds = dataset_run.open_euroc(data, opts)
    frames_obs = []
    orig = VioManager._feed_observations

    def recording(self, t, obs, t0):
        frames_obs.append((t, {c: (i.copy(), u.copy()) for c, (i, u, _) in obs.items()}))
        return orig(self, t, obs, t0)
    VioManager._feed_observations = recording
    try:
        s = dataset_run.run_euroc(opts, ds, str(out), init="groundtruth")
    finally:
        VioManager._feed_observations = orig
    return s, frames_obs, ds, opts


def track_pass(ds, opts_over, frames_obs, out):
    opts = dataset_run.prepare_options(load_config(REPO / "configs/euroc_mav/estimator_config.yaml",
                                                   overrides=opts_over))
    states = dataset_run.euroc_truth(ds)
    gt_fn = dataset_run.truth_function(states)
    ncam = len(opts.cameras)

    def frames():
        for t, obs in frames_obs:
            yield t, list(range(ncam)), [np.column_stack([obs[c][0].astype(np.float64), obs[c][1]])
                                         if c in obs else np.zeros((0, 3)) for c in range(ncam)]
    t_first, t_last = frames_obs[0][0], frames_obs[-1][0]
    imu = ds.imu_between(t_first - dataset_run.IMU_MARGIN_S, t_last + dataset_run.IMU_MARGIN_S)
    stream = merge_stream(imu[:, 0], imu[:, 1:4], imu[:, 4:7], frames(), opts.calib_camimu_dt)
    return run_stream(opts, stream, gt_fn, (opts.calib_camimu_dt, [c.copy() for c in opts.cameras]),
                      str(out), init_state=gt_fn(t_first + opts.calib_camimu_dt))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "euroc_micro"))
    ap.add_argument("--mono", action="store_true")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--threads", type=int, help="num_opencv_threads (default: the config's, 4)")
    args = ap.parse_args()
    over = {"max_cameras": 1} if args.mono else {}
    if args.threads is not None:
        over["num_opencv_threads"] = args.threads
    cam_ms, trk_ms = [], []
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tmp = Path(tmp)
        for r in range(args.repeat + 1):          # pass 0: warm-up (Numba cache, imports)
            a, b = tmp / f"cam{r}", tmp / f"trk{r}"
            _, frames_obs, ds, _ = camera_pass(args.data, over, a)
            track_pass(ds, over, frames_obs, b)
            same = np.array_equal(np.loadtxt(a / "state_estimate.txt"), np.loadtxt(b / "state_estimate.txt"))
            if r:
                cam_ms.append(_filter_ms(a))
                trk_ms.append(_filter_ms(b))
            print(f"pass {r}: filter ms/frame (median) camera path {_filter_ms(a):.2f}, tracks path "
                  f"{_filter_ms(b):.2f}; estimates identical: {same}")
            print(f"  components camera path {_filter_ms(a, True)}\n  components tracks path {_filter_ms(b, True)}")
    print(f"{'mono' if args.mono else 'stereo'}: camera path {np.median(cam_ms):.2f} ms, tracks path "
          f"{np.median(trk_ms):.2f} ms (median over {args.repeat} passes) at {time.strftime('%H:%M')}")


if __name__ == "__main__":
    main()
