#!/usr/bin/env python
"""CPU time per frame of the real-image pipeline (tracking + filter), for A/B on a loaded machine.

    python benchmarks/bench_camera_cpu.py [--data DIR] [--mono] [--threads T] [--repeat R]
                                          [--set KEY=VALUE ...]

Runs ``run_euroc`` (``configs/euroc_mav``, ground-truth start) on a EuRoC folder and sums the
calling thread's CPU time (``time.thread_time``) over every ``VioManager.feed_measurement_camera``
call (tracking + filter update of one image time) and, inside it, over the tracker's ``feed``
(tracking only). With ``--threads 1`` (the default here; ``num_opencv_threads``) OpenCV runs in
the calling thread, so its work is in these figures; with more threads the workers' time is
missing. A warm-up pass (kernels compiled or loaded) runs first; the first frame of each pass
(first update, imports) is dropped. Prints per pass the medians of tracking, filter (the rest)
and total CPU ms/frame, the wall-time medians of the same calls, the load average and the ATE.
"""
import argparse
import os
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from openvins_py.core.config import load_config
from openvins_py.core.vio_manager import VioManager
from openvins_py.runs import dataset_run
from openvins_py.track.track_base import TrackBase

REPO = Path(__file__).resolve().parents[1]


def one_pass(data, over, out):
    cpu_total, cpu_track, wall_total = [], [], []
    feed_cam, feed_trk = VioManager.feed_measurement_camera, TrackBase.feed

    def timed_cam(self, *a, **k):
        c0, w0 = time.thread_time(), time.perf_counter()
        r = feed_cam(self, *a, **k)
        cpu_total.append(time.thread_time() - c0)
        wall_total.append(time.perf_counter() - w0)
        return r

    def timed_trk(self, *a, **k):
        c0 = time.thread_time()
        r = feed_trk(self, *a, **k)
        cpu_track.append(time.thread_time() - c0)
        return r

    VioManager.feed_measurement_camera, TrackBase.feed = timed_cam, timed_trk
    try:
        opts = dataset_run.prepare_options(load_config(REPO / "configs/euroc_mav/estimator_config.yaml",
                                                       overrides=over))
        summary = dataset_run.run_euroc(opts, dataset_run.open_euroc(data, opts), str(out), init="groundtruth")
    finally:
        VioManager.feed_measurement_camera, TrackBase.feed = feed_cam, feed_trk
    tot, trk = 1e3 * np.array(cpu_total[1:]), 1e3 * np.array(cpu_track[1:len(cpu_total)])
    return tot, trk, 1e3 * np.array(wall_total[1:]), summary


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "euroc_micro"))
    ap.add_argument("--mono", action="store_true", help="cam0 only (max_cameras=1)")
    ap.add_argument("--threads", type=int, default=1, help="num_opencv_threads (default 1)")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    over = {"num_opencv_threads": args.threads}
    if args.mono:
        over["max_cameras"] = 1
    for kv in args.set:
        k, v = kv.split("=", 1)
        import yaml
        over[k] = yaml.safe_load(v)
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for r in range(args.repeat + 1):      # pass 0: warm-up
            tot, trk, wall, s = one_pass(args.data, over, Path(tmp) / f"p{r}")
            if not r:
                continue
            print(f"pass {r}: CPU ms/frame median total {np.median(tot):.2f} = tracking "
                  f"{np.median(trk):.2f} + filter {np.median(tot - trk):.2f} (mean total {tot.mean():.2f}) | "
                  f"wall median {np.median(wall):.2f} | load {os.getloadavg()[0]:.1f} | {len(tot) + 1} frames "
                  f"| ATE pos {s.ate_pos:.4f} m ori {s.ate_ori:.3f} deg")


if __name__ == "__main__":
    main()
