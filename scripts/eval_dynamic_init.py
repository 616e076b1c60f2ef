#!/usr/bin/env python
"""Evaluate the dynamic initializer on windows along a simulated trajectory.

    python scripts/eval_dynamic_init.py CONFIG [--traj FILE] [--seed N] [--windows K]
                                        [--json FILE] [--mono] [--static]

CONFIG is an OpenVINS-style ``estimator_config.yaml``; the simulator (``openvins_py.sim``)
generates IMU and feature tracks on ``--traj`` (default: the config's ``sim_traj_path``,
relative to the config folder). ``--seed`` sets ``sim_seed_measurements``.

Dynamic mode (default): ``K`` windows of ``init_window_time`` seconds, evenly spread over the
windows whose true rotation reaches ``init_dyn_min_deg`` ("enough motion"). Each window gets
the IMU readings and the feature tracks of its frames (raw pixels and their undistortion);
the per-window errors against the truth at the newest frame are printed for the linear step
and after the MLE: gravity direction [deg], IMU-frame velocity [m/s], bias norms, timing, and
the 6-dof orientation-velocity NEES of the returned covariance (before/after inflation).
``--json`` writes ``{"windows", "succeeded", "linear": {grav_deg_median, vel_mps_median,
bg_median, ba_median}, "mle": {...}, "nees": {...}, "per_window": [...]}``.

Static mode (``--static``): on a trajectory with stationary stretches (e.g.
``udel_gore_zupt.txt``) the static initializer is called at every camera frame from the start
of each stationary stretch; reported: detection latency after the motion starts, roll/pitch
(gravity direction) error and bias errors at the returned state.
"""
import argparse
import json
import os
import sys
import time
from pathlib import Path

# Small dense LAPACK calls (QR, Cholesky of ~100x100) are 10-100x slower with OpenBLAS
# threads on a shared machine: run BLAS single-threaded unless the caller says otherwise.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from openvins_py.cam import make_camera  # noqa: E402
from openvins_py.init.dynamic_init import DynamicInitializer  # noqa: E402
from openvins_py.init.metrics import nees_ori_vel, state_errors  # noqa: E402
from openvins_py.init.static_init import StaticInitializer  # noqa: E402
from openvins_py.sim.simulator import Simulator  # noqa: E402
from openvins_py.utils.quat_ops import log_so3, quat_2_rot  # noqa: E402

KEYS = ("grav_deg", "vel_mps", "bg", "ba")


def _resolve(path, config):
    p = Path(path)
    return p if p.is_absolute() else (Path(config).resolve().parent / p).resolve()


def _load(args):
    from openvins_py.core.options import load_config
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        opts = load_config(args.config)
    traj = Path(args.traj).resolve() if args.traj else _resolve(opts.sim.sim_traj_path, args.config)
    if not traj.is_file():
        sys.exit(f"test_dynamic_init: trajectory not found: {traj} (use --traj)")
    if args.seed is not None:
        opts.sim.sim_seed_measurements = int(args.seed)
    if args.mono:
        opts.sim.max_cameras = 1
    if args.static:
        opts.sim.sim_distance_threshold = 0.0  # keep the stationary start
    if args.max_features is not None:
        opts.init.init_max_features = int(args.max_features)
    return opts, traj


