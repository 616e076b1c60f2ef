#!/usr/bin/env python
"""Dynamic initialization on trajectories outside the shipped set (issue 17 item 5).

    python benchmarks/acceptance_dynamic_unseen.py [--profiles handheld_walk drone_figure8]
        [--traj-seeds 100 ... 109] [--config FILE] [--seed N] [--duration S] [--out DIR]
        [--set KEY=VALUE ...]

For each profile and generator seed ``k`` the trajectory is generated exactly as
``scripts/make_trajectories.py --seed k`` does (100 s, 20 Hz; written into ``--out``), then the
same simulated measurements (measurement seed ``--seed``, default the config's) are run twice
with ``configs/sim_default`` (mono MSCKF, ``update_jacobians: oc``): from the true state
(``--init groundtruth``) and from the dynamic initializer (``--init dynamic``). ``--duration``
shortens the simulated part (the simulation starts after ``sim_distance_threshold`` metres).

Gauge: the dynamic initializer fixes the 4 unobservable dofs (global yaw and position) at its
anchor pose (its oldest clone). The NEES of the dynamic run is taken with the truth moved into
the estimator's frame by the yaw rotation and translation that give that anchor its true yaw
and position (``runs/run_loop.py: gauge_transform``); roll, pitch, velocity and the biases are
not touched. ATE is the SE(3)-aligned position RMSE in both runs; NEES: 3-dof position and
orientation from the diagonal std, first 5 s after the start skipped.

Pass, per profile: on at least 9 of the 10 trajectories ATE(dynamic) <= 1.5 ATE(ground truth)
and the dynamic run's NEES pos and ori both in [1, 6]. Every row is also appended to
``OUT/rows.jsonl`` as it is measured; the ground-truth-started runs (independent of the
initializer) are cached in ``OUT/gt_cache.jsonl`` and reused by a later call with the same
``--out``. Exit status 0 when every profile passes.
"""
import argparse
import json
import logging
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
CONFIG = REPO / "configs" / "sim_default" / "estimator_config.yaml"
RATIO_MAX = 1.5
NEES_RANGE = (1.0, 6.0)
NEEDED = 9  # of 10


def make_trajectory(profile, k, out):
    """Write ``profile`` with generator seed ``k`` as ``make_trajectories.py --seed k`` does."""
    sys.path.insert(0, str(REPO / "scripts"))
    import make_trajectories
    path = out / f"{profile}_s{k}.txt"
    if not path.is_file():
        make_trajectories.main(["--out", str(out), "--seed", str(k), "--profiles", profile])
    return path


def run(config, traj, seed, init, out_dir, duration, settings):
    from openvins_py.cli.common import parse_overrides
    from openvins_py.cli.run_simulation import build_simulation, run_estimator_on_simulation
    est, sim = build_simulation(str(config), str(traj), seed, duration, parse_overrides(settings))
    return run_estimator_on_simulation(est, sim, str(out_dir), init=init), sim


def handover_errors(vio, sim):
    """The initializer's hand-over against the truth: ``scale`` (estimated over true
    displacement from the anchor clone to the hand-over state), velocity error [m/s], tilt
    error [deg] and the 15-dof NEES of the hand-over state under the MLE's own (raw) covariance,
    the truth in the anchor gauge."""
    from openvins_py.runs.run_loop import gauge_transform
    from openvins_py.utils.quat_ops import log_so3, quat_2_rot
    res = vio.init_result
    shift = sim.true_calib_dt - float(vio.state.calib_dt_CAMtoIMU.value[0])
    t_a, q_a, p_a = res.gauge_anchor()
    g_a, g = sim.get_state(t_a + shift), sim.get_state(res.timestamp + shift)
    Rz, tg = gauge_transform((q_a, p_a), (g_a[1:5], g_a[5:8]))
    x = res.imu_state
    R_t = quat_2_rot(g[1:5]) @ Rz  # true R_GtoI in the estimator's frame
    dth = -log_so3(np.ascontiguousarray(R_t @ quat_2_rot(x[0:4]).T))
    e = np.concatenate([dth, Rz.T @ (g[5:8] - tg) - x[4:7], Rz.T @ g[8:11] - x[7:10],
                        g[11:14] - x[10:13], g[14:17] - x[13:16]])
    tilt = np.degrees(np.arccos(np.clip(quat_2_rot(x[0:4])[:, 2] @ R_t[:, 2], -1.0, 1.0)))
    true_disp = np.linalg.norm(g[5:8] - g_a[5:8])
    return {"init_scale": float(np.linalg.norm(x[4:7] - p_a) / max(true_disp, 1e-9)),
            "init_dv": float(np.linalg.norm(e[6:9])), "init_tilt_deg": float(tilt),
            "init_nees15": float(e @ np.linalg.solve(res.covariance_raw, e)),
            "init_mle": res.linear_result["mle"]["status"]}


