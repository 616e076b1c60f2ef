"""Evaluation scripts in the style of OpenVINS's ov_eval (one ``name(argv=None)`` per script).

Every script prints its results, and with ``--json FILE`` writes every printed number under
the printed name. Plots (matplotlib, headless) go to ``--plot-dir`` as PNG or PDF.
Exit code 0 on success, 2 on bad input (the message names the file).
"""
from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

import numpy as np

from openvins_py.utils import quat_ops
from openvins_py.utils.cli_guard import DEBUG_FLAG, run_guarded

from . import metrics as M
from . import plotting as P
from .alignment import ALIGN_MODES, align_trajectory
from .loaders import (EvalInputError, associate, associate_indices, format_convert as
                      _format_convert, list_run_files, list_subdirs, load_resources, load_state,
                      load_state_std, load_timing, load_trajectory, Trajectory)
from .timing import format_timing_lines, resource_stats, timing_stats


# --------------------------------------------------------------------------------------------
# Shared plumbing
# --------------------------------------------------------------------------------------------

class _Report:
    """Prints lines and collects the numbers for ``--json``."""

    def __init__(self, out=None):
        self.out = out or sys.stdout
        self.data = {}

    def line(self, text=""):
        print(text, file=self.out)

    def write_json(self, path):
        if path:
            with open(path, "w", encoding="utf-8") as fh:
                json.dump(_jsonable(self.data), fh, indent=2)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    return x


def _script(func):
    """Exit rules of :mod:`openvins_py.utils.cli_guard`: input errors one line and exit code 2,
    SIGINT 130, SIGTERM 143, any other error one line and 1; ``--debug`` shows the traceback."""
    @functools.wraps(func)
    def wrapper(argv=None):
        return run_guarded(f"ov_{func.__name__}", func, argv,
                           (EvalInputError, OSError, ProcessLookupError))
    return wrapper


def _segments(text):
    try:
        segs = [float(s) for s in str(text).split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"segments must be comma separated numbers: {text!r}")
    if not segs or any(s <= 0 for s in segs):
        raise argparse.ArgumentTypeError(f"segments must be positive: {text!r}")
    return segs


def _parser(prog, desc):
    ap = argparse.ArgumentParser(prog=prog, description=desc)
    ap.add_argument("--json", metavar="FILE", help="write every printed number to FILE")
    ap.add_argument("--plot-dir", metavar="DIR", help="save figures into DIR")
    ap.add_argument("--plot-format", choices=("png", "pdf"), default="png")
    ap.add_argument(DEBUG_FLAG, action="store_true", help="show the traceback of an error")
    return ap


def _add_traj_options(ap):
    ap.add_argument("--segments", type=_segments,
                    default=list(M.DEFAULT_SEGMENTS),
                    help="RPE segment lengths in metres, comma separated (default 8,...,48)")
    ap.add_argument("--rpe-tol", type=float, default=0.1,
                    help="relative tolerance on the segment length (default 0.1)")
    ap.add_argument("--max-diff", type=float, default=0.02,
                    help="max timestamp difference for association in s (default 0.02)")


def _seg_key(seg):
    return f"{seg:g}"


def _latex(name):
    return str(name).replace("\\", "\\textbackslash{}").replace("_", "\\_").replace(
        "&", "\\&").replace("%", "\\%").replace("#", "\\#")


def _alignment_info(a):
    q = quat_ops.rot_2_quat(np.ascontiguousarray(a.R))  # JPL q_ESTtoGT of R_ESTtoGT
    return {"q_ESTtoGT": [float(v) for v in q], "p_ESTinGT": [float(v) for v in a.t],
            "s": float(a.s)}


def _traj_line(info):
    q, p = info["q_ESTtoGT"], info["p_ESTinGT"]
    return (f"[TRAJ]: q_ESTtoGT = {q[0]:.3f}, {q[1]:.3f}, {q[2]:.3f}, {q[3]:.3f} | "
            f"p_ESTinGT = {p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f} | s = {info['s']:.2f}")