class SimData:
    """The simulator's measurements as arrays, with undistorted tracks."""

    def __init__(self, sim):
        self.sim = sim
        t, w, a = sim.generate_imu()
        self.imu = np.ascontiguousarray(np.column_stack([t, w, a]))
        self.cams = sim.perturbed_cameras
        self.dt = float(sim.perturbed_calib_dt)
        models = [make_camera(c.model, c.intrinsics, c.distortion, c.resolution) for c in self.cams]
        self.frames = []
        for k in range(sim.num_frames):
            t_cam, t_imu, per_cam = sim.camera_frame(k)
            entry = []
            for ci, (ids, uv) in enumerate(per_cam):
                uvn = models[ci].undistort(np.ascontiguousarray(uv)) if len(ids) else np.zeros((0, 2))
                ok = np.all(np.isfinite(uvn), axis=1)
                entry.append((ids[ok], uv[ok], uvn[ok]))
            self.frames.append((t_cam, t_imu, entry))
        self.frame_t_imu = np.array([f[1] for f in self.frames])

    def truth(self, t):
        return self.sim.get_state(t)[1:]

    def window(self, k_end, window_time):
        """IMU readings and feature tracks of the frames in the window ending at frame k_end."""
        t_end = self.frame_t_imu[k_end]
        ks = np.nonzero((self.frame_t_imu >= t_end - window_time - 1e-6)
                        & (self.frame_t_imu <= t_end + 1e-9))[0]
        tracks = {}
        for k in ks:
            t_cam = self.frames[k][0]
            for ci, (ids, uv, uvn) in enumerate(self.frames[k][2]):
                for i in range(len(ids)):
                    per = tracks.setdefault(int(ids[i]), {}).setdefault(ci, ([], [], []))
                    per[0].append(t_cam)
                    per[1].append(uv[i])
                    per[2].append(uvn[i])
        feats = {fid: {ci: (np.array(v[0]), np.array(v[1]), np.array(v[2]))
                       for ci, v in pc.items()} for fid, pc in tracks.items()}
        t0 = t_end - window_time
        m = (self.imu[:, 0] >= t0 - 0.1) & (self.imu[:, 0] <= t_end + 1e-9)
        return np.ascontiguousarray(self.imu[m]), feats, ks

    def true_rotation_deg(self, k_end, window_time, num_pose):
        """Largest true rotation from the first of the ``num_pose`` evenly spaced frames of
        the window (the frames the initializer picks) to the others [deg]."""
        t_end = self.frame_t_imu[k_end]
        targets = t_end - window_time + window_time / (num_pose - 1) * np.arange(num_pose)
        ks = [int(np.argmin(np.abs(self.frame_t_imu - tg))) for tg in targets]
        R0 = quat_2_rot(self.truth(self.frame_t_imu[ks[0]])[0:4])
        best = 0.0
        for k in ks[1:]:
            R = quat_2_rot(self.truth(self.frame_t_imu[k])[0:4])
            best = max(best, float(np.degrees(np.linalg.norm(log_so3(np.ascontiguousarray(R @ R0.T))))))
        return best


def _median(rows, stage, key):
    vals = [r[stage][key] for r in rows if r.get(stage)]
    return float(np.median(vals)) if vals else None


def _bias_priors(args, iopt, sim):
    """MLE bias prior std devs: the config's ``init_dyn_prior_sigma_bg/ba``, a number, or
    ``sim``: the spread the simulated biases reach by the end of the trajectory (they start
    at zero, the guess, and random-walk with the IMU's bias densities)."""
    span = float(sim.end_time - sim.start_time)
    noises = sim.options.imu_noises
    out = []
    for value, config_value, density in ((args.prior_bg, iopt.init_dyn_prior_sigma_bg, noises.sigma_wb),
                                         (args.prior_ba, iopt.init_dyn_prior_sigma_ba, noises.sigma_ab)):
        if value is None:
            out.append(float(config_value))
        elif value == "sim":
            out.append(float(density * np.sqrt(span)))
        else:
            out.append(float(value))
    return out


