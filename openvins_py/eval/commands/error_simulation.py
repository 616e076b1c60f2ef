"""The ``error_simulation`` command, as the ov_eval script of that name
(see :func:`error_simulation`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import metrics as M
from .. import plotting as P
from ..loaders import EvalInputError, associate_indices, load_state, load_state_std
from .common import Report, script, make_parser, save_plot


@script
def error_simulation(argv=None):
    """``error_simulation <state_est> <state_std> <state_gt>``: full-state errors with 3-sigma
    bounds, NEES and RMSE of one run (no alignment)."""
    ap = make_parser("error_simulation", error_simulation.__doc__)
    ap.add_argument("state_est")
    ap.add_argument("state_std")
    ap.add_argument("state_gt")
    ap.add_argument("--max-diff", type=float, default=1e-3,
                    help="max timestamp difference for association in s (default 0.001)")
    args = ap.parse_args(argv)
    est, std, gt = load_state(args.state_est), load_state_std(args.state_std), load_state(
        args.state_gt)
    i_e, i_g = associate_indices(est.timestamps, gt.timestamps, args.max_diff)
    if len(i_e) == 0:
        raise EvalInputError(f"no overlapping timestamps between {args.state_est} and "
                             f"{args.state_gt}")
    est, gt = est.subset(i_e), gt.subset(i_g)
    i_e2, i_s = associate_indices(est.timestamps, std.timestamps, args.max_diff)
    if len(i_e2) == 0:
        raise EvalInputError(f"no overlapping timestamps between {args.state_est} and "
                             f"{args.state_std}")
    est, gt, std = est.subset(i_e2), gt.subset(i_e2), std.subset(i_s)
    if std.num_cams != est.num_cams:
        raise EvalInputError(f"{args.state_std}: {std.num_cams} cameras but {args.state_est} "
                             f"has {est.num_cams}")
    comps = M.state_errors(est, gt, std)
    rep = Report()
    rep.line(f"[SIM]: {len(est)} timesteps in {Path(args.state_est).name} "
             f"({est.num_cams} cameras)")
    by = {c.name: c for c in comps}
    nees_o = M.nees(np.radians(by["ori"].errors), np.radians(by["ori"].sigmas))
    nees_p = M.nees(by["pos"].errors, by["pos"].sigmas)
    rmse_o = float(np.sqrt(np.mean(np.sum(by["ori"].errors ** 2, axis=1))))
    rmse_p = float(np.sqrt(np.mean(np.sum(by["pos"].errors ** 2, axis=1))))
    rep.line(f"NEES: mean_ori = {nees_o.mean():.3f} | mean_pos = {nees_p.mean():.3f}")
    rep.line(f"RMSE: ori = {rmse_o:.3f} deg | pos = {rmse_p:.3f} m")
    rep.data = {"timesteps": len(est), "num_cams": est.num_cams,
                "nees": {"mean_ori": float(nees_o.mean()), "mean_pos": float(nees_p.mean())},
                "rmse": {"ori": rmse_o, "pos": rmse_p}, "components": {}}
    for c in comps:
        rm = np.sqrt(np.mean(c.errors ** 2, axis=0))
        w = c.within_3sigma()
        rep.line(f"{c.name}: rmse = " + ", ".join(f"{v:.4g}" for v in rm) + f" [{c.unit}]"
                 + " | within 3sigma = " + ", ".join(f"{100 * v:.1f}%" for v in w))
        rep.data["components"][c.name] = {"rmse": rm, "within_3sigma": w, "unit": c.unit}
    if args.plot_dir:
        files = [save_plot(P.plot_error_bounds(est.timestamps, c), args, f"error_{c.name}")
                 for c in comps]
        files.append(save_plot(P.plot_nees(est.timestamps, nees_o, nees_p), args, "nees"))
        rep.data["plots"] = files
    rep.write_json(args.json)
    return 0
