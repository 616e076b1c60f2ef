"""The EuRoC results table (``make euroc-table``): every published EuRoC sequence found under a
folder, run through the experiments runner, tabulated as OpenVINS's ov_eval does.

    python -m openvins_py.experiments.euroc_table DATA [--config DIR] [--mode stereo|mono]
        [--init auto|groundtruth] [--workers N] [--scheduler tcp://host:port] [--out DIR]
        [--force] [--quiet]

Sequences are found by their published names (``MH_01_easy`` ... ``V2_03_difficult``) as
folders holding ``mav0/`` (``DATA/NAME``, ``DATA/NAME/NAME``, ``DATA/*/NAME``) or, failing
that, as ROS bags ``NAME.bag`` (ground truth beside it: ``NAME.csv`` /
``NAME_groundtruth.csv`` / ``NAME/state_groundtruth_estimate0/data.csv``, EuRoC csv; without
one the row has no ATE). Sequences not
found are listed, not errors; a failing sequence is a row with its error, the others go on.
Writes ``OUT/table.md``, ``OUT/table.tex``, ``OUT/table.json`` and ``OUT/plots/ate.png``, plus
the experiment's own files (``OUT/runs/.../plots/`` per run, ``summary.json``).

Columns per sequence: ATE orientation [deg] / position [m] with the 4-DOF position-yaw
alignment (as ov_eval for VIO) and with SE(3); RPE (median, deg / m) at 8, 16, 24, 32, 40 and
48 m; ms per frame (tracking + filter); OpenVINS's published figures from
``experiments/data/openvins_published_euroc.yaml``, which names its source (``n/a`` where it
has none).
"""
import argparse
import json
import math
import sys
from pathlib import Path

import yaml

from ..core.config import ConfigError
from ..runs.dataset_run import is_bag
from ..runs.plots import plot_ate_bars, trajectory_metrics
from .runner import run_experiment
from .spec import (AlgorithmSpec, DatasetSpec, EvaluationSpec, ExperimentSpec, ParallelSpec)

__all__ = ["EUROC_SEQUENCES", "find_sequences", "build_table", "main"]

EUROC_SEQUENCES = ("MH_01_easy", "MH_02_easy", "MH_03_medium", "MH_04_difficult",
                   "MH_05_difficult", "V1_01_easy", "V1_02_medium", "V1_03_difficult",
                   "V2_01_easy", "V2_02_medium", "V2_03_difficult")
SEGMENTS = (8.0, 16.0, 24.0, 32.0, 40.0, 48.0)
REPO = Path(__file__).resolve().parents[2]
PUBLISHED_FILE = Path(__file__).resolve().parent / "data" / "openvins_published_euroc.yaml"
ALGORITHM = "openvins_py"


def find_sequences(root, names=EUROC_SEQUENCES):
    """``({name: folder or bag}, [missing names])`` of the sequences under ``root``: an ASL
    folder (``NAME/mav0``, ``NAME/NAME/mav0``, ``*/NAME/mav0``) first, else a ROS bag
    (``NAME.bag`` or a ROS2 folder ``NAME`` in ``root``, ``root/NAME/`` or ``root/*/``)."""
    root = Path(root)
    found, missing = {}, []
    for name in names:
        cands = [root / name, root / name / name] + sorted(root.glob(f"*/{name}"))
        hit = next((c for c in cands if (c / "mav0").is_dir()), None)
        if hit is None:
            bags = ([root / f"{name}.bag", root / name / f"{name}.bag"] + sorted(root.glob(f"*/{name}.bag"))
                    + cands)
            hit = next((b for b in bags if is_bag(b)), None)
        if hit is None:
            missing.append(name)
        else:
            found[name] = str(hit.absolute())   # not resolved: a linked bag keeps its name
    return found, missing