def _evaluate_run(mode, gt, est, args):
    """Associate, align and compute all metrics of one run."""
    est_m, gt_m = associate(est, gt, args.max_diff)
    est_a, a = align_trajectory(est_m, gt_m, mode)
    ori, pos = M.pose_errors(est_a, gt_m)
    ori2, pos2 = M.pose_errors_2d(est_a, gt_m)
    res = {"est": est_a, "gt": gt_m, "alignment": _alignment_info(a),
           "ori": ori, "pos": pos, "ori2d": ori2, "pos2d": pos2,
           "ate": M.ate(est_a, gt_m), "ate_2d": M.ate_2d(est_a, gt_m),
           "rpe": M.rpe(est_a, gt_m, args.segments, args.rpe_tol),
           "nees": M.trajectory_nees(est_a, gt_m)}
    return res


def _save(fig, args, name):
    if args.plot_dir:
        path = P.save_figure(fig, args.plot_dir, name, args.plot_format)
        return str(path)
    return None


# --------------------------------------------------------------------------------------------
# error_singlerun
# --------------------------------------------------------------------------------------------

@_script
def error_singlerun(argv=None):
    """``error_singlerun <align> <gt> <est>``: ATE and RPE (median per segment) of one run."""
    ap = _parser("error_singlerun", error_singlerun.__doc__)
    ap.add_argument("align", choices=ALIGN_MODES)
    ap.add_argument("gt")
    ap.add_argument("est")
    _add_traj_options(ap)
    args = ap.parse_args(argv)
    gt = load_trajectory(args.gt)
    est = load_trajectory(args.est)
    r = _evaluate_run(args.align, gt, est, args)
    rep = _Report()
    n, length = len(r["est"]), r["gt"].path_length()
    rep.line(f"[COMP]: {n} poses in {est.name} => length of {length:.2f} meters")
    rep.line(_traj_line(r["alignment"]))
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
        rep.line(f"seg {_seg_key(seg)} - median_ori = {s['median_ori']:.3f} | "
                 f"median_pos = {s['median_pos']:.3f} ({s['samples']} samples)")
        rep.data["rpe"][_seg_key(seg)] = {"median_ori": s["median_ori"],
                                          "median_pos": s["median_pos"],
                                          "samples": s["samples"]}
    if r["nees"] is not None:
        no, npos = r["nees"]
        rep.line(f"NEES: mean_ori = {np.mean(no):.3f} | mean_pos = {np.mean(npos):.3f}")
        rep.data["nees"] = {"mean_ori": float(np.mean(no)), "mean_pos": float(np.mean(npos))}
    if args.plot_dir:
        files = [
            _save(P.plot_trajectories([r["gt"], r["est"]], ["groundtruth", est.name]), args,
                  "trajectory"),
            _save(P.plot_errors_over_time([(est.name, r["est"].timestamps, r["ori"], r["pos"])],
                                          title="absolute error"), args, "ate_over_time"),
            _save(P.plot_rpe_boxplots({est.name: {s: (v["ori"], v["pos"])
                                                  for s, v in r["rpe"].items()}}), args, "rpe"),
        ]
        if r["est"].has_covariance():
            sig_o = np.degrees(np.sqrt(np.diagonal(r["est"].cov_ori, axis1=1, axis2=2)))
            sig_p = np.sqrt(np.diagonal(r["est"].cov_pos, axis1=1, axis2=2))
            e_o = np.degrees(M.left_orientation_errors(r["gt"].quats, r["est"].quats))
            e_p = r["gt"].positions - r["est"].positions
            for nm, e, sg, unit in (("ori", e_o, sig_o, "deg"), ("pos", e_p, sig_p, "m")):
                comp = M.ComponentError(nm, ["x", "y", "z"], e, sg, unit)
                files.append(_save(P.plot_error_bounds(r["est"].timestamps, comp), args,
                                   f"error_{nm}"))
        rep.data["plots"] = files
    rep.write_json(args.json)
    return 0


# --------------------------------------------------------------------------------------------
# error_dataset
# --------------------------------------------------------------------------------------------

def _runs_of(alg_dir: Path, dataset: str):
    d = alg_dir / dataset
    return list_run_files(d) if d.is_dir() else []


