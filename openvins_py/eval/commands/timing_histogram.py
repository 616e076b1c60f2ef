"""The ``timing_histogram`` command, as the ov_eval script of that name
(see :func:`timing_histogram`)."""
from __future__ import annotations

from .. import plotting as P
from .common import make_parser, save_plot, script, timing_report


@script
def timing_histogram(argv=None):
    """``timing_histogram <timing.csv> [--bins N]``: per-component time histograms."""
    ap = make_parser("timing_histogram", timing_histogram.__doc__)
    ap.add_argument("timing")
    ap.add_argument("--bins", type=int, default=50)
    args = ap.parse_args(argv)
    data, rep = timing_report(args.timing)
    if args.plot_dir:
        rep.data["plots"] = [save_plot(P.plot_timing_histogram(data, args.bins), args,
                                   f"timing_histogram_{data.name}")]
    rep.write_json(args.json)
    return 0
