#!/usr/bin/env python
"""Interleaved A/B of TrackKLT: a base checkout against this one, frame by frame in one process.

    python benchmarks/bench_track_ab.py --base DIR [--data DIR] [--stereo] [--repeat R]
                                        [--set KEY=VALUE ...]

``--base``: the root of an untouched copy of the repository (e.g. ``git archive COMMIT | tar
-x -C DIR``). Its ``openvins_py`` is copied to a temporary package ``ovbase`` (the name
replaced in its sources) so both versions load in this process. Every frame is fed to both
trackers, in alternating order, and each call's process CPU time is taken (one OpenCV thread:
OpenCV works in the calling thread): swings of a shared machine's load hit both alike, which
back-to-back runs of separate processes do not. Both trackers update their own feature
database (cleaned to the last 0.6 s), as in the pipeline. Prints, per timed pass (a warm-up
pass compiles the kernels first), the median and mean CPU ms/frame of both, their ratio and
the median of the per-frame differences, and whether every frame's ids, uv and uv_norm agree.
"""
import argparse
import os
import re
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def load_base(base_root, tmp):
    """Import the base checkout's package as ``ovbase`` (a renamed copy in ``tmp``)."""
    src = Path(base_root) / "openvins_py"
    if not src.is_dir():
        raise SystemExit(f"bench_track_ab: no openvins_py/ under {base_root}")
    dst = Path(tmp) / "ovbase"
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__"))
    for py in dst.rglob("*.py"):
        py.write_text(re.sub(r"\bopenvins_py\b", "ovbase", py.read_text()))
    sys.path.insert(0, str(tmp))
    import ovbase.datasets.euroc
    import ovbase.feat
    import ovbase.track
    return ovbase


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="root of the base checkout")
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "euroc_micro"))
    ap.add_argument("--stereo", action="store_true")
    ap.add_argument("--repeat", type=int, default=2, help="timed passes (after one warm-up)")
    ap.add_argument("--num-pts", type=int, default=200)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="TrackerOptions field (int value) for both")
    args = ap.parse_args()
    extra = {k: int(v) for k, v in (kv.split("=", 1) for kv in args.set)}
    extra = {"num_pts": args.num_pts, "num_opencv_threads": 1, **extra}

    import openvins_py.datasets.euroc as new_euroc
    import openvins_py.feat as new_feat
    import openvins_py.track as new_track
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        base = load_base(args.base, tmp)
        versions = []
        for pkg_euroc, pkg_feat, pkg_track in ((base.datasets.euroc, base.feat, base.track),
                                               (new_euroc, new_feat, new_track)):
            ds = pkg_euroc.EurocDataset(args.data)
            versions.append((pkg_feat, pkg_track, {c: ds.make_camera(c) for c in (0, 1)}))
        t, i0, i1 = ds.stereo_pairs()
        frames = [(t[k] * 1e-9, ds.load_image(0, i0[k]), ds.load_image(1, i1[k])) for k in range(t.size)]
        print(f"# {args.data}, {len(frames)} frames, {'stereo' if args.stereo else 'mono'}, {extra}, "
              f"process CPU time, {os.cpu_count()} cpus")
        for rep in range(args.repeat + 1):
            runs = []
            for pkg_feat, pkg_track, cams in versions:
                db = pkg_feat.FeatureDatabase()
                runs.append((pkg_track.TrackKLT(cams, pkg_track.TrackerOptions(**extra), database=db), db, []))
            same = True
            for k, (tt, a, b) in enumerate(frames):
                for tr, db, dts in (runs if k % 2 else runs[::-1]):
                    c0 = time.process_time()
                    if args.stereo:
                        tr.feed_stereo(tt, a, b, 0, 1)
                    else:
                        tr.feed_monocular(tt, a, 0)
                    dts.append(time.process_time() - c0)
                    db.cleanup_measurements(tt - 0.6)
                oa, ob = (r[0].get_last_obs_full() for r in runs)
                same &= oa.keys() == ob.keys() and all(
                    np.array_equal(x, y) for c in oa for x, y in zip(oa[c], ob[c]))
            if rep == 0:
                continue
            ca, cb = (1e3 * np.array(r[2][1:]) for r in runs)
            print(f"pass {rep}: base median {np.median(ca):.2f} mean {ca.mean():.2f} | new median "
                  f"{np.median(cb):.2f} mean {cb.mean():.2f} ms/frame | new/base {np.median(cb) / np.median(ca):.3f} "
                  f"| per-frame difference median {np.median(cb - ca):+.2f} ms | tracks identical: {same} "
                  f"| load {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