@_script
def error_dataset(argv=None):
    """``error_dataset <align> <gt> <algorithms_folder>``: every algorithm's runs on one
    dataset (``<algorithms>/<name>/<dataset>/runN.txt``): ATE, ATE 2D, RPE, RMSE, NEES."""
    ap = _parser("error_dataset", error_dataset.__doc__)
    ap.add_argument("align", choices=ALIGN_MODES)
    ap.add_argument("gt")
    ap.add_argument("algorithms")
    _add_traj_options(ap)
    args = ap.parse_args(argv)
    gt = load_trajectory(args.gt)
    dataset = gt.name
    rep = _Report()
    rep.line(f"[COMP]: {len(gt)} poses in {Path(args.gt).name} => length of "
             f"{gt.path_length():.2f} meters")
    rep.data = {"dataset": dataset, "poses": len(gt), "length": gt.path_length(),
                "algorithms": {}}
    rpe_plot, rmse_series, traj_plot = {}, [], [gt]
    for alg_dir in list_subdirs(args.algorithms):
        runs = _runs_of(alg_dir, dataset)
        if not runs:
            rep.line(f"[COMP]: skipping {alg_dir.name}: no runs in {alg_dir / dataset}")
            continue
        rep.line("=====")
        rep.line(f"[COMP]: processing {alg_dir.name} algorithm")
        res = [_evaluate_run(args.align, gt, load_trajectory(f), args) for f in runs]
        out = {"runs": []}
        for f, r in zip(runs, res):
            rep.line(_traj_line(r["alignment"]))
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
            rep.line(f"RPE: seg {_seg_key(seg)} - mean_ori = {mo:.3f} | mean_pos = {mp:.3f} "
                     f"({o.size} samples)")
            out["rpe"][_seg_key(seg)] = {"mean_ori": mo, "mean_pos": mp, "samples": int(o.size)}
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
            _save(P.plot_trajectories(traj_plot), args, f"trajectories_{dataset}"),
            _save(P.plot_rpe_boxplots(rpe_plot), args, f"rpe_{dataset}"),
            _save(P.plot_errors_over_time(rmse_series, "RMSE orientation [deg]",
                                          "RMSE position [m]", f"RMSE {dataset}"), args,
                  f"rmse_{dataset}")]
    rep.write_json(args.json)
    return 0


# --------------------------------------------------------------------------------------------
# error_comparison
# --------------------------------------------------------------------------------------------

def latex_tables(algs, datasets, ate_table, rpe_table, segments):
    """ATE and RPE LaTeX table lines (``ori / pos`` cells, one row per algorithm)."""
    ate_lines = ["& " + " & ".join(f"\\textbf{{{_latex(d)}}}" for d in datasets)
                 + " & \\textbf{Average} \\\\ \\hline"]
    for a in algs:
        cells = []
        for d in list(datasets) + ["average"]:
            v = ate_table[a].get(d)
            cells.append("- / -" if v is None else f"{v['mean_ori']:.3f} / {v['mean_pos']:.3f}")
        ate_lines.append(f"{_latex(a)} & " + " & ".join(cells) + " \\\\")
    rpe_lines = ["& " + " & ".join(f"\\textbf{{{_seg_key(s)}m}}" for s in segments)
                 + " \\\\ \\hline"]
    for a in algs:
        cells = []
        for s in segments:
            v = rpe_table[a][_seg_key(s)]
            cells.append("- / -" if v["samples"] == 0
                         else f"{v['mean_ori']:.3f} / {v['mean_pos']:.3f}")
        rpe_lines.append(f"{_latex(a)} & " + " & ".join(cells) + " \\\\")
    return ate_lines, rpe_lines


@_script
def error_comparison(argv=None):
    """``error_comparison <align> <truth_folder> <algorithms_folder>``: ATE per dataset
    (mean over runs of the run RMSE) and RPE over all runs and datasets, as LaTeX tables."""
    ap = _parser("error_comparison", error_comparison.__doc__)
    ap.add_argument("align", choices=ALIGN_MODES)
    ap.add_argument("truth")
    ap.add_argument("algorithms")
    _add_traj_options(ap)
    args = ap.parse_args(argv)
    truth_dir = Path(args.truth)
    if not truth_dir.is_dir():
        raise FileNotFoundError(f"{truth_dir}: ground-truth folder not found")
    truth_files = list_run_files(truth_dir)
    if not truth_files:
        raise EvalInputError(f"{truth_dir}: no ground-truth .txt/.csv files")
    rep = _Report()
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
            runs = _runs_of(alg_dir, d)
            if not runs:
                continue
            rep.line(f"[COMP]: processing {alg_dir.name} algorithm => {d} dataset")
            res = [_evaluate_run(args.align, gts[d], load_trajectory(f), args) for f in runs]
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
            rep.line(f"RPE: seg {_seg_key(s)} - mean_ori = {mo:.3f} | mean_pos = {mp:.3f} "
                     f"({o.size} samples)")
            rpe_row[_seg_key(s)] = {"mean_ori": mo, "mean_pos": mp, "samples": int(o.size)}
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
        rep.data["plots"] = [_save(P.plot_rpe_boxplots(rpe_plot), args, "rpe_comparison")]
    rep.write_json(args.json)
    return 0


