"""The ``timing_flamegraph`` command, as the ov_eval script of that name
(see :func:`timing_flamegraph`)."""
from __future__ import annotations

from .. import plotting as P
from .common import make_parser, save_plot, script, timing_report


@script
def timing_flamegraph(argv=None):
    """``timing_flamegraph <timing.csv>``: mean/std/99th/max per component, stacked plot."""
    ap = make_parser("timing_flamegraph", timing_flamegraph.__doc__)
    ap.add_argument("timing")
    args = ap.parse_args(argv)
    data, rep = timing_report(args.timing)
    if args.plot_dir:
        rep.data["plots"] = [save_plot(P.plot_timing_flamegraph(data), args,
                                   f"timing_flamegraph_{data.name}")]
    rep.write_json(args.json)
    return 0
