#!/usr/bin/env python
"""CPU time per frame of the image pipeline on a EuRoC folder: tracker, database insertion, filter.

    python benchmarks/bench_euroc_cpu.py {mono,stereo} [--data DIR] [--keep DIR]

``run_euroc`` (``configs/euroc_mav``, ground-truth start, one OpenCV thread; ``mono``: cam0 only)
runs twice in one process: a warm-up (kernels compiled or loaded), then the timed run, where the
calling thread's CPU time is summed over ``VioManager.feed_measurement_camera`` (total), the
tracker's ``feed`` and ``FeatureDatabase.update_features`` (the hand-over); the filter is the
total minus both. With one OpenCV thread OpenCV works in the calling thread, so the figures hold
on a loaded machine better than wall times. ``--keep DIR`` keeps the outputs (estimate files to
compare). ``BENCH_REPO=DIR`` measures the checkout at DIR (e.g. a ``git archive`` of the base).
"""
import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(os.environ.get("BENCH_REPO", Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(REPO))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mode", choices=("mono", "stereo"))
    ap.add_argument("--data", default=str(REPO / ".." / "shared" / "data" / "euroc_micro"))
    ap.add_argument("--keep", help="keep the run outputs in this folder")
    args = ap.parse_args(argv)

    from openvins_py.cli.run_euroc import main as run_euroc
    from openvins_py.core.vio_manager import VioManager
    from openvins_py.feat.feature_database import FeatureDatabase
    from openvins_py.track.track_base import TrackBase

    sets = ["--set", "num_opencv_threads=1"]
    if args.mode == "mono":
        sets += ["--set", "max_cameras=1", "--set", "use_stereo=false"]
    out = args.keep or tempfile.mkdtemp(prefix="bench_euroc_cpu_")
    argv = [str(REPO / "configs" / "euroc_mav"), args.data, "--quiet"] + sets
    run_euroc(argv + ["--out", os.path.join(out, "warm")])
    acc = {"total": 0.0, "frames": 0, "track": 0.0, "insert": 0.0}

    def wrap(cls, name, key):
        fn = getattr(cls, name)

        def inner(*a, **k):
            c0 = time.thread_time()
            r = fn(*a, **k)
            acc[key] += time.thread_time() - c0
            if key == "total":
                acc["frames"] += 1
            return r
        setattr(cls, name, inner)

    wrap(VioManager, "feed_measurement_camera", "total")
    wrap(TrackBase, "feed", "track")
    wrap(FeatureDatabase, "update_features", "insert")
    run_euroc(argv + ["--out", os.path.join(out, "run")])
    print(_report(args.mode, acc))
    return 0


def _report(mode, acc):
    n = max(acc["frames"], 1)
    ms = {k: 1e3 * acc[k] / n for k in ("total", "track", "insert")}
    filt = ms["total"] - ms["track"] - ms["insert"]
    return (f"{mode}: {acc['frames']} frames, CPU ms/frame: total {ms['total']:.3f}, tracker "
            f"{ms['track']:.3f}, database insertion {ms['insert']:.3f}, filter {filt:.3f}; "
            f"load {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    sys.exit(main())
