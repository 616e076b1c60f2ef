"""Acceptance benchmark of the zero-velocity update on ``udel_gore_zupt.txt`` (issue 17 item 4).

    python benchmarks/acceptance_zupt.py [--seeds 1 2] [--variants ekf,hold] [--case slam]
        [--duration S] [--data DIR] [--set KEY=VALUE ...]

Case ``slam`` (default, the issue's): the workspace ``rpng_sim`` config, mono (cam0), calibration
off, ``max_slam 50`` (``ANCHORED_MSCKF_INVERSE_DEPTH``), ``max_msckf_in_update 40``, ZUPT as the
config sets it (``zupt_chi2_multipler 1``, ``zupt_max_velocity 0.1``, ``zupt_noise_multiplier
1``, ``zupt_max_disparity 0``); ``msckf``: the same with ``max_slam 0``; ``config``: the
shipped config's own ``feat_rep_slam GLOBAL_3D`` and ``max_msckf_in_update 10`` (calibration
still off). Started from the true state. Variants:

- ``ekf``: ``zupt_mode ekf``: plain EKF update of the whole state;
- ``hold_position``: ``zupt_mode hold_position`` (the default): as ``ekf`` but the IMU
  position held (a Schmidt consider state while at rest);
- ``hold``: ``zupt_mode hold``: the pose held as Schmidt consider states while at rest;
- ``ekf_deferred``: ``zupt_mode ekf_deferred``: the ``ekf`` update with the IMU position's
  correction kept aside while at rest and added when motion resumes;
- ``seed``: OpenVINS's ZUPT (synthetic measurement only, no velocity constraint, no velocity
  chi2 test, no onset test, mean not propagated, plain EKF update);
- ``off``: no ZUPT;
- ``oracle_rest``: a bound on what any ZUPT can teach the rest of the state, not an
  estimator: ``ekf``, and after every ZUPT image an EKF update with what a stationary
  stretch observes, known exactly (std 1e-5): the true velocity, gyro bias and specific force
  ``R_GtoI g + b_a``; the rest moves only through the filter's correlations;
- ``oracle_state``: the same with more than a stop can observe: the true velocity, both
  biases and roll/pitch separately (the split between tilt and horizontal accelerometer
  bias that a stationary IMU cannot make).

Per seed and variant: ATE (SE(3)-aligned position RMSE, as ``run_simulation.py``), NEES, and
per true stationary stretch (true speed < ``--still-speed`` for over 1 s) how far the estimated
position moves: ``held`` = largest move after the first ZUPT frame of the stretch (the drift
while the ZUPT holds it), ``max`` = largest move from the stretch's first frame (includes the
one-off correction when the stop is first seen). Detection against the truth per frame.
Where the ATE comes from: the aligned position RMSE over the moving and over the stationary
frames, and the ATE the run would have with every stationary frame's position exact and the
moving frames as they are (what a perfect hold of the truth at rest alone would give).
PASS/FAIL (issue 17 item 4), printed per seed and for the mean of every ZUPT variant: ATE <= 1.0 x
OpenVINS's 0.032 m and every stretch's ``held`` < 1 cm; the exit status follows the default
mode (``hold_position``) when it was run. OpenVINS C++ moved 2.8-4.4 cm per stretch with ZUPT on.
"""
import argparse
import copy
import sys
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
DATA = REPO.parent / "shared" / "data"
from openvins_py.update.options import ZUPT_MODES  # noqa: E402  (after the path insert)
CASES = {
    "slam": {"max_cameras": 1, "use_stereo": False, "calib_cam_extrinsics": False,
             "calib_cam_intrinsics": False, "calib_cam_timeoffset": False,
             "calib_imu_intrinsics": False, "calib_imu_g_sensitivity": False, "max_slam": 50,
             "feat_rep_slam": "ANCHORED_MSCKF_INVERSE_DEPTH", "max_msckf_in_update": 40},
}
CASES["msckf"] = dict(CASES["slam"], max_slam=0)
# the shipped rpng_sim config's own SLAM/MSCKF values (calibration still off)
CASES["config"] = dict(CASES["slam"], feat_rep_slam="GLOBAL_3D", max_msckf_in_update=10)
OPENVINS_ATE = 0.032  # m, udel_gore_zupt mono 50 SLAM ZUPT on, seeds 1-2 (issue 17)
DRIFT_MAX = 0.01  # m per stretch after the first ZUPT frame
DEFAULT_VARIANT = "hold_position"  # ZuptOptions.zupt_mode default
ZUPT_VARIANTS = ZUPT_MODES