# --------------------------------------------------------------------------------------------
# error_simulation
# --------------------------------------------------------------------------------------------

@_script
def error_simulation(argv=None):
    """``error_simulation <state_est> <state_std> <state_gt>``: full-state errors with 3-sigma
    bounds, NEES and RMSE of one run (no alignment)."""
    ap = _parser("error_simulation", error_simulation.__doc__)
    ap.add_argument("state_est")
    ap.add_argument("state_std")
    ap.add_argument("state_gt")
    ap.add_argument("--max-diff", type=float, default=1e-3,
                    help="max timestamp difference for association in s (default 0.001)")
    args = ap.parse_args(argv)
    est, std, gt = load_state(args.state_est), load_state_std(args.state_std), load_state(
        args.state_gt)
    i_e, i_g = associate_indices(est.timestamps, gt.timestamps, args.max_diff)
    if len(i_e) == 0:
        raise EvalInputError(f"no overlapping timestamps between {args.state_est} and "
                             f"{args.state_gt}")
    est, gt = est.subset(i_e), gt.subset(i_g)
    i_e2, i_s = associate_indices(est.timestamps, std.timestamps, args.max_diff)
    if len(i_e2) == 0:
        raise EvalInputError(f"no overlapping timestamps between {args.state_est} and "
                             f"{args.state_std}")
    est, gt, std = est.subset(i_e2), gt.subset(i_e2), std.subset(i_s)
    if std.num_cams != est.num_cams:
        raise EvalInputError(f"{args.state_std}: {std.num_cams} cameras but {args.state_est} "
                             f"has {est.num_cams}")
    comps = M.state_errors(est, gt, std)
    rep = _Report()
    rep.line(f"[SIM]: {len(est)} timesteps in {Path(args.state_est).name} "
             f"({est.num_cams} cameras)")
    by = {c.name: c for c in comps}
    nees_o = M.nees(np.radians(by["ori"].errors), np.radians(by["ori"].sigmas))
    nees_p = M.nees(by["pos"].errors, by["pos"].sigmas)
    rmse_o = float(np.sqrt(np.mean(np.sum(by["ori"].errors ** 2, axis=1))))
    rmse_p = float(np.sqrt(np.mean(np.sum(by["pos"].errors ** 2, axis=1))))
    rep.line(f"NEES: mean_ori = {nees_o.mean():.3f} | mean_pos = {nees_p.mean():.3f}")
    rep.line(f"RMSE: ori = {rmse_o:.3f} deg | pos = {rmse_p:.3f} m")
    rep.data = {"timesteps": len(est), "num_cams": est.num_cams,
                "nees": {"mean_ori": float(nees_o.mean()), "mean_pos": float(nees_p.mean())},
                "rmse": {"ori": rmse_o, "pos": rmse_p}, "components": {}}
    for c in comps:
        rm = np.sqrt(np.mean(c.errors ** 2, axis=0))
        w = c.within_3sigma()
        rep.line(f"{c.name}: rmse = " + ", ".join(f"{v:.4g}" for v in rm) + f" [{c.unit}]"
                 + " | within 3sigma = " + ", ".join(f"{100 * v:.1f}%" for v in w))
        rep.data["components"][c.name] = {"rmse": rm, "within_3sigma": w, "unit": c.unit}
    if args.plot_dir:
        files = [_save(P.plot_error_bounds(est.timestamps, c), args, f"error_{c.name}")
                 for c in comps]
        files.append(_save(P.plot_nees(est.timestamps, nees_o, nees_p), args, "nees"))
        rep.data["plots"] = files
    rep.write_json(args.json)
    return 0


# --------------------------------------------------------------------------------------------
# plot_trajectories
# --------------------------------------------------------------------------------------------

