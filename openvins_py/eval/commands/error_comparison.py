"""The ``error_comparison`` command, as the ov_eval script of that name
(see :func:`error_comparison`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import plotting as P
from ..alignment import ALIGN_MODES
from ..loaders import EvalInputError, list_run_files, list_subdirs, load_trajectory
from .common import (Report, script, make_parser, add_traj_options, seg_key, evaluate_run,
                     save_plot, runs_of, latex_tables)


@script
def error_comparison(argv=None):
    """``error_comparison <align> <truth_folder> <algorithms_folder>``: ATE per dataset
    (mean over runs of the run RMSE) and RPE over all runs and datasets, as LaTeX tables."""
    ap = make_parser("error_comparison", error_comparison.__doc__)
    ap.add_argument("align", choices=ALIGN_MODES)
    ap.add_argument("truth")
    ap.add_argument("algorithms")
    add_traj_options(ap)
    args = ap.parse_args(argv)
    truth_dir = Path(args.truth)
    if not truth_dir.is_dir():
        raise FileNotFoundError(f"{truth_dir}: ground-truth folder not found")
    truth_files = list_run_files(truth_dir)
    if not truth_files:
        raise EvalInputError(f"{truth_dir}: no ground-truth .txt/.csv files")
    rep = Report()
    gts = {}
    rep.data = {"datasets": {}, "ate": {}, "rpe": {}}
    for f in truth_files:
        g = load_trajectory(f)
        gts[g.name] = g
        rep.line(f"[COMP]: {len(g)} poses in {f.name} => length of {g.path_length():.2f} "
                 f"meters")
        rep.data["datasets"][g.name] = {"poses": len(g), "length": g.path_length()}
    datasets = list(gts)
    algs = []
    rpe_plot = {}
    for alg_dir in list_subdirs(args.algorithms):
        rep.line("=====")
        rep.line(f"[COMP]: processing {alg_dir.name} algorithm")
        ate_row, rpe_o, rpe_p = {}, {s: [] for s in args.segments}, {s: [] for s in args.segments}
        for d in datasets:
            runs = runs_of(alg_dir, d)
            if not runs:
                continue
            rep.line(f"[COMP]: processing {alg_dir.name} algorithm => {d} dataset")
            res = [evaluate_run(args.align, gts[d], load_trajectory(f), args) for f in runs]
            o = np.array([r["ate"]["rmse_ori"] for r in res])
            p = np.array([r["ate"]["rmse_pos"] for r in res])
            ate_row[d] = {"mean_ori": float(o.mean()), "mean_pos": float(p.mean()),
                          "runs": len(res)}
            rep.line(f"ATE: mean_ori = {o.mean():.3f} | mean_pos = {p.mean():.3f} "
                     f"({len(res)} runs)")
            for s in args.segments:
                for r in res:
                    rpe_o[s].append(r["rpe"][float(s)]["ori"])
                    rpe_p[s].append(r["rpe"][float(s)]["pos"])
        if not ate_row:
            rep.line(f"[COMP]: {alg_dir.name} has no runs for any dataset")
            continue
        ate_row["average"] = {
            "mean_ori": float(np.mean([v["mean_ori"] for v in ate_row.values()])),
            "mean_pos": float(np.mean([v["mean_pos"] for v in ate_row.values()]))}
        rpe_row = {}
        rpe_plot[alg_dir.name] = {}
        for s in args.segments:
            o, p = np.concatenate(rpe_o[s]), np.concatenate(rpe_p[s])
            mo = float(np.mean(o)) if o.size else float("nan")
            mp = float(np.mean(p)) if p.size else float("nan")
            rep.line(f"RPE: seg {seg_key(s)} - mean_ori = {mo:.3f} | mean_pos = {mp:.3f} "
                     f"({o.size} samples)")
            rpe_row[seg_key(s)] = {"mean_ori": mo, "mean_pos": mp, "samples": int(o.size)}
            rpe_plot[alg_dir.name][s] = (o, p)
        algs.append(alg_dir.name)
        rep.data["ate"][alg_dir.name] = ate_row
        rep.data["rpe"][alg_dir.name] = rpe_row
    if not algs:
        raise EvalInputError(f"{args.algorithms}: no runs found (expected "
                             f"<algorithm>/<dataset>/runN.txt with datasets {datasets})")
    ate_lines, rpe_lines = latex_tables(algs, datasets, rep.data["ate"], rep.data["rpe"],
                                        args.segments)
    for title, lines in (("ATE LATEX TABLE", ate_lines), ("RPE LATEX TABLE", rpe_lines)):
        rep.line("=====")
        rep.line("=====")
        rep.line(title)
        rep.line("=====")
        for ln in lines:
            rep.line(ln)
    rep.line("=====")
    rep.data["latex"] = {"ate": ate_lines, "rpe": rpe_lines}
    if args.plot_dir:
        rep.data["plots"] = [save_plot(P.plot_rpe_boxplots(rpe_plot), args, "rpe_comparison")]
    rep.write_json(args.json)
    return 0