def true_stretches(sim, still_speed, min_len=1.0):
    """``[(t0, t1)]`` (IMU clock) where the true speed stays below ``still_speed``."""
    t = np.asarray(sim.imu_times, dtype=np.float64)
    speed = np.linalg.norm(sim.get_states(t)[:, 8:11], axis=1)
    still = speed < still_speed
    out, i = [], 0
    while i < len(t):
        if still[i]:
            j = i
            while j + 1 < len(t) and still[j + 1]:
                j += 1
            if t[j] - t[i] >= min_len:
                out.append((float(t[i]), float(t[j])))
            i = j + 1
        else:
            i += 1
    return out, t, speed


def configure_variant(opts, vio_factory, variant):
    """Options and a VioManager for ``variant``."""
    opts = copy.deepcopy(opts)
    opts.zupt.try_zupt = variant != "off"
    if variant in ZUPT_VARIANTS:
        opts.zupt.zupt_mode = variant
    elif variant in ORACLES:
        opts.zupt.zupt_mode = "ekf"
    vio = vio_factory(opts)
    if variant == "seed":
        u = vio.updater_zupt
        u.velocity_sigma, u.onset, u.consider, u.propagation = None, False, None, "static"
        u.velocity_test = False
    return opts, vio


ORACLES = ("oracle_rest", "oracle_state")
ORACLE_SIGMA = 1e-5  # std of the oracle's measurements (rad, m/s, rad/s, m/s^2)


def _oracle_rest(state, x_true, separate_tilt, gravity_mag):
    """The oracles: an EKF update of ``state`` with true quantities as measurements of std
    :data:`ORACLE_SIGMA`; the filter's correlations carry them to the position, the clones and
    the landmarks. ``x_true``: 17 values as ``Simulator.get_state``.

    ``separate_tilt=False`` (``oracle_rest``): what a stationary stretch can observe, exactly:
    ``v``, ``b_g`` and the specific force at rest ``f = R_GtoI g + b_a`` (roll/pitch and the
    horizontal accelerometer bias only through that sum). ``True`` (``oracle_state``): more
    than a stop can observe: ``v``, ``b_g``, ``b_a`` and the gravity direction in the IMU frame
    (roll/pitch) separately."""
    from openvins_py.state.state_helper import StateHelper
    from openvins_py.utils.quat_ops import quat_2_rot, skew_x
    imu = state.imu
    R_hat, R_true = quat_2_rot(imu.value[0:4]), quat_2_rot(x_true[1:5])
    # R = (I - [dtheta x]) R_hat, so R u = R_hat u + [R_hat u x] dtheta for a fixed u
    if separate_tilt:
        h, h_true = R_hat[:, 2], R_true[:, 2]  # gravity direction in the IMU frame
        B = np.linalg.svd(h.reshape(1, 3))[2][1:3]  # two rows orthogonal to h
        H = np.zeros((11, 12))
        res = np.zeros(11)
        H[0:2, 0:3] = B @ skew_x(h)
        res[0:2] = B @ (h_true - h)
        H[2:11, 3:12] = np.eye(9)
        res[2:11] = x_true[8:17] - np.concatenate([imu.vel(), imu.bias_g(), imu.bias_a()])
    else:
        g = np.array([0.0, 0.0, float(gravity_mag)])
        H = np.zeros((9, 12))
        res = np.zeros(9)
        H[0:3, 0:3] = skew_x(R_hat @ g)
        H[0:3, 9:12] = np.eye(3)
        res[0:3] = (R_true @ g + x_true[14:17]) - (R_hat @ g + imu.bias_a())
        H[3:9, 3:9] = np.eye(6)
        res[3:9] = x_true[8:14] - np.concatenate([imu.vel(), imu.bias_g()])
    StateHelper.EKFUpdate(state, [imu.q(), imu.v(), imu.bg(), imu.ba()], H, res,
                          ORACLE_SIGMA ** 2 * np.eye(res.shape[0]))