@_script
def plot_trajectories(argv=None):
    """``plot_trajectories <align> <gt> <est>...``: x-y and z-time plots of the aligned
    estimates with the ground truth (legend = file names)."""
    ap = _parser("plot_trajectories", plot_trajectories.__doc__)
    ap.add_argument("align", choices=ALIGN_MODES)
    ap.add_argument("gt")
    ap.add_argument("est", nargs="+")
    ap.add_argument("--max-diff", type=float, default=0.02)
    ap.set_defaults(plot_dir=".")
    args = ap.parse_args(argv)
    gt = load_trajectory(args.gt)
    rep = _Report()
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
        info = _alignment_info(a)
        ate = M.ate(est_a, gt_m)
        rep.line(f"[COMP]: {len(est_a)} poses in {est.name} aligned ({args.align})")
        rep.line(_traj_line(info))
        rep.line(f"ATE: rmse_ori = {ate['rmse_ori']:.3f} | rmse_pos = {ate['rmse_pos']:.3f}")
        rep.data["trajectories"][est.name] = {"poses": len(est_a), **info,
                                              "rmse_ori": ate["rmse_ori"],
                                              "rmse_pos": ate["rmse_pos"]}
        trajs.append(est_a)
    fig = P.plot_trajectories(trajs, [gt.name] + [t.name for t in trajs[1:]])
    rep.data["plots"] = [_save(fig, args, "trajectories")]
    rep.line(f"[PLOT]: saved {rep.data['plots'][0]}")
    rep.write_json(args.json)
    return 0


# --------------------------------------------------------------------------------------------
# Timing scripts
# --------------------------------------------------------------------------------------------

def _timing_json(data, stats):
    return {"timestamps": len(data.timestamps), "categories": len(data.names),
            "components": {n: {"mean_time": s["mean"], "std": s["std"], "99th": s["p99"],
                               "max": s["max"]} for n, s in stats.items()}}


def _timing_summary(path):
    """``(data, printed lines, JSON record)`` of the timing file ``path``."""
    data = load_timing(path)
    stats = timing_stats(data)
    return data, format_timing_lines(data, stats), _timing_json(data, stats)


@_script
def timing_flamegraph(argv=None):
    """``timing_flamegraph <timing.csv>``: mean/std/99th/max per component, stacked plot."""
    ap = _parser("timing_flamegraph", timing_flamegraph.__doc__)
    ap.add_argument("timing")
    args = ap.parse_args(argv)
    data, lines, rep_json = _timing_summary(args.timing)
    rep = _Report()
    for ln in lines:
        rep.line(ln)
    rep.data = rep_json
    if args.plot_dir:
        rep.data["plots"] = [_save(P.plot_timing_flamegraph(data), args,
                                   f"timing_flamegraph_{data.name}")]
    rep.write_json(args.json)
    return 0


@_script
def timing_comparison(argv=None):
    """``timing_comparison <timing.csv>...``: component statistics of several runs."""
    ap = _parser("timing_comparison", timing_comparison.__doc__)
    ap.add_argument("timing", nargs="+")
    args = ap.parse_args(argv)
    rep = _Report()
    rep.data = {"files": {}}
    datas = []
    for f in args.timing:
        data, lines, file_json = _timing_summary(f)
        rep.line("=====")
        rep.line(f"[TIME]: loading data for {data.name}")
        for ln in lines:
            rep.line(ln)
        rep.line("=====")
        rep.data["files"][data.name] = file_json
        datas.append(data)
    if args.plot_dir:
        rep.data["plots"] = [_save(P.plot_timing_comparison(datas), args, "timing_comparison")]
    rep.write_json(args.json)
    return 0


@_script
def timing_histogram(argv=None):
    """``timing_histogram <timing.csv> [--bins N]``: per-component time histograms."""
    ap = _parser("timing_histogram", timing_histogram.__doc__)
    ap.add_argument("timing")
    ap.add_argument("--bins", type=int, default=50)
    args = ap.parse_args(argv)
    data, lines, rep_json = _timing_summary(args.timing)
    rep = _Report()
    for ln in lines:
        rep.line(ln)
    rep.data = rep_json
    if args.plot_dir:
        rep.data["plots"] = [_save(P.plot_timing_histogram(data, args.bins), args,
                                   f"timing_histogram_{data.name}")]
    rep.write_json(args.json)
    return 0


