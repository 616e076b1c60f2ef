"""The ``error_dataset`` command, as the ov_eval script of that name
(see :func:`error_dataset`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import metrics as M
from .. import plotting as P
from ..alignment import ALIGN_MODES
from ..loaders import EvalInputError, list_subdirs, load_trajectory, Trajectory
from .common import (Report, script, make_parser, add_traj_options, seg_key, traj_line,
                     evaluate_run, save_plot, runs_of)


@script
def error_dataset(argv=None):
    """``error_dataset <align> <gt> <algorithms_folder>``: every algorithm's runs on one
    dataset (``<algorithms>/<name>/<dataset>/runN.txt``): ATE, ATE 2D, RPE, RMSE, NEES."""
    ap = make_parser("error_dataset", error_dataset.__doc__)
    ap.add_argument("align", choices=ALIGN_MODES)
    ap.add_argument("gt")
    ap.add_argument("algorithms")
    add_traj_options(ap)
    args = ap.parse_args(argv)
    gt = load_trajectory(args.gt)
    dataset = gt.name
    rep = Report()
    rep.line(f"[COMP]: {len(gt)} poses in {Path(args.gt).name} => length of "
             f"{gt.path_length():.2f} meters")
    rep.data = {"dataset": dataset, "poses": len(gt), "length": gt.path_length(),
                "algorithms": {}}
    rpe_plot, rmse_series, traj_plot = {}, [], [gt]
    for alg_dir in list_subdirs(args.algorithms):
        runs = runs_of(alg_dir, dataset)
        if not runs:
            rep.line(f"[COMP]: skipping {alg_dir.name}: no runs in {alg_dir / dataset}")
            continue
        rep.line("=====")
        rep.line(f"[COMP]: processing {alg_dir.name} algorithm")
        res = [evaluate_run(args.align, gt, load_trajectory(f), args) for f in runs]
        out = {"runs": []}
        for f, r in zip(runs, res):
            rep.line(traj_line(r["alignment"]))
            out["runs"].append({"file": str(f), **r["alignment"],
                                "rmse_ori": r["ate"]["rmse_ori"],
                                "rmse_pos": r["ate"]["rmse_pos"]})
        for key, label in (("ate", "ATE"), ("ate_2d", "ATE 2D")):
            o = np.array([r[key]["rmse_ori"] for r in res])
            p = np.array([r[key]["rmse_pos"] for r in res])
            rep.line(f"{label}: mean_ori = {o.mean():.3f} | mean_pos = {p.mean():.3f}")
            rep.line(f"{label}: std_ori = {o.std():.5f} | std_pos = {p.std():.5f}")
            out[key] = {"mean_ori": float(o.mean()), "mean_pos": float(p.mean()),
                        "std_ori": float(o.std()), "std_pos": float(p.std())}
        out["rpe"] = {}
        for seg in args.segments:
            o = np.concatenate([r["rpe"][float(seg)]["ori"] for r in res])
            p = np.concatenate([r["rpe"][float(seg)]["pos"] for r in res])
            mo = float(np.mean(o)) if o.size else float("nan")
            mp = float(np.mean(p)) if p.size else float("nan")
            rep.line(f"RPE: seg {seg_key(seg)} - mean_ori = {mo:.3f} | mean_pos = {mp:.3f} "
                     f"({o.size} samples)")
            out["rpe"][seg_key(seg)] = {"mean_ori": mo, "mean_pos": mp, "samples": int(o.size)}
        rpe_plot[alg_dir.name] = {
            s: (np.concatenate([r["rpe"][float(s)]["ori"] for r in res]),
                np.concatenate([r["rpe"][float(s)]["pos"] for r in res])) for s in args.segments}
        for key, label, eo, ep in (("rmse", "RMSE", "ori", "pos"),
                                   ("rmse_2d", "RMSE 2D", "ori2d", "pos2d")):
            t, ro, rp, _ = M.rmse_over_runs([(r["gt"].timestamps, r[eo], r[ep]) for r in res])
            rep.line(f"{label}: mean_ori = {ro.mean():.3f} | mean_pos = {rp.mean():.3f}")
            out[key] = {"mean_ori": float(ro.mean()), "mean_pos": float(rp.mean())}
            if key == "rmse":
                rmse_series.append((alg_dir.name, t, ro, rp))
        with_cov = [r for r in res if r["nees"] is not None]
        if with_cov:
            t, no, npos, _ = M.nees_over_runs([(r["gt"].timestamps, *r["nees"])
                                               for r in with_cov])
            rep.line(f"NEES: mean_ori = {no.mean():.3f} | mean_pos = {npos.mean():.3f}")
            out["nees"] = {"mean_ori": float(no.mean()), "mean_pos": float(npos.mean())}
        else:
            rep.line("NEES: not available (runs carry no covariance columns)")
        e0 = res[0]["est"]
        traj_plot.append(Trajectory(e0.timestamps, e0.positions, e0.quats, alg_dir.name))
        rep.data["algorithms"][alg_dir.name] = out
    if not rep.data["algorithms"]:
        raise EvalInputError(f"{args.algorithms}: no algorithm has runs for dataset {dataset} "
                             f"(expected <algorithm>/{dataset}/runN.txt)")
    rep.line("=====")
    if args.plot_dir:
        rep.data["plots"] = [
            save_plot(P.plot_trajectories(traj_plot), args, f"trajectories_{dataset}"),
            save_plot(P.plot_rpe_boxplots(rpe_plot), args, f"rpe_{dataset}"),
            save_plot(P.plot_errors_over_time(rmse_series, "RMSE orientation [deg]",
                                          "RMSE position [m]", f"RMSE {dataset}"), args,
                  f"rmse_{dataset}")]
    rep.write_json(args.json)
    return 0
