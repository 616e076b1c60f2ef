"""The ``format_convert`` command, as the ov_eval script of that name
(see :func:`format_convert`)."""
from __future__ import annotations

import argparse

from ..loaders import format_convert as _format_convert, load_trajectory
from .common import Report, script
from ...utils.cli_guard import DEBUG_FLAG


@script
def format_convert(argv=None):
    """``format_convert <file.csv | folder>``: EuRoC ground-truth CSV -> TUM ``.txt``."""
    ap = argparse.ArgumentParser(prog="format_convert", description=format_convert.__doc__)
    ap.add_argument(DEBUG_FLAG, action="store_true", help="show the traceback of an error")
    ap.add_argument("path")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    rep = Report()
    rep.data = {"files": []}
    for out in _format_convert(args.path):
        n = len(load_trajectory(out))
        src = out.with_suffix(".csv")
        rep.line(f"[CONVERT]: {src} -> {out} ({n} poses)")
        rep.data["files"].append({"input": str(src), "output": str(out), "poses": n})
    rep.write_json(args.json)
    return 0