def run_dynamic(args, opts, traj):
    sim = Simulator(opts.sim, traj_path=str(traj))
    data = SimData(sim)
    iopt = opts.init
    iopt.cameras = data.cams
    W = float(iopt.init_window_time)
    prior_bg, prior_ba = _bias_priors(args, iopt, sim)
    init = DynamicInitializer(iopt, prior_sigma_bg=prior_bg, prior_sigma_ba=prior_ba)
    # candidate windows: one per frame with a full window of data before it
    first = np.searchsorted(data.frame_t_imu, data.frame_t_imu[0] + W + 0.15)
    cand = np.arange(first, len(data.frames), max(1, int(round(0.5 * sim.options.sim_freq_cam))))
    eligible = []
    for k in cand:
        rot = data.true_rotation_deg(k, W, int(iopt.init_dyn_num_pose))
        if rot >= iopt.init_dyn_min_deg:
            eligible.append((k, rot))
    if not eligible:
        sys.exit("test_dynamic_init: no window with enough rotation on this trajectory")
    pick = np.unique(np.round(np.linspace(0, len(eligible) - 1, min(args.windows, len(eligible))))
                     .astype(int))
    rows = []
    # warm-up call (compiles/loads the kernels) so that the timing of window 1 is fair
    imu_w, feats_w, _ = data.window(eligible[pick[0]][0], W)
    init.initialize(imu_w, feats_w, time_offset=data.dt)
    print(f"# {traj.name}: {len(data.frames)} frames, {len(eligible)}/{len(cand)} candidate "
          f"windows with >= {iopt.init_dyn_min_deg} deg; evaluating {len(pick)}")
    print(f"{'win':>3} {'t_end':>8} {'rot':>5} | {'lin_g':>6} {'lin_v':>6} | {'mle_g':>6} "
          f"{'mle_v':>6} {'mle_bg':>7} {'mle_ba':>6} | {'nees':>6} {'ms':>6} {'it':>3} reason")
    for wi, p in enumerate(pick):
        k, rot = eligible[p]
        imu_w, feats_w, _ = data.window(k, W)
        t_end = float(data.frame_t_imu[k])
        t0 = time.perf_counter()
        res = init.initialize(imu_w, feats_w, time_offset=data.dt)
        wall = time.perf_counter() - t0
        row = {"window": wi, "t_end": t_end - data.frame_t_imu[0], "true_rot_deg": rot,
               "success": res is not None, "reason": init.reason, "wall_s": wall}
        if res is not None:
            truth = data.truth(res.timestamp)
            row["linear"] = state_errors(res.linear_result["imu_state"], truth)
            row["mle"] = state_errors(res.imu_state, truth)
            row["nees"] = nees_ori_vel(res, data.truth)
            row["timing"] = {k2: float(v) for k2, v in res.timing.items()}
            mi = res.linear_result["mle"]
            row["mle_info"] = {"iterations": mi["iterations"], "status": mi["status"],
                               "rcond": mi["rcond"], "cost0": mi["cost0"], "cost": mi["cost"]}
            row["num_features"] = len(res.features)
            print(f"{wi:3d} {row['t_end']:8.2f} {rot:5.1f} | {row['linear']['grav_deg']:6.3f} "
                  f"{row['linear']['vel_mps']:6.3f} | {row['mle']['grav_deg']:6.3f} "
                  f"{row['mle']['vel_mps']:6.3f} {row['mle']['bg']:7.4f} {row['mle']['ba']:6.3f} | "
                  f"{row['nees']['raw']:6.2f} {1e3 * wall:6.0f} {mi['iterations']:3d}")
        else:
            print(f"{wi:3d} {row['t_end']:8.2f} {rot:5.1f} | failed: {init.reason}")
        rows.append(row)
    ok = [r for r in rows if r["success"]]
    summary = {
        "trajectory": traj.name, "config": str(Path(args.config).resolve()),
        "seed": int(opts.sim.sim_seed_measurements), "cameras": len(data.cams),
        "init_max_features": int(iopt.init_max_features),
        "prior_sigma_bg": prior_bg, "prior_sigma_ba": prior_ba,
        "windows": len(rows), "succeeded": len(ok),
        "linear": {f"{k}_median": _median(ok, "linear", k) for k in KEYS},
        "mle": {f"{k}_median": _median(ok, "mle", k) for k in KEYS},
        "nees": {"ori_vel_dim": 6,
                 "raw_mean": float(np.mean([r["nees"]["raw"] for r in ok])) if ok else None,
                 "inflated_mean": float(np.mean([r["nees"]["inflated"] for r in ok])) if ok else None},
        "timing": {"total_median_s": float(np.median([r["timing"]["total"] for r in ok])) if ok else None,
                   "mle_median_s": float(np.median([r["timing"]["mle"] for r in ok])) if ok else None,
                   "total_max_s": float(np.max([r["timing"]["total"] for r in ok])) if ok else None},
        "per_window": rows,
    }
    print(f"# succeeded {len(ok)}/{len(rows)}")
    for stage in ("linear", "mle"):
        s = summary[stage]
        print(f"# {stage:6s} median: grav {s['grav_deg_median']:.3f} deg, vel "
              f"{s['vel_mps_median']:.4f} m/s, bg {s['bg_median']:.5f}, ba {s['ba_median']:.4f}")
    print(f"# NEES (6 dof) mean: raw {summary['nees']['raw_mean']:.2f}, inflated "
          f"{summary['nees']['inflated_mean']:.3f}; time median {summary['timing']['total_median_s']:.3f} s"
          f" (mle {summary['timing']['mle_median_s']:.3f} s), max {summary['timing']['total_max_s']:.3f} s")
    return summary


