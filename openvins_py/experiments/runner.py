"""Run an experiment: expand, run (or reuse) the jobs, evaluate, write summary.json."""
from __future__ import annotations

import json
import math
from pathlib import Path

import yaml

from ..runs.run_loop import ate_alignment_mode
from ..eval.loaders import EvalInputError, load_trajectory
from . import backends
from .evaluate import build_layout, evaluate_errors, timing_latex, timing_summary
from .jobs import STATUS_OK, expand_jobs, is_complete, read_record
from .spec import ExperimentSpec, load_experiment

SUMMARY_FILE = "summary.json"
_RUN_NUMBERS = ("frames", "ate_pos", "ate_ori", "nees_pos", "nees_ori", "ms_per_frame")


def _fmt(v, spec):
    return "nan" if v is None or (isinstance(v, float) and not math.isfinite(v)) else \
        format(v, spec)


def _job_line(record):
    if record.get("status") == STATUS_OK:
        s = record.get("summary", {})
        return (f"ok  ATE pos {_fmt(s.get('ate_pos'), '.3f')} m ori "
                f"{_fmt(s.get('ate_ori'), '.3f')} deg | {_fmt(s.get('ms_per_frame'), '.1f')} "
                f"ms/frame | {_fmt(record.get('wall_s'), '.1f')} s")
    return f"FAILED: {record.get('error')}"


def _clean(v):
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _alignment_warnings(truths, align):
    """Ground truths too still for a trajectory-wide alignment (its rotation is then noise)."""
    if align not in ("se3", "sim3", "posyaw"):
        return []
    out = []
    for d, path in truths.items():
        try:
            positions = load_trajectory(path).positions
        except EvalInputError:
            continue
        if ate_alignment_mode(positions) != "se3":
            out.append(f"dataset {d}: the ground truth barely moves (spread < 0.1 m across its "
                       f"second direction); a whole-trajectory {align} alignment leaves the "
                       f"rotation undetermined and the ATE orientation meaningless (consider "
                       f"evaluation.align: se3single)")
    return out


