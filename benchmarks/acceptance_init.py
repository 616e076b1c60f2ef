#!/usr/bin/env python
"""Acceptance runs of the initializers through the filter (issue "Static and dynamic initialization").

    python benchmarks/acceptance_init.py [--seeds 1 2 3] [--traj FILE] [--config FILE]
                                         [--no-static] [--clones] [--out DIR] [--set KEY=VALUE ...]

Dynamic: ``udel_gore.txt`` (or ``--traj``, e.g. ``tum_corridor1_512_16_okvis.txt``) with the workspace's ``rpng_sim`` config, mono, MSCKF only
(``max_slam 0``, ``max_msckf_in_update 40``), calibration off; the simulation starts mid-motion
(``sim_distance_threshold`` 1.1 m). ``--config`` runs another config as it is (no case
overrides), e.g. the shipped handheld_walk case:
``--config configs/sim_default/estimator_config.yaml --traj data/trajectories/handheld_walk.txt
--seeds 0 2 3 --no-static``. Per seed the same measurements are run twice: from the true
state (``--init groundtruth``) and from the dynamic initializer (``--init dynamic``). Printed:
ATE (SE(3)-aligned RMSE) and NEES (diagonal, 3 dof, first 5 s after the start skipped; for the
initializer run the truth is moved onto the initializer's gauge: yaw and position of its first
clone) and when the filter initialized. Pass: ATE(dynamic) <= 1.5 ATE(groundtruth) on every
seed and the dynamic runs' NEES (mean over the seeds, as the MSCKF acceptance) in [1, 6]; the
per-seed NEES is printed too (single seeds dip below 1 on a conservative filter: the
ground-truth start itself gives 0.84 / 0.83 on seed 3).

Static: ``udel_gore_zupt.txt`` (same case, ``--init static``): the filter waits for a
stationary stretch followed by motion. Printed: the latency of the initialization after the
true motion start, the roll/pitch error of the initial state, ATE/NEES of the run.
Pass: latency < 0.5 s, roll/pitch error < 0.5 deg.

EuRoC (``--euroc``, default on when ``../shared/data/euroc_micro`` exists): the static
initializer (``configs/euroc_mav`` init options) on the real IMU of the V1_01 snippet, fed
reading by reading until it initializes (the jerk at ~4 s). Printed against the snippet's
``state_groundtruth_estimate0``: gyroscope bias error, accelerometer bias along gravity, the
roll/pitch error at the init time, the tilt the ground truth's own horizontal accelerometer
bias explains (``atan(|b_a,h| / g)``: a static window cannot tell it from tilt), and the angle
between the estimated gravity direction and the specific force the ground truth predicts at
rest (``R_GtoI g + b_a``). Pass as the issue words it: roll/pitch error < 0.5 deg, gyro bias
within 2e-3 rad/s, bias along gravity within 0.02 m/s^2; the specific-force angle is printed as
the part the initializer is responsible for.

Same runs from the command line, e.g. seed 1:

    python scripts/run_simulation.py ../shared/data/openvins_configs/rpng_sim/estimator_config.yaml \\
        --traj ../shared/data/trajectories/udel_gore.txt --seed 1 --init dynamic \\
        --set max_cameras=1 --set use_stereo=false --set max_slam=0 --set max_msckf_in_update=40 \\
        --set calib_cam_extrinsics=false --set calib_cam_intrinsics=false \\
        --set calib_cam_timeoffset=false --set calib_imu_intrinsics=false \\
        --set calib_imu_g_sensitivity=false

``--clones`` also puts the dynamic initializer's clones into the state (``VioManager``
``init_with_clones``; off by default).
"""
import argparse
import logging
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SHARED = REPO.parent / "shared" / "data"
CONFIG = SHARED / "openvins_configs" / "rpng_sim" / "estimator_config.yaml"

CASE = ["max_cameras=1", "use_stereo=false", "max_slam=0", "max_msckf_in_update=40",
        "calib_cam_extrinsics=false", "calib_cam_intrinsics=false", "calib_cam_timeoffset=false",
        "calib_imu_intrinsics=false", "calib_imu_g_sensitivity=false"]


def run(traj, seed, init, out_dir, duration=None, clones=False, extra=(), config=None):
    from openvins_py.cli.common import parse_overrides
    from openvins_py.cli.run_simulation import build_simulation, run_estimator_on_simulation
    import openvins_py.core.vio_manager as vm
    vm.INIT_WITH_CLONES = bool(clones)
    case = CASE if config is None else []
    est, sim = build_simulation(str(config or CONFIG), str(traj), seed, duration,
                                parse_overrides(case + list(extra)))
    summary = run_estimator_on_simulation(est, sim, str(out_dir), init=init)
    return summary, sim