def bag_groundtruth(bag):
    """Ground truth of a bag, found beside it: ``NAME.csv``, ``NAME_groundtruth.csv`` or
    ``NAME/[mav0/]state_groundtruth_estimate0/data.csv`` (EuRoC csv layout); None without."""
    bag = Path(bag)
    stem = bag.stem if bag.suffix == ".bag" else bag.name
    d = bag.parent
    for cand in (d / f"{stem}.csv", d / f"{stem}_groundtruth.csv",
                 d / stem / "state_groundtruth_estimate0" / "data.csv",
                 d / stem / "mav0" / "state_groundtruth_estimate0" / "data.csv",
                 bag / "state_groundtruth_estimate0" / "data.csv"):
        if cand.is_file():
            return str(cand.resolve())
    return None


def load_published_figures(path=PUBLISHED_FILE):
    """``(source, {sequence: {mode: {"ate_ori_deg", "ate_pos_m"}}})`` of the published figures."""
    with open(path, encoding="utf-8") as fh:
        data = yaml.safe_load(fh) or {}
    return str(data.get("source", "")), dict(data.get("figures") or {})


def _num(v):
    return v if isinstance(v, (int, float)) and math.isfinite(v) else None


def build_table(summary, mode, published=None):
    """Rows of the table from an experiment summary (``run_experiment``'s result): one per
    dataset, with the metrics of its run folder (None where the run failed)."""
    source, figures = published if published is not None else load_published_figures()
    rows = []
    for job in summary["jobs"]:
        name = job["dataset"]
        row = {"sequence": name, "status": job["status"], "error": job.get("error"),
               "ms_per_frame": _num(job.get("ms_per_frame")), "frames": job.get("frames"),
               "ate_posyaw": None, "ate_se3": None, "rpe": {}, "published": None}
        if job["status"] == "ok":
            m = trajectory_metrics(job["run_dir"], SEGMENTS)
            if m is not None:
                row.update(ate_posyaw=m["ate_posyaw"], ate_se3=m["ate_se3"], rpe=m["rpe"],
                           length_m=m["length_m"])
        pub = (figures.get(name) or {}).get(mode)
        if pub:
            row["published"] = {"ate_ori_deg": _num(pub.get("ate_ori_deg")),
                            "ate_pos_m": _num(pub.get("ate_pos_m"))}
        rows.append(row)
    return {"mode": mode, "published_source": source, "segments": list(SEGMENTS), "rows": rows}


def _pair(d, a="ori", b="pos"):
    if not d or d.get(a) is None:
        return "n/a"
    return f"{d[a]:.3f} / {d[b]:.3f}"


def _published(p):
    if not p or p.get("ate_ori_deg") is None:
        return "n/a"
    return f"{p['ate_ori_deg']:.3f} / {p['ate_pos_m']:.3f}"


def _cells(row):
    if row["status"] != "ok":
        err = (row.get("error") or "failed").replace("|", "/").replace("\n", " ")
        return [row["sequence"], f"FAILED: {err[:80]}"] + [""] * (3 + len(SEGMENTS))
    rpe = [_pair(row["rpe"].get(s)) for s in SEGMENTS]
    ms = f"{row['ms_per_frame']:.1f}" if row["ms_per_frame"] is not None else "n/a"
    return [row["sequence"], _pair(row["ate_posyaw"]), _pair(row["ate_se3"]), *rpe, ms,
            _published(row["published"])]


HEADER = (["sequence", "ATE posyaw (deg / m)", "ATE SE(3) (deg / m)"]
          + [f"RPE {int(s)} m" for s in SEGMENTS] + ["ms/frame", "OpenVINS published ATE"])