def run_experiment(spec, force=False, workers=None, only_eval=False, log=print):
    """Run the experiment ``spec`` (an :class:`ExperimentSpec` or the path of its YAML).

    Jobs (algorithms x datasets x seeds) whose outputs exist with the same settings are
    reused unless ``force``; ``only_eval`` runs nothing and evaluates what exists.
    ``workers`` overrides ``parallel.workers``. A failing job is reported (its error text in
    the summary) without stopping the others. Returns the summary written to
    ``<output>/summary.json``: ``jobs`` (one entry per job: status, error, reused, numbers),
    ``counts``, ``failed``, ``errors`` (error_comparison's ATE/RPE results), ``timing``,
    ``latex`` (``ate``, ``rpe``, ``timing`` table lines) and ``evaluation_error``.
    """
    if not isinstance(spec, ExperimentSpec):
        spec = load_experiment(spec)
    out = Path(spec.output)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "experiment.yaml", "w", encoding="utf-8") as fh:
        yaml.safe_dump(spec.as_dict(), fh, sort_keys=False)

    jobs = expand_jobs(spec)
    records, reused, to_run = {}, set(), []
    for job in jobs:
        rec = read_record(job)
        if only_eval:
            if rec is not None and rec.get("fingerprint") != job.fingerprint():
                rec = dict(rec, status="failed",
                           error="outdated: the run was made with other settings (run "
                                 "without --only-eval to redo it)")
            records[job.key] = rec
            reused.add(job.key)
        elif not force and is_complete(job, rec):
            records[job.key] = rec
            reused.add(job.key)
        else:
            to_run.append(job)

    backend = spec.parallel.backend
    n_workers = workers or spec.parallel.workers or backends.default_workers(len(to_run))
    if only_eval:
        log(f"[EXP] {spec.name}: {len(jobs)} jobs, evaluating existing outputs only")
    elif to_run:
        where = (spec.parallel.scheduler or f"{n_workers} local dask workers"
                 if backend == "dask" else f"{n_workers} local processes")
        log(f"[EXP] {spec.name}: {len(jobs)} jobs ({len(reused)} done already, {len(to_run)} "
            f"to run on {where}) -> {out}")
    else:
        log(f"[EXP] {spec.name}: all {len(jobs)} jobs done already (--force reruns them) "
            f"-> {out}")
    done = [0]

    def on_done(job, record):
        done[0] += 1
        records[job.key] = record
        log(f"[EXP] [{done[0]}/{len(to_run)}] {job.key}: {_job_line(record)}")

    try:
        if to_run and backend == "dask":
            backends.run_dask(to_run, n_workers, spec.parallel.scheduler, on_done, spec.source)
        elif to_run:
            backends.run_local(to_run, n_workers, on_done)
    except BaseException as exc:  # interrupted (SIGINT / SIGTERM) or a backend failure
        # summary.json says so, with the jobs finished until then (their records are on disk)
        what = "interrupted" if not isinstance(exc, Exception) else f"{type(exc).__name__}: {exc}"
        partial = {"name": spec.name, "source": spec.source, "output": str(out), "error": what,
                   "counts": {"jobs": len(jobs), "done": done[0], "to_run": len(to_run),
                              "reused": len(reused)},
                   "jobs": [{"key": k, "status": (r or {}).get("status")} for k, r in records.items()]}
        with open(out / SUMMARY_FILE, "w", encoding="utf-8") as fh:
            json.dump(_clean(partial), fh, indent=2)
        raise

    # ---- evaluation
    truths = build_layout(out, jobs, records)
    errors, _, eval_error = evaluate_errors(out, spec.evaluation)
    warnings = _alignment_warnings(truths, spec.evaluation.align)
    # sorted like error_comparison's tables (it lists folders by name)
    alg_names, ds_names = sorted(spec.algorithms), sorted(spec.datasets)
    timing = timing_summary(out, alg_names, ds_names)
    latex = {"ate": (errors or {}).get("latex", {}).get("ate", []),
             "rpe": (errors or {}).get("latex", {}).get("rpe", []),
             "timing": timing_latex(timing, ds_names)}

    job_rows, failed = [], []
    for job in jobs:
        rec = records.get(job.key)
        status = "missing" if rec is None else rec.get("status")
        row = {"key": job.key, "algorithm": job.algorithm.name, "dataset": job.dataset.name,
               "seed": job.seed, "status": status, "reused": job.key in reused,
               "error": None if rec is None else rec.get("error"),
               "wall_s": None if rec is None else rec.get("wall_s"),
               "run_dir": job.run_dir}
        summ = (rec or {}).get("summary") or {}
        row.update({k: summ.get(k) for k in _RUN_NUMBERS})
        if rec is None:
            row["error"] = "not run yet" if only_eval else "no record"
        job_rows.append(row)
        if status != STATUS_OK:
            failed.append({"key": job.key, "error": row["error"]})
    counts = {"jobs": len(jobs), "ok": sum(r["status"] == STATUS_OK for r in job_rows),
              "failed": len(failed), "reused": len(reused), "ran": len(to_run)}
    summary = {"name": spec.name, "source": spec.source, "output": str(out),
               "spec": spec.as_dict(), "counts": counts, "jobs": job_rows, "failed": failed,
               "truth": truths, "errors": errors, "evaluation_error": eval_error,
               "warnings": warnings,
               "timing": timing, "latex": latex}
    summary = _clean(summary)
    with open(out / SUMMARY_FILE, "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=2)

    _print_report(summary, spec, log)
    return summary


def _print_report(summary, spec, log):
    ev = spec.evaluation
    for title, key in ((f"ATE ({ev.align} alignment; mean over runs of the RMSE: ori [deg] / "
                        f"pos [m])", "ate"),
                       ("RPE (mean over all runs: ori [deg] / pos [m] per segment)", "rpe"),
                       ("TIMING (mean total ms per frame)", "timing")):
        lines = summary["latex"][key]
        log("=====")
        log(f"{title}")
        log("=====")
        if lines:
            for ln in lines:
                log(ln)
        else:
            log("(nothing to show)")
    log("=====")
    for w in summary["warnings"]:
        log(f"[EXP] warning: {w}")
    if summary["evaluation_error"]:
        log(f"[EXP] evaluation: {summary['evaluation_error']}")
    c = summary["counts"]
    log(f"[EXP] {c['ok']}/{c['jobs']} jobs ok ({c['ran']} ran, {c['reused']} reused), "
        f"{c['failed']} failed -> {Path(summary['output']) / SUMMARY_FILE}")
    for f in summary["failed"]:
        log(f"[EXP] failed {f['key']}: {f['error']}")
