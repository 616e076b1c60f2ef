"""Acceptance benchmark of the zero-velocity update on ``udel_gore_zupt.txt``.

    .venv/bin/python benchmarks/acceptance_zupt.py [--data DIR] [--duration S]
        [--variants off,seed,ours-ekf,ours] [--seed N]

Simulates the trajectory with the rpng_sim config (mono, no online calibration, no SLAM,
``max_msckf_in_update=40``) and runs the estimator with ZUPT off, with the seed's synthetic
measurement only (``seed``: OpenVINS's ZUPT, no velocity constraint, mean not propagated) and
with ours (synthetic measurement + ``v_IinG = 0``, onset test, pose held as Schmidt consider
states; ``ours-ekf``: the same measurements with IMU propagation and a plain EKF update). The
true stationary stretches come from the ground-truth speed (< ``--still-speed`` m/s for over
1 s). Per stretch it prints how far the estimated position moves over it (end minus start, and the largest excursion from the start), and for the ZUPT runs
how often the IMU-based detection (chi2 and speed checks) agrees with the truth per frame.
OpenVINS C++ moved 2.8-4.4 cm per stretch with ZUPT on and 2.9-6.3 cm with it off.
"""
import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
OVERRIDES = {"max_cameras": 1, "use_stereo": False, "calib_cam_extrinsics": False,
             "calib_cam_intrinsics": False, "calib_cam_timeoffset": False,
             "calib_imu_intrinsics": False, "calib_imu_g_sensitivity": False, "max_slam": 0,
             "max_msckf_in_update": 40}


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


def run_variant(est_opts, sim, variant):
    """Run one variant; per-frame arrays ``t`` (true IMU time), ``p`` (estimated position),
    ``zupt`` (ZUPT applied), ``imu_det`` (IMU detector said rest; -1 when not evaluated)."""
    from openvins_py.runs.streams import simulation_stream
    from openvins_py.core.vio_manager import VioManager
    import copy

    opts = copy.deepcopy(est_opts)
    opts.zupt.try_zupt = variant != "off"
    vio = VioManager(opts)
    if variant == "seed":
        # OpenVINS's ZUPT: synthetic measurement only, mean not propagated, plain EKF update
        u = vio.updater_zupt
        u.velocity_sigma, u.onset, u.consider, u.propagation = None, False, None, "static"
    elif variant == "ours-ekf":
        # ours without holding the pose: IMU propagation, plain EKF update, no onset test
        u = vio.updater_zupt
        u.onset, u.consider, u.propagation = False, None, "imu"
    vio.initialize_with_gt(sim.get_state(float(sim.imu_times[0])))
    rows = []
    wall0 = time.perf_counter()
    for msg in simulation_stream(sim, opts.calib_camimu_dt):
        if msg[0] == "imu":
            vio.feed_measurement_imu(msg[1], msg[2], msg[3])
            continue
        _, t_cam, cam_ids, feats = msg
        if not vio.feed_measurement_simulation(t_cam, cam_ids, feats):
            continue
        det = -1
        upd = vio.updater_zupt
        if upd is not None and upd.last_decision.timestamp == t_cam and not upd.last_decision.skipped:
            d = upd.last_decision
            det = int(d.imu_passed and d.velocity_passed)
        t_true = t_cam + sim.true_calib_dt
        rows.append((t_true, *vio.state.imu.value[4:7], vio.last_zupt, det,
                     *sim.get_state(t_true)[5:8]))
    wall = time.perf_counter() - wall0
    R = np.array(rows)
    return {"t": R[:, 0], "p": R[:, 1:4], "zupt": R[:, 4].astype(bool), "det": R[:, 5].astype(int),
            "p_true": R[:, 6:9], "wall": wall, "frames": len(R)}