def table_markdown(table, missing=()):
    lines = [f"EuRoC ({table['mode']}); RPE: median orientation [deg] / position [m] per "
             "segment; n/a: segment longer than the trajectory or no published figure.", "",
             "| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    for row in table["rows"]:
        c = _cells(row)
        if row["status"] != "ok":
            c = c[:2] + [""] * (len(HEADER) - 2)
        lines.append("| " + " | ".join(c) + " |")
    lines.append("")
    lines.append(f"Published figures: {table['published_source'] or 'none'}"
                 + ("" if any(r["published"] for r in table["rows"]) else
                    " (none for this mode in experiments/data/openvins_published_euroc.yaml)"))
    if missing:
        lines.append(f"Not found: {', '.join(missing)}")
    return "\n".join(lines) + "\n"


def table_latex(table):
    esc = lambda s: s.replace("_", r"\_").replace("%", r"\%")
    n = len(HEADER)
    out = [r"\begin{tabular}{l" + "c" * (n - 1) + "}", r"\toprule",
           " & ".join(esc(h) for h in HEADER) + r" \\", r"\midrule"]
    for row in table["rows"]:
        c = _cells(row)
        if row["status"] != "ok":
            out.append(esc(row["sequence"]) + f" & \\multicolumn{{{n - 1}}}{{c}}{{failed}} \\\\")
        else:
            out.append(" & ".join(esc(x) for x in c) + r" \\")
    out += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(out) + "\n"


def make_spec(found, out, config, mode, init, workers, scheduler):
    overrides = {"max_cameras": 1} if mode == "mono" else {"max_cameras": 2, "use_stereo": True}
    alg = AlgorithmSpec(ALGORITHM, str(Path(config).resolve()), overrides, init)
    datasets = {n: DatasetSpec(n, "euroc", path=p, gt=bag_groundtruth(p) if is_bag(p) else None)
                for n, p in found.items()}
    parallel = ParallelSpec("dask" if scheduler else "local", workers, scheduler)
    return ExperimentSpec(f"euroc_{mode}", str(Path(out).resolve()), {ALGORITHM: alg}, datasets,
                          [0], parallel, EvaluationSpec("posyaw", SEGMENTS, 0.02), source="")


def main(argv=None):
    ap = argparse.ArgumentParser(prog="euroc_table", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", help="folder holding the EuRoC sequences (NAME/mav0)")
    ap.add_argument("--config", default=str(REPO / "configs" / "euroc_mav"),
                    help="config folder or estimator_config.yaml")
    ap.add_argument("--mode", choices=("stereo", "mono"), default="stereo")
    ap.add_argument("--init", choices=("auto", "groundtruth"), default="auto")
    ap.add_argument("--workers", type=int, help="parallel runs (default: cpu count)")
    ap.add_argument("--scheduler", help="Dask scheduler tcp://host:port (default: local processes)")
    ap.add_argument("--out", default="output/euroc_table")
    ap.add_argument("--force", action="store_true", help="rerun sequences whose outputs exist")
    ap.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.workers is not None and args.workers < 1:
        print("euroc_table: --workers must be >= 1", file=sys.stderr)
        return 2
    config = Path(args.config)
    config = config / "estimator_config.yaml" if config.is_dir() else config
    if not config.is_file():
        print(f"euroc_table: config not found: {config}", file=sys.stderr)
        return 2
    if not Path(args.data).is_dir():
        print(f"euroc_table: DATA folder not found: {args.data}", file=sys.stderr)
        return 2
    found, missing = find_sequences(args.data)
    for name in missing:
        print(f"euroc_table: not found under {args.data}: {name}")
    if not found:
        print(f"euroc_table: no EuRoC sequence under {args.data} (expected NAME/mav0 with NAME "
              f"one of {', '.join(EUROC_SEQUENCES)})", file=sys.stderr)
        return 2
    spec = make_spec(found, args.out, config, args.mode, args.init, args.workers, args.scheduler)
    try:
        summary = run_experiment(spec, force=args.force, workers=args.workers, quiet=args.quiet)
    except ConfigError as exc:
        print(f"euroc_table: {exc}", file=sys.stderr)
        return 2
    table = build_table(summary, args.mode)
    table["not_found"] = missing
    out = Path(args.out)
    md = table_markdown(table, missing)
    (out / "table.md").write_text(md, encoding="utf-8")
    (out / "table.tex").write_text(table_latex(table), encoding="utf-8")
    with open(out / "table.json", "w", encoding="utf-8") as fh:
        json.dump(table, fh, indent=2, default=str)
    bars = [(r["sequence"], (r["ate_posyaw"] or {}).get("ori"), (r["ate_posyaw"] or {}).get("pos"))
            for r in table["rows"] if r["status"] == "ok"]
    plot_ate_bars(bars, out / "plots")
    print(md)
    print(f"-> {out / 'table.md'}, table.tex, table.json, plots/ate.png")
    return 0 if all(r["status"] == "ok" for r in table["rows"]) else 1


if __name__ == "__main__":
    sys.exit(main())