def run_variant(est_opts, sim, variant, out_dir):
    """One run: the run summary (ATE, NEES as ``run_simulation.py``) and per-frame arrays ``t``
    (true IMU time), ``p`` (estimated position), ``zupt`` (ZUPT applied), ``det`` (the IMU
    detector said rest; -1 when not evaluated)."""
    from openvins_py.core.vio_manager import VioManager
    from openvins_py.runs.run_loop import run_stream
    from openvins_py.runs.streams import ns_time, simulation_stream

    opts, vio = configure_variant(est_opts, VioManager, variant)
    rows = []
    feed = vio.feed_measurement_simulation

    def recording_feed(t_cam, cam_ids, feats):
        ok = feed(t_cam, cam_ids, feats)
        if ok and variant in ORACLES and vio.last_zupt:
            _oracle_rest(vio.state, sim.get_state(t_cam + sim.true_calib_dt),
                         variant == "oracle_state", opts.gravity_mag)
        if ok:
            det = -1
            u = vio.updater_zupt
            if u is not None and u.last_decision.timestamp == t_cam and not u.last_decision.skipped:
                d = u.last_decision
                det = int((d.imu_passed or d.disparity_passed) and d.velocity_passed)
            rows.append((t_cam + sim.true_calib_dt, *vio.state.imu.value[4:7], vio.last_zupt, det))
        return ok

    vio.feed_measurement_simulation = recording_feed
    init_state = sim.get_state(float(sim.imu_times[0]))
    init_state[0] = float(ns_time(sim.imu_times[0]))
    summary = run_stream(opts, simulation_stream(sim, opts.calib_camimu_dt), sim.get_state,
                         (sim.true_calib_dt, sim.true_cameras), str(out_dir),
                         init_state=init_state, vio=vio)
    R = np.array(rows)
    p_true = sim.get_states(R[:, 0])[:, 5:8]
    return summary, {"t": R[:, 0], "p": R[:, 1:4], "zupt": R[:, 4].astype(bool),
                     "det": R[:, 5].astype(int), "p_true": p_true, "frames": len(R)}


def stretch_drift(run, t0, t1):
    """Over the frames in [t0, t1]: ``(end - start, max move from the start, max move after the
    first ZUPT frame ("held"), |error| at start, |error| at end)`` of the estimated position."""
    k = np.nonzero((run["t"] >= t0) & (run["t"] <= t1))[0]
    if k.size < 2:
        return (float("nan"),) * 5
    p = run["p"][k]
    err = np.linalg.norm(p - run["p_true"][k], axis=1)
    kz = np.nonzero(run["zupt"][k])[0]
    held = (float(np.max(np.linalg.norm(p[kz[0]:] - p[kz[0]], axis=1))) if kz.size
            else float("nan"))
    return (float(np.linalg.norm(p[-1] - p[0])), float(np.max(np.linalg.norm(p - p[0], axis=1))),
            held, float(err[0]), float(err[-1]))


def error_split(run, t_imu, speed, still_speed):
    """Position RMSE after SE(3) alignment (all frames) ``(all, moving frames, stationary
    frames, oracle)``: where the ATE comes from. ``oracle``: the ATE (re-aligned) with every
    stationary frame's position replaced by the truth and the moving frames as they are."""
    from openvins_py.eval.alignment import umeyama

    def aligned_err(p):
        R, t, _ = umeyama(p, run["p_true"], with_scale=False)
        return np.linalg.norm(p @ R.T + t - run["p_true"], axis=1)
    still = np.interp(run["t"], t_imu, speed) < still_speed
    err = aligned_err(run["p"])
    oracle = aligned_err(np.where(still[:, None], run["p_true"], run["p"]))
    rms = lambda e: float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan")
    return rms(err), rms(err[~still]), rms(err[still]), rms(oracle)


