"""The ``timing_comparison`` command, as the ov_eval script of that name
(see :func:`timing_comparison`)."""
from __future__ import annotations

from .. import plotting as P
from .common import Report, script, make_parser, save_plot, timing_summary


@script
def timing_comparison(argv=None):
    """``timing_comparison <timing.csv>...``: component statistics of several runs."""
    ap = make_parser("timing_comparison", timing_comparison.__doc__)
    ap.add_argument("timing", nargs="+")
    args = ap.parse_args(argv)
    rep = Report()
    rep.data = {"files": {}}
    datas = []
    for f in args.timing:
        data, lines, file_json = timing_summary(f)
        rep.line("=====")
        rep.line(f"[TIME]: loading data for {data.name}")
        for ln in lines:
            rep.line(ln)
        rep.line("=====")
        rep.data["files"][data.name] = file_json
        datas.append(data)
    if args.plot_dir:
        rep.data["plots"] = [save_plot(P.plot_timing_comparison(datas), args, "timing_comparison")]
    rep.write_json(args.json)
    return 0
