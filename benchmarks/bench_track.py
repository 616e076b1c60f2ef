#!/usr/bin/env python
"""Speed and quality of the visual front-end on the EuRoC snippet (95 stereo frames, 752x480).

    .venv/bin/python benchmarks/bench_track.py [--data DIR] [--frames N] [--num-pts N] [--repeat R]
                                               [--threads T] [--klt-only] [--profile]

For TrackKLT and TrackDescriptor, mono (cam0) and stereo (cam0+cam1): ms/frame (images are
loaded beforehand; the first frame and the kernel compilation are excluded: a warm-up pass
runs first), features per frame, median track length, share of left features with a stereo
partner, and the per-frame continuation rate (features also seen in the previous frame).
``med``: the median ms/frame of the reported pass (on a shared machine the median is the figure
to compare; the mean carries the preemptions). ``--threads``: OpenCV threads
(``num_opencv_threads``; default 4 as configs/euroc_mav). ``--profile``: cProfile of one pass
per case, the top entries by own time. ``--cpu``: process CPU time instead of wall time (with
``--threads 1`` OpenCV works in the calling thread: the figure to compare on a loaded
machine). ``--set KEY=VALUE``: a ``TrackerOptions`` field (e.g. ``detect_min_missing=20``).
"""
import argparse
import os
import platform
import time
import warnings
from pathlib import Path

import numpy as np

from openvins_py.datasets.euroc import EurocDataset
from openvins_py.track import TrackDescriptor, TrackerOptions, TrackKLT

REPO = Path(__file__).resolve().parents[1]


def run(cls, cams, frames, stereo, num_pts, threads=4, clock=time.perf_counter, extra=None):
    tr = cls(cams, TrackerOptions(num_pts=num_pts, num_opencv_threads=threads, **(extra or {})))
    per_frame, dts = [], []
    for k, (t, a, b) in enumerate(frames):
        t0 = clock()
        if stereo:
            tr.feed_stereo(t, a, b, 0, 1)
        else:
            tr.feed_monocular(t, a, 0)
        dts.append(clock() - t0)
        per_frame.append(tr.get_last_obs())
    return np.array(dts[1:]), per_frame


def stats(per_frame, stereo):
    lengths = {}
    for obs in per_frame:
        for fid in obs[0][0].tolist():
            lengths[fid] = lengths.get(fid, 0) + 1
    counts = [obs[0][0].size for obs in per_frame]
    cont = [np.isin(per_frame[k][0][0], per_frame[k - 1][0][0]).mean() for k in range(1, len(per_frame))]
    pairs = [np.isin(o[0][0], o[1][0]).mean() for o in per_frame] if stereo else [float("nan")]
    alive_last = [lengths[f] for f in per_frame[-1][0][0].tolist()]
    return (np.mean(counts), np.median(list(lengths.values())), np.median(alive_last),
            np.mean(cont), np.mean(pairs))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "euroc_micro"))
    ap.add_argument("--frames", type=int, default=95)
    ap.add_argument("--num-pts", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=3, help="timed passes (the best is reported)")
    ap.add_argument("--threads", type=int, default=4, help="OpenCV threads (num_opencv_threads)")
    ap.add_argument("--klt-only", action="store_true", help="TrackKLT only (the euroc_mav front-end)")
    ap.add_argument("--profile", action="store_true", help="print a cProfile of one pass per case")
    ap.add_argument("--cpu", action="store_true", help="process CPU time instead of wall time")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="TrackerOptions field (int, float or string value)")
    args = ap.parse_args()
    extra = {}
    for kv in args.set:
        k, v = kv.split("=", 1)
        for conv in (int, float, str):
            try:
                extra[k] = conv(v)
                break
            except ValueError:
                pass
    clock = time.process_time if args.cpu else time.perf_counter
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = EurocDataset(args.data)
    cams = {c: ds.make_camera(c) for c in (0, 1)}
    t, i0, i1 = ds.stereo_pairs()
    n = min(args.frames, t.size)
    frames = [(t[k] * 1e-9, ds.load_image(0, i0[k]), ds.load_image(1, i1[k])) for k in range(n)]
    print(f"# {platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"{n} frames, num_pts={args.num_pts}, {'CPU' if args.cpu else 'wall'} time, load "
          f"{os.getloadavg()[0]:.1f}{', ' + str(extra) if extra else ''}")
    print(f"{'tracker':<16}{'mode':<8}{'ms/frame':>9}{'med':>7}{'p90':>7}{'feats':>7}{'len_med':>8}"
          f"{'len_last':>9}{'cont':>6}{'stereo':>7}")
    for cls in ((TrackKLT,) if args.klt_only else (TrackKLT, TrackDescriptor)):
        for stereo in (False, True):
            run(cls, cams, frames[:3], stereo, args.num_pts, args.threads, clock, extra)   # warm-up
            if args.profile:
                import cProfile
                import pstats
                pr = cProfile.Profile()
                pr.enable()
                run(cls, cams, frames, stereo, args.num_pts, args.threads, clock, extra)
                pr.disable()
                print(f"# profile {cls.__name__} {'stereo' if stereo else 'mono'}")
                pstats.Stats(pr).sort_stats("tottime").print_stats(8)
            best = None
            for _ in range(args.repeat):
                dts, per_frame = run(cls, cams, frames, stereo, args.num_pts, args.threads, clock, extra)
                if best is None or dts.mean() < best[0].mean():
                    best = (dts, per_frame)
            dts, per_frame = best
            c, lm, ll, cont, pairs = stats(per_frame, stereo)
            print(f"{cls.__name__:<16}{'stereo' if stereo else 'mono':<8}{1e3 * dts.mean():9.2f}"
                  f"{1e3 * np.median(dts):7.2f}"
                  f"{1e3 * np.percentile(dts, 90):7.2f}{c:7.1f}{lm:8.1f}{ll:9.1f}{cont:6.2f}{pairs:7.2f}")


if __name__ == "__main__":
    main()