def detection(run, t_imu, speed, still_speed):
    """``(true positives, true rest frames, false detections, moving frames)`` per frame; a frame
    is truly at rest when the true speed stays below ``still_speed`` since the previous one."""
    ev = run["det"] >= 0
    truth = np.zeros(run["frames"], dtype=bool)
    for k in range(run["frames"]):
        t_prev = run["t"][k - 1] if k > 0 else run["t"][k] - 0.1
        sel = (t_imu >= t_prev) & (t_imu <= run["t"][k])
        truth[k] = bool(sel.any() and np.all(speed[sel] < still_speed))
    det = run["det"] == 1
    return (int(np.sum(det & truth & ev)), int(np.sum(truth & ev)), int(np.sum(det & ~truth & ev)),
            int(np.sum(~truth & ev)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(DATA), help="workspace data folder")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2], help="measurement seeds")
    ap.add_argument("--variants", default="hold_position,ekf,hold")
    ap.add_argument("--case", default="slam", choices=sorted(CASES))
    ap.add_argument("--duration", type=float, default=None, help="simulate only this many seconds")
    ap.add_argument("--still-speed", type=float, default=1e-3, help="true rest speed [m/s]")
    ap.add_argument("--out", default=None, help="keep the run folders here")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="extra config override (repeatable)")
    args = ap.parse_args(argv)
    data = Path(args.data)
    config = data / "openvins_configs" / "rpng_sim" / "estimator_config.yaml"
    traj = data / "trajectories" / "udel_gore_zupt.txt"
    if not (config.exists() and traj.exists()):
        print(f"acceptance_zupt: missing {config} or {traj}", file=sys.stderr)
        return 2
    variants = args.variants.split(",")
    known = ZUPT_VARIANTS + ("seed", "off") + ORACLES
    bad = [v for v in variants if v not in known]
    if bad:
        print(f"acceptance_zupt: --variants: unknown {bad} ({', '.join(known)})", file=sys.stderr)
        return 2
    import tempfile
    from openvins_py.cli.common import parse_overrides
    from openvins_py.cli.run_simulation import build_simulation

    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="acc_zupt_"))
    overrides = dict(CASES[args.case], try_zupt=True, **parse_overrides(args.set))
    print(f"# {config} --traj {traj.name} " + " ".join(f"--set {k}={v}" for k, v in overrides.items())
          + " (zupt per variant); outputs in " + str(root), flush=True)
    t_first = float(np.loadtxt(traj, comments="#")[0, 0])
    results = {v: [] for v in variants}
    worst_held = {v: 0.0 for v in variants}
    for seed in args.seeds:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            est_opts, sim = build_simulation(config, traj, seed, args.duration, dict(overrides))
            runs = {}
            for v in variants:
                runs[v] = run_variant(est_opts, sim, v, root / f"{v}_seed{seed}")
        stretches, t_imu, speed = true_stretches(sim, args.still_speed)
        print(f"\n## seed {seed}: {len(stretches)} stationary stretches")
        print("stretch  t0-t1 [s from traj start] len [s] | " + " | ".join(
            f"{v:>4s}: end   max  held err0>err1 [cm]" for v in runs))
        for i, (t0, t1) in enumerate(stretches):
            cells = []
            for v, (_, r) in runs.items():
                end, mx, held, e0, e1 = stretch_drift(r, t0, t1)
                if np.isfinite(held):
                    worst_held[v] = max(worst_held[v], held)
                cells.append(f"{100 * end:5.2f} {100 * mx:5.2f} {100 * held:5.2f} "
                             f"{100 * e0:4.1f}>{100 * e1:4.1f}")
            print(f"{i + 1:6d}  {t0 - t_first:7.2f}-{t1 - t_first:7.2f}       {t1 - t0:5.2f} | "
                  + " | ".join(cells))
        for v, (s, r) in runs.items():
            tp, n_rest, fp, n_move = detection(r, t_imu, speed, args.still_speed)
            held = [stretch_drift(r, t0, t1)[2] for t0, t1 in stretches]
            mx = [stretch_drift(r, t0, t1)[1] for t0, t1 in stretches]
            results[v].append((s.ate_pos, s.ate_ori, s.nees_pos, s.nees_ori))
            det = (f"rest frames detected {tp}/{n_rest}, false detections {fp}/{n_move}"
                   if v != "off" else "")
            held_max = float(np.nanmax(held + [0]))
            verdict = ""
            if v != "off":
                ok_seed = s.ate_pos <= OPENVINS_ATE and held_max < DRIFT_MAX and not s.error
                verdict = f" | {'PASS' if ok_seed else 'FAIL'} (ATE <= {OPENVINS_ATE} m, held < 1 cm)"
            _, e_move, e_still, e_bound = error_split(r, t_imu, speed, args.still_speed)
            print(f"{v:>5} seed {seed}: ATE {s.ate_pos:.3f} m / {s.ate_ori:.3f} deg, NEES pos "
                  f"{s.nees_pos:.2f} ori {s.nees_ori:.2f}, {int(r['zupt'].sum())} ZUPT frames; "
                  f"per stretch held max {100 * held_max:.2f} cm, max from the "
                  f"stretch start {100 * np.nanmax(mx + [0]):.2f} cm; {det}"
                  + (f" STOPPED: {s.error}" if s.error else "") + verdict, flush=True)
            print(f"{'':>5}   position RMSE moving frames {e_move:.3f} m, stationary frames "
                  f"{e_still:.3f} m; ATE with every stationary frame exact {e_bound:.3f} m",
                  flush=True)
    print("\n# means over seeds " + " ".join(map(str, args.seeds)) + f" (OpenVINS ATE {OPENVINS_ATE} m)")
    ok = True
    for v, rows in results.items():
        m = np.mean(np.array(rows), axis=0)
        line = (f"{v:>5}: ATE {m[0]:.3f} m ({m[0] / OPENVINS_ATE:.2f}x OpenVINS) / {m[1]:.3f} deg,"
                f" NEES pos {m[2]:.2f} ori {m[3]:.2f}, worst held drift {100 * worst_held[v]:.2f} cm")
        if v != "off":
            passed = m[0] <= OPENVINS_ATE and worst_held[v] < DRIFT_MAX
            if v == DEFAULT_VARIANT or DEFAULT_VARIANT not in results:
                ok &= passed  # the exit status follows the default mode when it was run
            line += f" | {'PASS' if passed else 'FAIL'} (mean ATE <= {OPENVINS_ATE} m, held < 1 cm)"
        print(line)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
