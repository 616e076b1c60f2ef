"""Acceptance of the ArUco tags (issue 17 item 2): the accuracy gain of tag corners as SLAM
landmarks over the same run without tags.

    nice -n 10 python benchmarks/acceptance_aruco.py [--out DIR] [--traj drone_figure8]
                                                      [--duration 30] [--tags 14] [--tag-size 0.5]
                                                      [--seed 0] [--config configs/euroc_mav]
                                                      [--set KEY=VALUE ...]

1. Renders (``scripts/render_sequence.py``'s code) ``--duration`` seconds of the trajectory,
   mono (cam0 of ``--config``), with ``--tags`` ArUco posters of ``--tag-size`` metres on the
   wall at the room's largest x, into ``DIR/render`` (reused when its ``render_info.json``
   matches). In the default case (drone_figure8, 30 s) tags are detected in the images of
   0-6 s and again of 21-30 s (a revisit).
2. Runs ``run_euroc`` (``--init groundtruth``, in process) on it with ``use_aruco`` false and
   true (every other key as the config, plus ``--set``).
3. Prints ATE (SE(3)-aligned), NEES, ms/frame of both, the number of tag corners in the state
   at the end and the images in which tags were detected; writes ``DIR/results.json``.
"""
import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from openvins_py.cli.common import parse_overrides  # noqa: E402
from openvins_py.cli.render_sequence import main as render_main  # noqa: E402
from openvins_py.core.options import load_config  # noqa: E402
from openvins_py.runs.dataset_run import open_euroc, prepare_options, run_euroc  # noqa: E402
from openvins_py.sim.render import RENDER_INFO  # noqa: E402
from openvins_py.state.state_helper import StateHelper  # noqa: E402


def render(args, out):
    info = out / RENDER_INFO
    want = {"duration": args.duration, "seed": args.seed, "tags": args.tags, "size": args.tag_size,
            "traj": args.traj}
    mark = out / "aruco_case.json"
    if info.is_file() and mark.is_file() and json.loads(mark.read_text()) == want:
        print(f"reusing the rendering in {out}")
        return
    traj = REPO / "data" / "trajectories" / f"{args.traj}.txt"
    rc = render_main([str(args.config), "--traj", str(traj), "--seed", str(args.seed),
                      "--duration", str(args.duration), "--out", str(out), "-q",
                      "--set", "max_cameras=1", "--set", f"sim_render_aruco_tags={args.tags}",
                      "--set", f"sim_render_aruco_size={args.tag_size}"])
    if rc != 0:
        raise SystemExit(f"acceptance_aruco: rendering failed ({rc})")
    mark.write_text(json.dumps(want))


def run(args, seq, out, use_aruco):
    over = parse_overrides(args.set)
    over.update({"use_aruco": use_aruco, "max_cameras": 1, "use_stereo": False})
    cfg = Path(args.config)
    cfg = cfg / "estimator_config.yaml" if cfg.is_dir() else cfg
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        opts = load_config(cfg, overrides=over)
        ds = open_euroc(str(seq), opts)
    opts = prepare_options(opts)
    s = run_euroc(opts, ds, str(out), None, None, "groundtruth", quiet=True)
    vio = s.extra["vio"]
    st = vio.state
    tags_in_state = sorted(int(f) for f in st.features_SLAM
                           if StateHelper.is_aruco_feature(st, f, vio.use_aruco))
    row = {"use_aruco": use_aruco, "frames": s.frames, "ate_pos": s.ate_pos, "ate_ori": s.ate_ori,
           "nees_pos": s.nees_pos, "nees_ori": s.nees_ori, "ms_per_frame": s.ms_per_frame,
           "tag_corners_in_state": len(tags_in_state), "tags_in_state": sorted({f // 4 for f in tags_in_state}),
           "error": s.error}
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="output/acceptance_aruco")
    ap.add_argument("--config", default=str(REPO / "configs" / "euroc_mav"))
    ap.add_argument("--traj", default="drone_figure8")
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--tags", type=int, default=14)
    ap.add_argument("--tag-size", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    out = Path(args.out)
    seq = out / "render"
    render(args, seq)
    rows = [run(args, seq, out / f"run_aruco_{flag}", flag) for flag in (False, True)]
    print(f"{args.traj} {args.duration:g} s mono, {args.tags} tags of {args.tag_size} m, "
          f"--init groundtruth, config {Path(args.config).name} {' '.join(args.set)}")
    print("| use_aruco | frames | ATE pos [m] | ATE ori [deg] | NEES pos | NEES ori | ms/frame | tag corners in state |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {str(r['use_aruco']).lower()} | {r['frames']} | {r['ate_pos']:.3f} | {r['ate_ori']:.3f} | "
              f"{r['nees_pos']:.2f} | {r['nees_ori']:.2f} | {r['ms_per_frame']:.1f} | "
              f"{r['tag_corners_in_state']} |")
    a, b = rows
    if np.isfinite(a["ate_pos"]) and np.isfinite(b["ate_pos"]) and b["ate_pos"] > 0:
        print(f"ATE pos ratio without/with tags: {a['ate_pos'] / b['ate_pos']:.2f}, "
              f"ori: {a['ate_ori'] / max(b['ate_ori'], 1e-12):.2f} (ms/frame measured under load)")
    for r in rows:
        if r["error"]:
            print(f"use_aruco={r['use_aruco']}: stopped early: {r['error']}")
    (out / "results.json").write_text(json.dumps(rows, indent=1))
    return 0 if not any(r["error"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