def row_ok(r):
    lo, hi = NEES_RANGE
    return (r["ratio"] <= RATIO_MAX and lo <= r["dyn_nees_pos"] <= hi
            and lo <= r["dyn_nees_ori"] <= hi)


def nees_ok(r):
    lo, hi = NEES_RANGE
    return lo <= r["dyn_nees_pos"] <= hi and lo <= r["dyn_nees_ori"] <= hi


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profiles", nargs="+", default=["handheld_walk", "drone_figure8"])
    ap.add_argument("--traj-seeds", type=int, nargs="+", default=list(range(100, 110)))
    ap.add_argument("--config", default=str(CONFIG))
    ap.add_argument("--seed", type=int, default=None, help="measurement seed (default: config)")
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds")
    ap.add_argument("--out", default=None, help="trajectories, run folders and rows.jsonl")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for both runs (repeatable)")
    ap.add_argument("--dyn-set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for the dynamic-init run only, e.g. the "
                         "initializer's init_dyn_* keys (repeatable)")
    args = ap.parse_args(argv)
    if not Path(args.config).is_file():
        print(f"acceptance_dynamic_unseen: --config {args.config}: no such file", file=sys.stderr)
        return 2
    warnings.simplefilter("ignore")
    logging.basicConfig(level=logging.WARNING)
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="acc_dyn_unseen_"))
    root.mkdir(parents=True, exist_ok=True)
    print(f"# config {args.config} {' '.join('--set ' + s for s in args.set)} "
          f"{' '.join('--dyn-set ' + s for s in args.dyn_set)}; measurement seed "
          f"{args.seed if args.seed is not None else 'config'}; duration "
          f"{args.duration if args.duration else 'full'}; outputs in {root}", flush=True)
    head = (f"{'trajectory':<22} | {'gt ATE m':>8} {'NEESp':>6} {'NEESo':>6} | {'dyn ATE m':>9} "
            f"{'deg':>6} {'NEESp':>6} {'NEESo':>6} {'t_init':>6} | {'scale':>5} {'dv':>5} {'NEES15':>6} | "
            f"{'ratio':>5} pass")
    # ground-truth-started runs do not depend on the initializer: kept in OUT/gt_cache.jsonl and
    # reused when the same trajectory, config, seed, duration and overrides come again
    cache_path = root / "gt_cache.jsonl"
    gt_cache = {}
    if cache_path.is_file():
        for line in cache_path.read_text().splitlines():
            if line.strip():
                row = json.loads(line)
                gt_cache[row["key"]] = row
    all_ok = True
    for profile in args.profiles:
        print(head, flush=True)
        rows = []
        for k in args.traj_seeds:
            traj = make_trajectory(profile, k, root)
            name = traj.stem
            key = json.dumps([name, args.config, args.seed, args.duration, args.set])
            if key in gt_cache:
                gtr = gt_cache[key]
            else:
                gt, _ = run(args.config, traj, args.seed, "groundtruth", root / f"{name}_gt",
                            args.duration, args.set)
                gtr = {"key": key, "gt_ate": gt.ate_pos, "gt_ate_ori": gt.ate_ori,
                       "gt_nees_pos": gt.nees_pos, "gt_nees_ori": gt.nees_ori,
                       "gt_error": gt.error or ""}
                gt_cache[key] = gtr
                with open(cache_path, "a") as fh:
                    fh.write(json.dumps(gtr) + "\n")
            dyn, sim = run(args.config, traj, args.seed, "dynamic", root / f"{name}_dyn",
                           args.duration, args.set + args.dyn_set)
            r = {"traj": name, "gt_ate": gtr["gt_ate"], "gt_ate_ori": gtr["gt_ate_ori"],
                 "gt_nees_pos": gtr["gt_nees_pos"], "gt_nees_ori": gtr["gt_nees_ori"],
                 "dyn_ate": dyn.ate_pos, "dyn_ate_ori": dyn.ate_ori,
                 "dyn_nees_pos": dyn.nees_pos, "dyn_nees_ori": dyn.nees_ori,
                 "t_init": dyn.extra.get("init_time", float("nan")) - float(sim.imu_times[0]),
                 "ratio": dyn.ate_pos / gtr["gt_ate"], "error": dyn.error or gtr["gt_error"],
                 "settings": args.set, "dyn_settings": args.dyn_set, "duration": args.duration}
            if dyn.extra.get("vio") is not None and dyn.extra["vio"].init_result is not None:
                r.update(handover_errors(dyn.extra["vio"], sim))
            r["pass"] = bool(row_ok(r)) and not r["error"]
            rows.append(r)
            with open(root / "rows.jsonl", "a") as fh:
                fh.write(json.dumps(r) + "\n")
            print(f"{name:<22} | {r['gt_ate']:8.3f} {r['gt_nees_pos']:6.2f} {r['gt_nees_ori']:6.2f} | "
                  f"{r['dyn_ate']:9.3f} {r['dyn_ate_ori']:6.3f} {r['dyn_nees_pos']:6.2f} "
                  f"{r['dyn_nees_ori']:6.2f} {r['t_init']:6.2f} | {r.get('init_scale', np.nan):5.2f} "
                  f"{r.get('init_dv', np.nan):5.2f} {r.get('init_nees15', np.nan):6.1f} | {r['ratio']:5.2f} "
                  f"{'yes' if r['pass'] else 'NO'} {r['error']}", flush=True)
        ratios = np.array([r["ratio"] for r in rows])
        npos = np.array([r["dyn_nees_pos"] for r in rows])
        nori = np.array([r["dyn_nees_ori"] for r in rows])
        n_ok = sum(r["pass"] for r in rows)
        need = int(np.ceil(NEEDED / 10 * len(rows)))
        ok = n_ok >= need
        all_ok &= ok
        q = lambda a: "min {:.2f} q25 {:.2f} median {:.2f} q75 {:.2f} max {:.2f}".format(
            *np.percentile(a, [0, 25, 50, 75, 100]))
        print(f"# {profile}: ATE ratio {q(ratios)} (<= {RATIO_MAX}: {int(np.sum(ratios <= RATIO_MAX))}"
              f"/{len(rows)}); NEES pos {q(npos)}, ori {q(nori)} (both in {list(NEES_RANGE)}: "
              f"{sum(nees_ok(r) for r in rows)}/{len(rows)}); "
              f"pass {n_ok}/{len(rows)} (need {need}): {'PASS' if ok else 'FAIL'}", flush=True)
        print(f"# {profile}: sorted ratios {' '.join(f'{v:.2f}' for v in np.sort(ratios))}; "
              f"NEES pos {' '.join(f'{v:.2f}' for v in np.sort(npos))}; "
              f"NEES ori {' '.join(f'{v:.2f}' for v in np.sort(nori))}", flush=True)
    print(f"# all pass: {all_ok}")
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
