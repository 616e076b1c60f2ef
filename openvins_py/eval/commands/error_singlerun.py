"""The ``error_singlerun`` command, as the ov_eval script of that name
(see :func:`error_singlerun`)."""
from __future__ import annotations

import numpy as np

from .. import metrics as M
from .. import plotting as P
from ..alignment import ALIGN_MODES
from ..loaders import load_trajectory
from .common import (Report, script, make_parser, add_traj_options, seg_key, traj_line,
                     evaluate_run, save_plot)


@script
def error_singlerun(argv=None):
    """``error_singlerun <align> <gt> <est>``: ATE and RPE (median per segment) of one run."""
    ap = make_parser("error_singlerun", error_singlerun.__doc__)
    ap.add_argument("align", choices=ALIGN_MODES)
    ap.add_argument("gt")
    ap.add_argument("est")
    add_traj_options(ap)
    args = ap.parse_args(argv)
    gt = load_trajectory(args.gt)
    est = load_trajectory(args.est)
    r = evaluate_run(args.align, gt, est, args)
    rep = Report()
    n, length = len(r["est"]), r["gt"].path_length()
    rep.line(f"[COMP]: {n} poses in {est.name} => length of {length:.2f} meters")
    rep.line(traj_line(r["alignment"]))
    rep.data.update({"poses": n, "length": length, "alignment": r["alignment"]})
    rep.line("=====")
    rep.line("Absolute Trajectory Error")
    rep.line("=====")
    ate = r["ate"]
    for k in ("rmse", "mean", "min", "max", "std"):
        rep.line(f"{k}_ori = {ate[k + '_ori']:.3f} | {k}_pos = {ate[k + '_pos']:.3f}")
    rep.data["ate"] = {f"{k}_{w}": ate[f"{k}_{w}"] for k in ("rmse", "mean", "min", "max", "std")
                       for w in ("ori", "pos")}
    rep.line("=====")
    rep.line("Relative Pose Error")
    rep.line("=====")
    rep.data["rpe"] = {}
    for seg, v in r["rpe"].items():
        s = v["stats"]
        rep.line(f"seg {seg_key(seg)} - median_ori = {s['median_ori']:.3f} | "
                 f"median_pos = {s['median_pos']:.3f} ({s['samples']} samples)")
        rep.data["rpe"][seg_key(seg)] = {"median_ori": s["median_ori"],
                                          "median_pos": s["median_pos"],
                                          "samples": s["samples"]}
    if r["nees"] is not None:
        no, npos = r["nees"]
        rep.line(f"NEES: mean_ori = {np.mean(no):.3f} | mean_pos = {np.mean(npos):.3f}")
        rep.data["nees"] = {"mean_ori": float(np.mean(no)), "mean_pos": float(np.mean(npos))}
    if args.plot_dir:
        files = [
            save_plot(P.plot_trajectories([r["gt"], r["est"]], ["groundtruth", est.name]), args,
                  "trajectory"),
            save_plot(P.plot_errors_over_time([(est.name, r["est"].timestamps, r["ori"], r["pos"])],
                                          title="absolute error"), args, "ate_over_time"),
            save_plot(P.plot_rpe_boxplots({est.name: {s: (v["ori"], v["pos"])
                                                  for s, v in r["rpe"].items()}}), args, "rpe"),
        ]
        if r["est"].has_covariance():
            sig_o = np.degrees(np.sqrt(np.diagonal(r["est"].cov_ori, axis1=1, axis2=2)))
            sig_p = np.sqrt(np.diagonal(r["est"].cov_pos, axis1=1, axis2=2))
            e_o = np.degrees(M.left_orientation_errors(r["gt"].quats, r["est"].quats))
            e_p = r["gt"].positions - r["est"].positions
            for nm, e, sg, unit in (("ori", e_o, sig_o, "deg"), ("pos", e_p, sig_p, "m")):
                comp = M.ComponentError(nm, ["x", "y", "z"], e, sg, unit)
                files.append(save_plot(P.plot_error_bounds(r["est"].timestamps, comp), args,
                                   f"error_{nm}"))
        rep.data["plots"] = files
    rep.write_json(args.json)
    return 0