def run_static(args, opts, traj):
    sim = Simulator(opts.sim, traj_path=str(traj))
    t, w, a = sim.generate_imu()
    imu = np.ascontiguousarray(np.column_stack([t, w, a]))
    states = sim.get_states(t)
    speed = np.linalg.norm(states[:, 8:11], axis=1)
    rate = np.linalg.norm(sim.imu_w_true, axis=1)
    still = (speed < 1e-3) & (rate < 1e-3)
    iopt = opts.init
    W = float(iopt.init_window_time)
    init = StaticInitializer(iopt)
    # stationary stretches longer than the window
    edges = np.diff(still.astype(int))
    starts = list(np.nonzero(edges == 1)[0] + 1)
    if still[0]:
        starts = [0] + starts
    ends = list(np.nonzero(edges == -1)[0] + 1)
    rows = []
    cam_t = sim.cam_times_imu
    for s in starts:
        e = next((x for x in ends if x > s), None)
        if e is None or t[e] - t[s] < W:
            continue
        t_move = t[e]
        res = None
        t_detect = None
        for tc in cam_t[(cam_t >= t[s] + 0.5 * W) & (cam_t <= t_move + 3.0)]:
            m = (t >= t[s]) & (t <= tc + 1e-9)
            res = init.initialize(imu[m], wait_for_jerk=True)
            if res is not None:
                t_detect = tc
                break
        row = {"still_start": float(t[s] - t[0]), "motion_start": float(t_move - t[0]),
               "success": res is not None, "reason": init.reason}
        if res is not None:
            truth = sim.get_state(res.timestamp)[1:]
            err = state_errors(res.imu_state, truth)
            Re = quat_2_rot(res.imu_state[0:4])
            row.update({"latency_s": float(t_detect - t_move), "state_time_before_motion_s":
                        float(t_move - res.timestamp), "tilt_deg": err["grav_deg"],
                        "bg_err": err["bg"],
                        "ba_along_g_err": float((res.imu_state[13:16] - truth[13:16]) @ Re[:, 2])})
            print(f"still from {row['still_start']:7.2f} s, motion at {row['motion_start']:7.2f} s: "
                  f"init {row['latency_s']:+.2f} s after, tilt {err['grav_deg']:.3f} deg, "
                  f"bg err {err['bg']:.2e}, ba(along g) err {row['ba_along_g_err']:+.4f}")
        else:
            print(f"still from {row['still_start']:7.2f} s: no init ({init.reason})")
        rows.append(row)
    ok = [r for r in rows if r["success"]]
    return {"trajectory": traj.name, "mode": "static", "stretches": len(rows),
            "succeeded": len(ok),
            "latency_max_s": max((r["latency_s"] for r in ok), default=None),
            "tilt_max_deg": max((r["tilt_deg"] for r in ok), default=None),
            "per_stretch": rows}


def _prior_arg(text):
    if text == "sim":
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number or 'sim', got {text!r}")
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number or 'sim', got {text!r}")
    return value


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", help="estimator_config.yaml (Kalibr files beside it)")
    ap.add_argument("--traj", help="trajectory file (TUM), replaces sim_traj_path")
    ap.add_argument("--seed", type=int, help="sim_seed_measurements (IMU and pixel noise)")
    ap.add_argument("--windows", type=int, default=50, help="number of windows (default 50)")
    ap.add_argument("--json", help="write the summary and per-window results here")
    ap.add_argument("--mono", action="store_true", help="use only cam0")
    ap.add_argument("--static", action="store_true", help="evaluate the static initializer")
    ap.add_argument("--max-features", type=int, help="override init_max_features")
    ap.add_argument("--prior-bg", type=_prior_arg, default=None,
                    help="MLE prior std of the gyro bias [rad/s]: a number, or 'sim' (the "
                         "simulated bias spread at the trajectory end); default: the config's "
                         "init_dyn_prior_sigma_bg")
    ap.add_argument("--prior-ba", type=_prior_arg, default=None,
                    help="MLE prior std of the accel bias [m/s^2]: a number or 'sim'; "
                         "default: the config's init_dyn_prior_sigma_ba")
    args = ap.parse_args(argv)
    opts, traj = _load(args)
    summary = run_static(args, opts, traj) if args.static else run_dynamic(args, opts, traj)
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