@_script
def timing_percentages(argv=None):
    """``timing_percentages <folder>``: CPU %, memory % and threads of resource logs in
    ``<folder>/<algorithm>/runN.txt``."""
    ap = _parser("timing_percentages", timing_percentages.__doc__)
    ap.add_argument("folder")
    args = ap.parse_args(argv)
    rep = _Report()
    rep.data = {"algorithms": {}}
    logs_by = {}
    for alg in list_subdirs(args.folder):
        files = list_run_files(alg)
        if not files:
            continue
        logs = [load_resources(f) for f in files]
        s = resource_stats(logs)
        rep.line("=====")
        rep.line(f"[COMP]: processing {alg.name} algorithm")
        rep.line(f"loaded {s['samples']} timestamps from file!!")
        rep.line(f"PREC: mean_cpu = {s['mean_cpu']:.3f} +- {s['std_cpu']:.3f}")
        rep.line(f"PREC: mean_mem = {s['mean_mem']:.3f} +- {s['std_mem']:.3f}")
        rep.line(f"THR: mean_threads = {s['mean_threads']:.3f} +- {s['std_threads']:.3f}")
        rep.line("=====")
        rep.data["algorithms"][alg.name] = s
        logs_by[alg.name] = logs
    if not logs_by:
        raise EvalInputError(f"{args.folder}: no resource logs (expected "
                             f"<folder>/<algorithm>/runN.txt)")
    if args.plot_dir:
        rep.data["plots"] = [_save(P.plot_resources(logs_by), args, "timing_percentages")]
    rep.write_json(args.json)
    return 0


# --------------------------------------------------------------------------------------------
# format_convert, record_resources
# --------------------------------------------------------------------------------------------

@_script
def format_convert(argv=None):
    """``format_convert <file.csv | folder>``: EuRoC ground-truth CSV -> TUM ``.txt``."""
    ap = argparse.ArgumentParser(prog="format_convert", description=format_convert.__doc__)
    ap.add_argument(DEBUG_FLAG, action="store_true", help="show the traceback of an error")
    ap.add_argument("path")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    rep = _Report()
    rep.data = {"files": []}
    for out in _format_convert(args.path):
        n = len(load_trajectory(out))
        src = out.with_suffix(".csv")
        rep.line(f"[CONVERT]: {src} -> {out} ({n} poses)")
        rep.data["files"].append({"input": str(src), "output": str(out), "poses": n})
    rep.write_json(args.json)
    return 0


@_script
def record_resources(argv=None):
    """``record_resources --pid N[,M...] --out FILE``: poll CPU %, memory % and threads
    (psutil) until the processes exit or ``--duration`` passes."""
    from .resources import record_resources as _record
    ap = argparse.ArgumentParser(prog="record_resources", description=record_resources.__doc__)
    ap.add_argument(DEBUG_FLAG, action="store_true", help="show the traceback of an error")
    ap.add_argument("--pid", required=True, help="process id(s), comma separated")
    ap.add_argument("--out", required=True)
    ap.add_argument("--rate", type=float, default=10.0, help="samples per second")
    ap.add_argument("--duration", type=float, default=None, help="stop after seconds")
    ap.add_argument("--children", action="store_true", help="include child processes")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    try:
        pids = [int(p) for p in args.pid.split(",") if p.strip()]
    except ValueError:
        raise EvalInputError(f"--pid must be integers, got {args.pid!r}")
    n = _record(pids, args.out, args.rate, args.duration, args.children)
    rep = _Report()
    rep.line(f"[RES]: recorded {n} samples of pid {args.pid} to {args.out}")
    rep.data = {"samples": n}
    if n:
        s = resource_stats([load_resources(args.out)])
        rep.line(f"PREC: mean_cpu = {s['mean_cpu']:.3f} +- {s['std_cpu']:.3f}")
        rep.line(f"PREC: mean_mem = {s['mean_mem']:.3f} +- {s['std_mem']:.3f}")
        rep.line(f"THR: mean_threads = {s['mean_threads']:.3f} +- {s['std_threads']:.3f}")
        rep.data.update(s)
    rep.write_json(args.json)
    return 0


SCRIPTS = {f.__name__: f for f in (
    error_singlerun, error_dataset, error_comparison, error_simulation, plot_trajectories,
    timing_flamegraph, timing_comparison, timing_histogram, timing_percentages, format_convert,
    record_resources)}
