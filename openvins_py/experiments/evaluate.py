"""From the run folders to the ov_eval layout, the error and timing evaluation and the tables.

Layout written under the experiment's output folder (rebuilt on every evaluation from the
successful runs, so that it never holds a stale or failed run)::

    truth/<dataset>.txt                          ground truth (the longest groundtruth.txt)
    algorithms/<algorithm>/<dataset>/run<seed>.txt   the runs' estimate.txt
    timing/<algorithm>/<dataset>/run<seed>.csv       the runs' timing.csv
    eval/error_comparison.txt, eval/error_comparison.json
"""
from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

import numpy as np

from ..eval.commands import error_comparison
from ..eval.commands.common import latex_escape
from ..eval.loaders import EvalInputError, load_timing
from ..eval.timing import timing_stats
from .jobs import STATUS_OK

DERIVED = ("algorithms", "truth", "timing")


def _data_rows(path):
    with open(path, encoding="utf-8", errors="replace") as fh:
        return sum(1 for ln in fh if ln.strip() and not ln.lstrip().startswith("#"))


def build_layout(output, jobs, records):
    """Copy the successful runs into the ov_eval layout; returns ``{dataset: truth_file}``."""
    out = Path(output)
    for sub in DERIVED:
        if (out / sub).exists():
            shutil.rmtree(out / sub)
    best = {}  # dataset -> (rows, file)
    for job in jobs:
        rec = records.get(job.key)
        if not rec or rec.get("status") != STATUS_OK:
            continue
        run = Path(job.run_dir)
        if not (run / "estimate.txt").is_file():
            continue
        a, d, name = job.algorithm.name, job.dataset.name, f"run{job.seed}"
        dst = out / "algorithms" / a / d
        dst.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(run / "estimate.txt", dst / f"{name}.txt")
        if (run / "timing.csv").is_file():
            tdst = out / "timing" / a / d
            tdst.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(run / "timing.csv", tdst / f"{name}.csv")
        gt = run / "groundtruth.txt"
        if gt.is_file():
            rows = _data_rows(gt)
            if rows > best.get(d, (0, None))[0]:  # ties keep the first job in file order
                best[d] = (rows, gt)
    truths = {}
    for d, (_, gt) in best.items():
        (out / "truth").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(gt, out / "truth" / f"{d}.txt")
        truths[d] = str(out / "truth" / f"{d}.txt")
    return truths


def evaluate_errors(output, evaluation):
    """``error_comparison`` on the layout: ``(result dict or None, printed text, error text)``."""
    out = Path(output)
    eval_dir = out / "eval"
    eval_dir.mkdir(parents=True, exist_ok=True)
    json_path = eval_dir / "error_comparison.json"
    if json_path.exists():
        json_path.unlink()
    if not (out / "truth").is_dir() or not (out / "algorithms").is_dir():
        return None, "", "no successful run with ground truth to evaluate"
    argv = [evaluation.align, str(out / "truth"), str(out / "algorithms"),
            "--json", str(json_path), "--max-diff", repr(float(evaluation.max_diff)),
            "--segments", ",".join(f"{s:g}" for s in evaluation.segments)]
    text, err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(text), contextlib.redirect_stderr(err):
            rc = error_comparison(argv)
    except Exception as exc:  # noqa: BLE001 - e.g. a degenerate alignment; reported
        rc, err = 1, io.StringIO(f"{type(exc).__name__}: {exc}")
    (eval_dir / "error_comparison.txt").write_text(text.getvalue() + err.getvalue(),
                                                   encoding="utf-8")
    if rc != 0 or not json_path.is_file():
        return None, text.getvalue(), (err.getvalue().strip() or f"error_comparison exited "
                                                                  f"with status {rc}")
    with open(json_path, encoding="utf-8") as fh:
        return json.load(fh), text.getvalue(), None


def timing_summary(output, algorithms, datasets):
    """Per algorithm and dataset: mean over runs of the per-frame means [ms]
    (``total_ms`` with its std over runs, each component), plus an average over datasets."""
    out = Path(output) / "timing"
    result = {}
    for a in algorithms:
        row = {}
        for d in datasets:
            folder = out / a / d
            files = sorted(folder.glob("run*.csv")) if folder.is_dir() else []
            per_run = []
            for f in files:
                try:
                    data = load_timing(f)
                except EvalInputError:
                    continue
                per_run.append((len(data.timestamps),
                                {k: s["mean"] * 1e3 for k, s in timing_stats(data).items()}))
            if not per_run:
                continue
            names = list(per_run[0][1])
            totals = np.array([r[1].get("total", np.nan) for r in per_run])
            row[d] = {"runs": len(per_run),
                      "frames": float(np.mean([r[0] for r in per_run])),
                      "total_ms": float(np.mean(totals)), "total_ms_std": float(np.std(totals)),
                      "components_ms": {n: float(np.mean([r[1].get(n, np.nan) for r in per_run]))
                                        for n in names}}
        if row:
            row["average"] = {"total_ms": float(np.mean([v["total_ms"] for v in row.values()]))}
            result[a] = row
    return result


def timing_latex(timing, datasets):
    """LaTeX lines: one row per algorithm, ``total ms/frame`` per dataset and the average."""
    lines = ["& " + " & ".join(f"\\textbf{{{latex_escape(d)}}}" for d in datasets)
             + " & \\textbf{Average} \\\\ \\hline"]
    for a, row in timing.items():
        cells = [("-" if row.get(d) is None else f"{row[d]['total_ms']:.1f}")
                 for d in list(datasets) + ["average"]]
        lines.append(f"{latex_escape(a)} & " + " & ".join(cells) + " \\\\")
    return lines
