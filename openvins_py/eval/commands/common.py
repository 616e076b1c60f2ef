"""Shared plumbing and formatting of the evaluation commands (:mod:`openvins_py.eval.commands`):
the printed report with its ``--json`` record, the argument parsers and error handling (exit
status 2 on bad input), the ``[TRAJ]`` alignment line, the per-run evaluation
(associate, align, ATE / RPE / NEES), the timing summary and the LaTeX table formatting."""
from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

import numpy as np

from ...utils import quat_ops
from ...utils.cli_guard import DEBUG_FLAG, run_guarded
from .. import metrics as M
from .. import plotting as P
from ..alignment import align_trajectory
from ..loaders import EvalInputError, associate, list_run_files, load_timing
from ..timing import format_timing_lines, timing_stats


class Report:
    """Prints lines and collects the numbers for ``--json``."""

    def __init__(self, out=None):
        self.out = out or sys.stdout
        self.data = {}

    def line(self, text=""):
        print(text, file=self.out)

    def write_json(self, path):
        if path:
            with open(path, "w", encoding="utf-8") as fh:
                json.dump(jsonable(self.data), fh, indent=2)


def jsonable(x):
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    return x


def script(func):
    """Exit rules of :mod:`openvins_py.utils.cli_guard`: input errors one line and exit code 2,
    SIGINT 130, SIGTERM 143, any other error one line and 1; ``--debug`` shows the traceback."""
    @functools.wraps(func)
    def wrapper(argv=None):
        return run_guarded(f"ov_{func.__name__}", func, argv,
                           (EvalInputError, OSError, ProcessLookupError))
    return wrapper


def parse_segments(text):
    try:
        segs = [float(s) for s in str(text).split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"segments must be comma separated numbers: {text!r}")
    if not segs or any(s <= 0 for s in segs):
        raise argparse.ArgumentTypeError(f"segments must be positive: {text!r}")
    return segs


def make_parser(prog, desc):
    ap = argparse.ArgumentParser(prog=prog, description=desc)
    ap.add_argument("--json", metavar="FILE", help="write every printed number to FILE")
    ap.add_argument("--plot-dir", metavar="DIR", help="save figures into DIR")
    ap.add_argument("--plot-format", choices=("png", "pdf"), default="png")
    ap.add_argument(DEBUG_FLAG, action="store_true", help="show the traceback of an error")
    return ap


def add_traj_options(ap):
    ap.add_argument("--segments", type=parse_segments,
                    default=list(M.DEFAULT_SEGMENTS),
                    help="RPE segment lengths in metres, comma separated (default 8,...,48)")
    ap.add_argument("--rpe-tol", type=float, default=0.1,
                    help="relative tolerance on the segment length (default 0.1)")
    ap.add_argument("--max-diff", type=float, default=0.02,
                    help="max timestamp difference for association in s (default 0.02)")


def seg_key(seg):
    return f"{seg:g}"


def latex_escape(name):
    return str(name).replace("\\", "\\textbackslash{}").replace("_", "\\_").replace(
        "&", "\\&").replace("%", "\\%").replace("#", "\\#")


def alignment_info(a):
    q = quat_ops.rot_2_quat(np.ascontiguousarray(a.R))  # JPL q_ESTtoGT of R_ESTtoGT
    return {"q_ESTtoGT": [float(v) for v in q], "p_ESTinGT": [float(v) for v in a.t],
            "s": float(a.s)}


def traj_line(info):
    q, p = info["q_ESTtoGT"], info["p_ESTinGT"]
    return (f"[TRAJ]: q_ESTtoGT = {q[0]:.3f}, {q[1]:.3f}, {q[2]:.3f}, {q[3]:.3f} | "
            f"p_ESTinGT = {p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f} | s = {info['s']:.2f}")


def evaluate_run(mode, gt, est, args):
    """Associate, align and compute all metrics of one run."""
    est_m, gt_m = associate(est, gt, args.max_diff)
    est_a, a = align_trajectory(est_m, gt_m, mode)
    ori, pos = M.pose_errors(est_a, gt_m)
    ori2, pos2 = M.pose_errors_2d(est_a, gt_m)
    res = {"est": est_a, "gt": gt_m, "alignment": alignment_info(a),
           "ori": ori, "pos": pos, "ori2d": ori2, "pos2d": pos2,
           "ate": M.ate(est_a, gt_m), "ate_2d": M.ate_2d(est_a, gt_m),
           "rpe": M.rpe(est_a, gt_m, args.segments, args.rpe_tol),
           "nees": M.trajectory_nees(est_a, gt_m)}
    return res


def save_plot(fig, args, name):
    if args.plot_dir:
        path = P.save_figure(fig, args.plot_dir, name, args.plot_format)
        return str(path)
    return None


def runs_of(alg_dir: Path, dataset: str):
    d = alg_dir / dataset
    return list_run_files(d) if d.is_dir() else []


def latex_tables(algs, datasets, ate_table, rpe_table, segments):
    """ATE and RPE LaTeX table lines (``ori / pos`` cells, one row per algorithm)."""
    ate_lines = ["& " + " & ".join(f"\\textbf{{{latex_escape(d)}}}" for d in datasets)
                 + " & \\textbf{Average} \\\\ \\hline"]
    for a in algs:
        cells = []
        for d in list(datasets) + ["average"]:
            v = ate_table[a].get(d)
            cells.append("- / -" if v is None else f"{v['mean_ori']:.3f} / {v['mean_pos']:.3f}")
        ate_lines.append(f"{latex_escape(a)} & " + " & ".join(cells) + " \\\\")
    rpe_lines = ["& " + " & ".join(f"\\textbf{{{seg_key(s)}m}}" for s in segments)
                 + " \\\\ \\hline"]
    for a in algs:
        cells = []
        for s in segments:
            v = rpe_table[a][seg_key(s)]
            cells.append("- / -" if v["samples"] == 0
                         else f"{v['mean_ori']:.3f} / {v['mean_pos']:.3f}")
        rpe_lines.append(f"{latex_escape(a)} & " + " & ".join(cells) + " \\\\")
    return ate_lines, rpe_lines


def timing_json(data, stats):
    return {"timestamps": len(data.timestamps), "categories": len(data.names),
            "components": {n: {"mean_time": s["mean"], "std": s["std"], "99th": s["p99"],
                               "max": s["max"]} for n, s in stats.items()}}


def timing_summary(path):
    """``(data, printed lines, JSON record)`` of the timing file ``path``."""
    data = load_timing(path)
    stats = timing_stats(data)
    return data, format_timing_lines(data, stats), timing_json(data, stats)


def timing_report(path):
    """``(data, report)`` of the timing file ``path``: the per-component lines printed and the
    JSON record set (the start of every single-file timing command)."""
    data, lines, rep_json = timing_summary(path)
    rep = Report()
    for ln in lines:
        rep.line(ln)
    rep.data = rep_json
    return data, rep