def stretch_drift(run, t0, t1):
    """Over the frames in [t0, t1]: ``(end - start, max excursion from the start, max excursion
    from the first ZUPT frame ("held"), |error| at start, |error| at end)`` of the estimated
    position (m)."""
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(DATA), help="workspace data folder")
    ap.add_argument("--duration", type=float, default=None, help="simulate only this many seconds")
    ap.add_argument("--variants", default="off,seed,ours-ekf,ours")
    ap.add_argument("--seed", type=int, default=None, help="measurement seed")
    ap.add_argument("--still-speed", type=float, default=1e-3, help="true rest speed [m/s]")
    args = ap.parse_args(argv)
    data = Path(args.data)
    config = data / "openvins_configs" / "rpng_sim" / "estimator_config.yaml"
    traj = data / "trajectories" / "udel_gore_zupt.txt"
    if not (config.exists() and traj.exists()):
        print(f"acceptance_zupt: missing {config} or {traj}", file=sys.stderr)
        return 2
    from openvins_py.cli.run_simulation import build_simulation

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est_opts, sim = build_simulation(config, traj, args.seed, args.duration, dict(OVERRIDES))
    print(f"# config {config} --set " + " --set ".join(f"{k}={v}" for k, v in OVERRIDES.items())
          + " (+ try_zupt per variant)")
    print(f"# zupt options: {est_opts.zupt}")
    stretches, t_imu, speed = true_stretches(sim, args.still_speed)
    t_first = float(np.loadtxt(traj, comments="#")[0, 0])
    runs = {}
    for v in args.variants.split(","):
        runs[v] = run_variant(est_opts, sim, v)
        r = runs[v]
        print(f"# {v}: {r['frames']} frames, {r['wall']:.0f} s ({1e3 * r['wall'] / r['frames']:.1f} "
              f"ms/frame), {int(r['zupt'].sum())} ZUPT frames")

    print("\nper stretch, in cm: end = |p(end) - p(start)|, max = largest |p - p(start)|, held ="
          " largest move after the first ZUPT frame, err = |p - p_true| at start > end")
    print("stretch  t0-t1 [s from traj start]  len [s] | " + " | ".join(
        f"{v:>4s}: end   max  held  err" for v in runs))
    worst = {v: [0.0, float("nan")] for v in runs}
    for i, (t0, t1) in enumerate(stretches):
        cells = []
        for v, r in runs.items():
            end, mx, held, e0, e1 = stretch_drift(r, t0, t1)
            worst[v][0] = max(worst[v][0], mx)
            worst[v][1] = np.nanmax([worst[v][1], held]) if np.isfinite(held) else worst[v][1]
            cells.append(f"{100 * end:5.2f} {100 * mx:5.2f} {100 * held:5.2f} "
                         f"{100 * e0:4.1f}>{100 * e1:4.1f}")
        print(f"{i + 1:6d}  {t0 - t_first:7.2f}-{t1 - t_first:7.2f}          {t1 - t0:5.2f} | "
              + " | ".join(cells))
    print("worst max / held [cm]: " + ", ".join(f"{v} {100 * w[0]:.2f} / {100 * w[1]:.2f}"
                                                 for v, w in worst.items()))

    for v, r in runs.items():
        if v == "off":
            continue
        ev = r["det"] >= 0
        # truth label per frame: at rest over the whole interval since the previous frame
        truth = np.zeros(r["frames"], dtype=bool)
        for k in range(r["frames"]):
            t_prev = r["t"][k - 1] if k > 0 else r["t"][k] - 0.1
            sel = (t_imu >= t_prev) & (t_imu <= r["t"][k])
            truth[k] = bool(sel.any() and np.all(speed[sel] < args.still_speed))
        det = r["det"] == 1
        e = np.linalg.norm(r["p"] - r["p_true"], axis=1)
        agree = np.mean(det[ev] == truth[ev]) if ev.any() else float("nan")
        tp = np.sum(det & truth & ev)
        print(f"{v}: IMU detection agrees with truth in {100 * agree:.1f} % of {int(ev.sum())} "
              f"frames; at-rest frames detected {tp}/{int(np.sum(truth & ev))}, false detections "
              f"{int(np.sum(det & ~truth & ev))}/{int(np.sum(~truth & ev))}")
    for v, r in runs.items():
        e = np.linalg.norm(r["p"] - r["p_true"], axis=1)
        print(f"{v}: position error RMSE {100 * np.sqrt(np.mean(e ** 2)):.1f} cm, final "
              f"{100 * e[-1]:.1f} cm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
