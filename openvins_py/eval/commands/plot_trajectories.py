"""The ``plot_trajectories`` command, as the ov_eval script of that name
(see :func:`plot_trajectories`)."""
from __future__ import annotations

from pathlib import Path

from .. import metrics as M
from .. import plotting as P
from ..alignment import ALIGN_MODES, align_trajectory
from ..loaders import associate, load_trajectory
from .common import Report, script, make_parser, alignment_info, traj_line, save_plot


@script
def plot_trajectories(argv=None):
    """``plot_trajectories <align> <gt> <est>...``: x-y and z-time plots of the aligned
    estimates with the ground truth (legend = file names)."""
    ap = make_parser("plot_trajectories", plot_trajectories.__doc__)
    ap.add_argument("align", choices=ALIGN_MODES)
    ap.add_argument("gt")
    ap.add_argument("est", nargs="+")
    ap.add_argument("--max-diff", type=float, default=0.02)
    ap.set_defaults(plot_dir=".")
    args = ap.parse_args(argv)
    gt = load_trajectory(args.gt)
    rep = Report()
    rep.data = {"trajectories": {}}
    trajs = [gt]
    stems = [Path(f).stem for f in args.est]
    for f in args.est:
        # Legend = file name; longer path when names collide (run1.txt of several folders).
        label = Path(f).stem if stems.count(Path(f).stem) == 1 else "/".join(
            Path(f).with_suffix("").parts[-3:])
        est = load_trajectory(f, name=label)
        est_m, gt_m = associate(est, gt, args.max_diff)
        est_a, a = align_trajectory(est_m, gt_m, args.align)
        info = alignment_info(a)
        ate = M.ate(est_a, gt_m)
        rep.line(f"[COMP]: {len(est_a)} poses in {est.name} aligned ({args.align})")
        rep.line(traj_line(info))
        rep.line(f"ATE: rmse_ori = {ate['rmse_ori']:.3f} | rmse_pos = {ate['rmse_pos']:.3f}")
        rep.data["trajectories"][est.name] = {"poses": len(est_a), **info,
                                              "rmse_ori": ate["rmse_ori"],
                                              "rmse_pos": ate["rmse_pos"]}
        trajs.append(est_a)
    fig = P.plot_trajectories(trajs, [gt.name] + [t.name for t in trajs[1:]])
    rep.data["plots"] = [save_plot(fig, args, "trajectories")]
    rep.line(f"[PLOT]: saved {rep.data['plots'][0]}")
    rep.write_json(args.json)
    return 0