def static_figures(summary, sim):
    """Latency after the true motion start and roll/pitch error of the static init."""
    from openvins_py.init.metrics import state_errors
    vio = summary.extra["vio"]
    res = vio.init_result
    if res is None:
        return None
    t_imu = np.asarray(sim.imu_times)
    states = sim.get_states(t_imu)
    moving = (np.linalg.norm(states[:, 8:11], axis=1) > 1e-3) | \
             (np.linalg.norm(sim.imu_w_true, axis=1) > 1e-3)
    after = np.nonzero(moving & (t_imu > res.timestamp))[0]
    t_move = float(t_imu[after[0]]) if after.size else float("nan")
    t_init = summary.extra["init_time"]  # the image at which the filter started (true IMU clock)
    err = state_errors(res.imu_state, sim.get_state(res.timestamp)[1:])
    return {"t_move": t_move - float(t_imu[0]), "latency": t_init - t_move,
            "tilt_deg": err["grav_deg"]}


def euroc_static_figures(mav0):
    """Figures of the static initializer on the EuRoC snippet ``mav0`` (see the module doc)."""
    from openvins_py.core.config import load_config
    from openvins_py.datasets.euroc import EurocDataset
    from openvins_py.init.static_init import StaticInitializer
    from openvins_py.utils.quat_ops import quat_2_rot
    data = EurocDataset(mav0, cameras=[0])
    imu, gt = data.imu, data.groundtruth
    opts = load_config(str(REPO / "configs" / "euroc_mav" / "estimator_config.yaml")).init
    init = StaticInitializer(opts)
    rate = 1.0 / np.median(np.diff(imu[:, 0]))
    res = None
    for k in range(int(opts.init_window_time * rate), imu.shape[0]):
        res = init.initialize(imu[:k], wait_for_jerk=True)
        if res is not None:
            break
    if res is None:
        return None
    i = int(np.argmin(np.abs(gt.t - res.timestamp)))
    R_true = quat_2_rot(gt.q_xyzw[i])  # Hamilton body->world == JPL q_GtoI
    R_est = quat_2_rot(res.imu_state[0:4])
    g_true, g_est = R_true[:, 2], R_est[:, 2]
    bg_gt, ba_gt = gt.bg[i], gt.ba[i]
    ba_h = ba_gt - g_true * (ba_gt @ g_true)
    f_pred = 9.81 * g_true + ba_gt  # accelerometer at rest, IMU frame
    return {"t_init": res.timestamp - imu[0, 0],
            "tilt_deg": float(np.degrees(np.arccos(np.clip(g_est @ g_true, -1, 1)))),
            "tilt_from_ba_deg": float(np.degrees(np.arctan(np.linalg.norm(ba_h) / 9.81))),
            "force_angle_deg": float(np.degrees(np.arccos(np.clip(
                g_est @ f_pred / np.linalg.norm(f_pred), -1, 1)))),
            "bg_err": float(np.abs(res.imu_state[10:13] - bg_gt).max()),
            "ba_along_g_err": float(res.imu_state[13:16] @ g_est - ba_gt @ g_true)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--traj", default=str(SHARED / "trajectories" / "udel_gore.txt"),
                    help="trajectory of the dynamic-init runs (default: udel_gore.txt)")
    ap.add_argument("--config", default=None,
                    help="estimator config of the dynamic-init runs, used as it is (default: the "
                         "workspace rpng_sim config with the mono MSCKF case overrides)")
    ap.add_argument("--duration", type=float, default=None, help="shorter runs (debugging)")
    ap.add_argument("--no-static", action="store_true", help="skip the static-init runs")
    ap.add_argument("--clones", action="store_true", help="dynamic init adds its clones to the state")
    ap.add_argument("--out", default=None, help="keep the run folders here")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="extra config override for the initializer runs (repeatable)")
    args = ap.parse_args(argv)
    if args.config and not Path(args.config).is_file():
        sys.exit(f"acceptance_init: --config {args.config}: no such file")
    if not CONFIG.is_file():
        sys.exit(f"acceptance_init: needs the workspace data in {SHARED}")
    warnings.simplefilter("ignore")
    logging.basicConfig(level=logging.WARNING)
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="acc_init_"))
    traj = Path(args.traj)
    if not traj.is_file():
        sys.exit(f"acceptance_init: --traj {traj}: no such file")
    print(f"# dynamic init on {traj.name} (clones in the state: {args.clones}); outputs in {root}")
    print(f"{'seed':>4} | {'gt ATE m':>8} {'deg':>6} {'NEESp':>6} {'NEESo':>6} | "
          f"{'dyn ATE m':>9} {'deg':>6} {'NEESp':>6} {'NEESo':>6} {'t_init s':>8} | "
          f"{'ratio':>5} ratio<=1.5")
    ok_all = True
    ratios, nees_dyn = [], []
    for seed in args.seeds:
        gt, _ = run(traj, seed, "groundtruth", root / f"gt_{seed}", args.duration,
                    config=args.config)
        dyn, sim = run(traj, seed, "dynamic", root / f"dyn_{seed}", args.duration, args.clones,
                       args.set, config=args.config)
        t0 = float(sim.imu_times[0])
        t_init = dyn.extra.get("init_time", float("nan")) - t0
        ratio = dyn.ate_pos / gt.ate_pos
        ratios.append(ratio)
        nees_dyn.append((dyn.nees_pos, dyn.nees_ori))
        ok = ratio <= 1.5
        ok_all &= ok
        print(f"{seed:>4} | {gt.ate_pos:8.3f} {gt.ate_ori:6.3f} {gt.nees_pos:6.2f} {gt.nees_ori:6.2f} | "
              f"{dyn.ate_pos:9.3f} {dyn.ate_ori:6.3f} {dyn.nees_pos:6.2f} {dyn.nees_ori:6.2f} "
              f"{t_init:8.2f} | {ratio:5.2f} {'yes' if ok else 'NO'}")
    mean_p, mean_o = np.mean(nees_dyn, axis=0)
    nees_ok = 1.0 <= mean_p <= 6.0 and 1.0 <= mean_o <= 6.0
    ok_all &= bool(nees_ok)
    print(f"# mean ATE ratio dynamic/groundtruth {np.mean(ratios):.2f}; dynamic-init NEES mean "
          f"pos {mean_p:.2f} ori {mean_o:.2f} (in [1, 6]: {'yes' if nees_ok else 'NO'})")
    if not args.no_static:
        traj_z = SHARED / "trajectories" / "udel_gore_zupt.txt"
        print(f"# static init on {traj_z.name}")
        print(f"{'seed':>4} | {'motion s':>8} {'latency s':>9} {'tilt deg':>8} | "
              f"{'ATE m':>6} {'deg':>6} {'NEESp':>6} {'NEESo':>6} | pass")
        for seed in args.seeds[:1]:
            st, sim = run(traj_z, seed, "static", root / f"static_{seed}", args.duration,
                          extra=args.set)
            fig = static_figures(st, sim)
            if fig is None:
                print(f"{seed:>4} | static init never happened")
                ok_all = False
                continue
            ok = fig["latency"] < 0.5 and fig["tilt_deg"] < 0.5
            ok_all &= ok
            print(f"{seed:>4} | {fig['t_move']:8.2f} {fig['latency']:9.3f} {fig['tilt_deg']:8.3f} | "
                  f"{st.ate_pos:6.3f} {st.ate_ori:6.3f} {st.nees_pos:6.2f} {st.nees_ori:6.2f} | "
                  f"{'yes' if ok else 'NO'}")
        mav0 = SHARED / "euroc_micro" / "mav0"
        if mav0.is_dir():
            e = euroc_static_figures(mav0)
            print("# static init on the real IMU of euroc_micro (V1_01)")
            if e is None:
                print("static init never happened")
                ok_all = False
            else:
                ok = e["tilt_deg"] < 0.5 and e["bg_err"] < 2e-3 and abs(e["ba_along_g_err"]) < 0.02
                ok_all &= ok
                print(f"t_init {e['t_init']:.2f} s | roll/pitch error {e['tilt_deg']:.3f} deg "
                      f"(ground-truth horizontal b_a alone: {e['tilt_from_ba_deg']:.3f} deg) | "
                      f"vs the ground-truth specific force {e['force_angle_deg']:.3f} deg | "
                      f"gyro bias error {e['bg_err']:.1e} rad/s | b_a along g error "
                      f"{e['ba_along_g_err']:+.3f} m/s^2 | pass {'yes' if ok else 'NO'}")
    print(f"# all pass: {ok_all}")
    return 0 if ok_all else 1


if __name__ == "__main__":
    sys.exit(main())
