"""The ``record_resources`` command, as the ov_eval script of that name
(see :func:`record_resources`)."""
from __future__ import annotations

import argparse

from ..loaders import EvalInputError, load_resources
from ..timing import resource_stats
from .common import Report, script
from ...utils.cli_guard import DEBUG_FLAG


@script
def record_resources(argv=None):
    """``record_resources --pid N[,M...] --out FILE``: poll CPU %, memory % and threads
    (psutil) until the processes exit or ``--duration`` passes."""
    from ..resources import record_resources as _record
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
    rep = Report()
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
