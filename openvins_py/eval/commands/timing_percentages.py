"""The ``timing_percentages`` command, as the ov_eval script of that name
(see :func:`timing_percentages`)."""
from __future__ import annotations

from .. import plotting as P
from ..loaders import EvalInputError, list_run_files, list_subdirs, load_resources
from ..timing import resource_stats
from .common import Report, script, make_parser, save_plot


@script
def timing_percentages(argv=None):
    """``timing_percentages <folder>``: CPU %, memory % and threads of resource logs in
    ``<folder>/<algorithm>/runN.txt``."""
    ap = make_parser("timing_percentages", timing_percentages.__doc__)
    ap.add_argument("folder")
    args = ap.parse_args(argv)
    rep = Report()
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
        rep.data["plots"] = [save_plot(P.plot_resources(logs_by), args, "timing_percentages")]
    rep.write_json(args.json)
    return 0
