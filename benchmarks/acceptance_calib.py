#!/usr/bin/env python
"""Online camera calibration acceptance runs (issue "SLAM features, online camera calibration").

    python benchmarks/acceptance_calib.py [--seeds 1 2 3] [--cases sim nocalib rec] [--out DIR]
                                          [--duration S] [--max-slam N]
    python benchmarks/acceptance_calib.py --imu [--seeds 1 2 3] [--out DIR] [--duration S]

``--imu`` (issue 17 item 1, IMU intrinsics): the same mono case with every camera and IMU
calibration on (``calib_imu_intrinsics``, ``calib_imu_g_sensitivity``: D_w, D_a, T_g and
R_GYROtoIMU of the config's kalibr IMU model), ``sim_do_perturbation: true`` (cameras and IMU
intrinsics), ``max_slam 50``; per seed ATE, NEES, ms/frame and the final IMU intrinsic errors
(largest |entry| of D_w, D_a, T_g; angle of R_GYROtoIMU), then the mean against OpenVINS C++
(``OV_IMU``) with the issue's criteria: ATE <= 1.3x, NEES in [0.5, 6], errors <= 1.5x. Per
seed a ``D_a`` line (the entry with the largest error, error / std of every entry, the final
std), and at the end what a consistent filter with the runs' own final std gives for the
largest-|entry| figures (mean +- sd of the mean over the seeds, seeded Monte Carlo): the
figure's spread from seed to seed, to read a mean against its bound.

The case is ``udel_gore.txt`` with cam0 of the workspace's ``rpng_sim`` config (mono radtan),
``max_slam 0`` (``--max-slam`` to change), ``max_msckf_in_update 40``; per seed ``N`` the
measurement seed is ``N`` and the perturbation seed ``sim_seed_preturb = N``.

Cases (one row per seed and case):

``sim``      ``sim_do_perturbation: true`` and extrinsics, intrinsics and time offset estimated
             (the OpenVINS simulator's perturbation: 0.001 rad, 1 cm, 1 px, 0.005, 10 ms std).
``nocalib``  the same perturbed start with all three calibrations off (ATE comparison).
``rec``      a recording made with the true calibration (``run_simulation.py --export DIR
             --no-estimate``, perturbation off) estimated by ``run_recording.py --calib config``
             from a config whose Kalibr file is wrong by ~0.4 deg, 2 cm, 1.5 px and 15 ms
             (``WRONG`` below), with large calibration priors (``REC_PRIORS``).

Columns: ATE (SE(3)-aligned RMSE), and per calibration the initial and final error (rotation:
angle of ``R_true R_est^T``; position: norm; focal/center: largest of the two pixels; time
offset: absolute) with ``3s`` = the largest ratio |error| / (3 std) over the components of the
final row (< 1 means every component ends inside its 3-sigma bound). ``PASS`` requires
rotation < 0.1 deg, position < 0.5 cm, focal and center < 0.5 px, time offset < 0.5 ms and
every ratio < 1 (calibrated cases only).
"""
import argparse
import json
import math
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SHARED = REPO.parent / "shared" / "data"
CONFIG_DIR = SHARED / "openvins_configs" / "rpng_sim"
TRAJ = SHARED / "trajectories" / "udel_gore.txt"

BASE = ["max_cameras=1", "use_stereo=false", "calib_imu_intrinsics=false",
        "calib_imu_g_sensitivity=false", "max_msckf_in_update=40"]
CALIB_ON = ["calib_cam_extrinsics=true", "calib_cam_intrinsics=true", "calib_cam_timeoffset=true"]
CALIB_OFF = ["calib_cam_extrinsics=false", "calib_cam_intrinsics=false",
             "calib_cam_timeoffset=false"]

# Error of the "rec" case's config: R_ItoC <- exp(rot) R_ItoC, p_IinC += pos, intrinsics +=,
# timeshift += (the estimate has to move the offset UP, i.e. the filter asks for IMU readings
# later than the frame was delivered for: the runner must wait for them).
_AXIS = np.array([1.0, -2.0, 1.5]) / np.linalg.norm([1.0, -2.0, 1.5])
WRONG = {"rot": math.radians(0.4) * _AXIS, "pos": 0.02 * np.array([0.6, -0.6, 0.52915026]),
         "intrinsics": np.array([1.5, -1.5, 1.5, -1.5]), "timeshift": -0.015}
REC_PRIORS = {"prior_std_ext_ori": 0.01, "prior_std_ext_pos": 0.03,
              "prior_std_focal_center": 2.0, "prior_std_timeoffset": 0.02}

LIMITS = {"rot_deg": 0.1, "pos_cm": 0.5, "focal_px": 0.5, "center_px": 0.5, "dt_ms": 0.5}


# ----------------------------------------------------------------------------- evaluation
def _rot_err(q_est, q_true):
    from openvins_py.utils.quat_ops import log_so3, quat_2_rot
    R_e = quat_2_rot(np.ascontiguousarray(q_est, dtype=np.float64))
    R_t = quat_2_rot(np.ascontiguousarray(q_true, dtype=np.float64))
    return log_so3(np.ascontiguousarray(R_t @ R_e.T))


def calibration_errors(run_dir, row=-1, cam=0):
    """Calibration errors of one row of a run's state files.

    Returns a dict of per-component errors (``rot`` rad (3), ``pos`` m (3), ``focal`` px (2),
    ``center`` px (2), ``dist`` (4), ``dt`` s (1)) and the matching standard deviations under
    ``std_<name>`` (from ``state_std.txt``; zero when not estimated).
    Column layout: ``core/output.py`` (``full_state_header`` / ``full_std_header``).
    """
    run_dir = Path(run_dir)
    E = np.atleast_2d(np.loadtxt(run_dir / "state_estimate.txt"))[row]
    G = np.atleast_2d(np.loadtxt(run_dir / "state_groundtruth.txt"))[row]
    S = np.atleast_2d(np.loadtxt(run_dir / "state_std.txt"))[row]
    e0 = 1 + 16 + 2 + 15 * cam       # timestamp, imu, t_offset, num_cams, previous cameras
    s0 = 1 + 15 + 2 + 14 * cam
    intr = E[e0:e0 + 8] - G[e0:e0 + 8]
    out = {"t": E[0], "dt": np.array([E[17] - G[17]]), "std_dt": S[16:17],
           "focal": intr[0:2], "center": intr[2:4], "dist": intr[4:8],
           "std_focal": S[s0:s0 + 2], "std_center": S[s0 + 2:s0 + 4], "std_dist": S[s0 + 4:s0 + 8],
           "rot": _rot_err(E[e0 + 8:e0 + 12], G[e0 + 8:e0 + 12]),
           "pos": E[e0 + 12:e0 + 15] - G[e0 + 12:e0 + 15],
           "std_rot": S[s0 + 8:s0 + 11], "std_pos": S[s0 + 11:s0 + 14]}
    return out


def summarize(err):
    """Scalar figures of :func:`calibration_errors`: sizes in deg / cm / px / ms and the largest
    |error| / (3 std) over the components of every calibration (inf where std is zero)."""
    def ratio(name):
        std = err[f"std_{name}"]
        e = np.abs(err[name])
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(std > 0, e / (3 * std), np.inf)
        return float(np.max(r))
    return {"rot_deg": math.degrees(float(np.linalg.norm(err["rot"]))),
            "pos_cm": 100 * float(np.linalg.norm(err["pos"])),
            "focal_px": float(np.max(np.abs(err["focal"]))),
            "center_px": float(np.max(np.abs(err["center"]))),
            "dt_ms": 1e3 * abs(float(err["dt"][0])),
            "ratio3s": max(ratio(n) for n in ("rot", "pos", "focal", "center", "dt"))}


# ----------------------------------------------------------------------------- cases
def run_simulation_case(seed, calibrate, out_dir, duration=None, max_slam=0):
    from openvins_py.cli.common import parse_overrides
    from openvins_py.cli.run_simulation import build_simulation, run_estimator_on_simulation
    sets = BASE + (CALIB_ON if calibrate else CALIB_OFF) + [
        f"max_slam={max_slam}", "sim_do_perturbation=true", f"sim_seed_preturb={seed}"]
    est, sim = build_simulation(str(CONFIG_DIR / "estimator_config.yaml"), str(TRAJ), seed,
                                duration, parse_overrides(sets))
    s = run_estimator_on_simulation(est, sim, str(out_dir))
    return {k: v for k, v in s.as_dict().items() if k != "vio"}


def write_wrong_config(out_dir, wrong=WRONG, priors=REC_PRIORS, src=CONFIG_DIR):
    """Copy ``src``'s configs into ``out_dir`` with cam0's Kalibr calibration wrong by ``wrong``
    and the calibration priors ``priors`` in the estimator config; returns the config path."""
    from openvins_py.utils.quat_ops import exp_so3
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    text = (src / "kalibr_imucam_chain.yaml").read_text()
    body = "\n".join(l for l in text.splitlines() if not l.startswith("%YAML"))
    chain = yaml.safe_load(body)
    cam = chain["cam0"]
    T = np.array(cam["T_imu_cam"], dtype=np.float64)          # T_CtoI
    R_ItoC, p_IinC = T[:3, :3].T, -T[:3, :3].T @ T[:3, 3]
    R_ItoC = exp_so3(np.ascontiguousarray(wrong["rot"])) @ R_ItoC
    p_IinC = p_IinC + wrong["pos"]
    T[:3, :3] = R_ItoC.T
    T[:3, 3] = -R_ItoC.T @ p_IinC
    cam["T_imu_cam"] = [[float(v) for v in r] for r in T]
    cam["intrinsics"] = [float(v) for v in np.asarray(cam["intrinsics"], float) + wrong["intrinsics"]]
    cam["timeshift_cam_imu"] = float(cam.get("timeshift_cam_imu", 0.0)) + wrong["timeshift"]
    (out_dir / "kalibr_imucam_chain.yaml").write_text(
        "%YAML:1.0\n" + yaml.safe_dump(chain, sort_keys=False, default_flow_style=None))
    (out_dir / "kalibr_imu_chain.yaml").write_text((src / "kalibr_imu_chain.yaml").read_text())
    lines = [l for l in (src / "estimator_config.yaml").read_text().splitlines()
             if l.split(":")[0].strip() not in priors]
    lines += [f"{k}: {v}" for k, v in priors.items()]
    path = out_dir / "estimator_config.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def run_recording_case(seed, out_dir, duration=None, max_slam=0):
    """Export a true-calibration recording, then estimate it from the wrong config."""
    from openvins_py.cli import run_recording, run_simulation
    out_dir = Path(out_dir)
    rec = out_dir / "recording"
    sets = BASE + [f"max_slam={max_slam}", "sim_do_perturbation=false"]
    argv = [str(CONFIG_DIR / "estimator_config.yaml"), "--traj", str(TRAJ), "--seed", str(seed),
            "--export", str(rec), "--no-estimate"]
    if duration:
        argv += ["--duration", str(duration)]
    for s in sets:
        argv += ["--set", s]
    if run_simulation.main(argv) != 0:
        raise RuntimeError("acceptance_calib: exporting the recording failed")
    cfg = write_wrong_config(out_dir / "wrong_config")
    argv = [str(cfg), str(rec), "--calib", "config", "--out", str(out_dir / "run")]
    for s in BASE + CALIB_ON + [f"max_slam={max_slam}"]:
        argv += ["--set", s]
    summary_json = out_dir / "summary.json"
    argv += ["--json", str(summary_json)]
    code = run_recording.main(argv)
    if not summary_json.is_file():
        return {"error": f"run_recording exited with {code} before the run",
                "ate_pos": float("nan"), "ate_ori": float("nan")}
    return {k: (float("nan") if v is None else v) for k, v in json.loads(summary_json.read_text()).items()}


# ----------------------------------------------------------------------------- --imu
IMU_ON = ["calib_imu_intrinsics=true", "calib_imu_g_sensitivity=true"]
# OpenVINS C++ on this case (issue 17, mean of seeds 1-3, measured on this machine).
OV_IMU = {"ate_pos": 0.078, "ate_ori": 0.34, "nees_pos": 1.73, "nees_ori": 1.05, "ms_per_frame": 13.3,
          "dw": 5.7e-4, "da": 1.8e-3, "tg": 9.8e-5, "rot_deg": 0.098}
IMU_ERR_KEYS = ("dw", "da", "tg", "rot_deg")


def imu_intrinsic_errors(run_dir, row=-1):
    """Errors of one row of a run's state files: the largest |entry| of D_w, D_a, T_g and the
    angle [deg] of the model's calibrated rotation (R_GYROtoIMU kalibr, R_ACCtoIMU rpng), with the
    largest |error| / (3 std) over all of them (``ratio3s``)."""
    from openvins_py.eval.loaders import load_state, load_state_std
    run_dir = Path(run_dir)
    E, G = load_state(run_dir / "state_estimate.txt"), load_state(run_dir / "state_groundtruth.txt")
    S = load_state_std(run_dir / "state_std.txt")
    kalibr = int(E.imu_model[row]) == 0
    q = "q_GYROtoIMU" if kalibr else "q_ACCtoIMU"
    rot = _rot_err(getattr(E, q)[row], getattr(G, q)[row])
    errs = {k: getattr(E, k)[row] - getattr(G, k)[row] for k in ("dw", "da", "tg")}
    stds = {k: getattr(S, k)[row] for k in ("dw", "da", "tg")}
    errs["rot"], stds["rot"] = rot, getattr(S, q)[row]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = max(float(np.max(np.where(stds[k] > 0, np.abs(errs[k]) / (3 * stds[k]), np.inf)))
                    for k in errs)
    return {"dw": float(np.max(np.abs(errs["dw"]))), "da": float(np.max(np.abs(errs["da"]))),
            "tg": float(np.max(np.abs(errs["tg"]))), "rot_deg": math.degrees(float(np.linalg.norm(rot))),
            "ratio3s": ratio, "model": "kalibr" if kalibr else "rpng",
            "z": {k: errs[k] / stds[k] for k in ("dw", "da", "tg")},
            "std": {k: stds[k] for k in ("dw", "da", "tg")}}


def expected_max_abs(std, n_seeds=1, draws=120000, seed=0):
    """Mean and standard deviation of the mean over ``n_seeds`` runs of ``max_k |e_k|`` for
    independent ``e_k ~ N(0, std_k^2)``: what a consistent filter with these final standard
    deviations gives for a "largest |entry|" figure (correlations between the entries, not
    written out, would lower it a little). Seeded Monte Carlo."""
    z = np.random.default_rng(seed).standard_normal((draws * n_seeds, len(std)))
    m = np.abs(z * np.asarray(std, float)).max(axis=1).reshape(draws, n_seeds).mean(axis=1)
    return float(m.mean()), float(m.std())


def _entry_names(key, model):
    from openvins_py.utils.sensor_calib import TRI_INDEX, IMU_MODEL_CODES
    if key == "tg":
        return [f"Tg[{i},{j}]" for j in range(3) for i in range(3)]
    return [f"{'Dw' if key == 'dw' else 'Da'}[{i},{j}]" for i, j in TRI_INDEX[IMU_MODEL_CODES[model]]]


def run_imu_case(seed, out_dir, duration=None, max_slam=50):
    from openvins_py.cli.common import parse_overrides
    from openvins_py.cli.run_simulation import build_simulation, run_estimator_on_simulation
    sets = BASE + CALIB_ON + IMU_ON + [f"max_slam={max_slam}", "sim_do_perturbation=true",
                                       f"sim_seed_preturb={seed}"]
    est, sim = build_simulation(str(CONFIG_DIR / "estimator_config.yaml"), str(TRAJ), seed,
                                duration, parse_overrides(sets))
    s = run_estimator_on_simulation(est, sim, str(out_dir))
    return {k: v for k, v in s.as_dict().items() if k != "vio"}


def imu_verdicts(mean):
    """``[(criterion, value text, bound text, ok)]`` of the issue's acceptance on the means."""
    out = []
    for k, unit in (("ate_pos", "m"), ("ate_ori", "deg")):
        bound = 1.3 * OV_IMU[k]
        out.append((f"ATE {unit}", f"{mean[k]:.3f}", f"<= {bound:.3f} (1.3x {OV_IMU[k]})", mean[k] <= bound))
    for k in ("nees_pos", "nees_ori"):
        out.append((k.replace("_", " "), f"{mean[k]:.2f}", "in [0.5, 6]", 0.5 <= mean[k] <= 6.0))
    for k in IMU_ERR_KEYS:
        bound = 1.5 * OV_IMU[k]
        name = {"dw": "max|Dw|", "da": "max|Da|", "tg": "max|Tg|", "rot_deg": "R_IMUtoGYRO deg"}[k]
        out.append((f"final {name}", f"{mean[k]:.3g}", f"<= {bound:.3g} (1.5x {OV_IMU[k]:g})", mean[k] <= bound))
    return out


def main_imu(args, root):
    head = (f"{'seed':>4} {'ATE m':>7} {'ATE deg':>8} {'NEES p':>7} {'NEES o':>7} {'ms/fr':>6} "
            f"{'max|Dw| 0>end':>19} {'max|Da| 0>end':>19} {'max|Tg| 0>end':>19} {'R deg 0>end':>15} {'3s':>5}")
    print(head)
    rows, stds = [], []
    for seed in args.seeds:
        out = root / f"imu_seed{seed}"
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            s = run_imu_case(seed, out, args.duration, args.max_slam if args.max_slam else 50)
        e0, e1 = imu_intrinsic_errors(out, 0), imu_intrinsic_errors(out, -1)
        rows.append({**{k: s[k] for k in ("ate_pos", "ate_ori", "nees_pos", "nees_ori", "ms_per_frame")},
                     **{k: e1[k] for k in IMU_ERR_KEYS}})
        cells = [f"{seed:>4}", f"{s['ate_pos']:7.3f}", f"{s['ate_ori']:8.3f}", f"{s['nees_pos']:7.2f}",
                 f"{s['nees_ori']:7.2f}", f"{s['ms_per_frame']:6.1f}"]
        cells += [f"{e0[k]:9.2e}>{e1[k]:<9.2e}" for k in ("dw", "da", "tg")]
        cells += [f"{e0['rot_deg']:7.3f}>{e1['rot_deg']:<7.3f}", f"{e1['ratio3s']:5.2f}"]
        print(" ".join(cells) + f"   ({time.perf_counter() - t0:.0f} s)", flush=True)
        if s["error"]:
            print(f"     stopped early: {s['error']}")
        z, names = e1["z"]["da"], _entry_names("da", e1["model"])
        k = int(np.argmax(np.abs(z * e1["std"]["da"])))
        print(f"     D_a: largest {names[k]} ({z[k]:+.2f} std); err/std "
              + " ".join(f"{n} {v:+.2f}" for n, v in zip(names, z))
              + "; std " + " ".join(f"{v:.2g}" for v in e1["std"]["da"]))
        stds.append(e1["std"])
    mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    print(f"mean: ATE {mean['ate_pos']:.3f} m / {mean['ate_ori']:.3f} deg, NEES pos {mean['nees_pos']:.2f} "
          f"ori {mean['nees_ori']:.2f}, {mean['ms_per_frame']:.1f} ms/frame (OpenVINS {OV_IMU['ms_per_frame']}); "
          + ", ".join(f"{k} {mean[k]:.3g}" for k in IMU_ERR_KEYS))
    n = len(rows)
    print(f"expected from the filter's own final std (consistent filter, mean of {n} seeds): "
          + ", ".join("{} {:.3g} +- {:.2g}".format(k, *expected_max_abs(np.mean([s_[k] for s_ in stds], axis=0), n))
                      for k in ("dw", "da", "tg")))
    print(f"{'criterion':<22} {'mean':>10}  {'bound':<28} verdict")
    failures = 0
    for name, value, bound, ok in imu_verdicts(mean):
        failures += not ok
        print(f"{name:<22} {value:>10}  {bound:<28} {'PASS' if ok else 'FAIL'}")
    print(f"runs in {root}")
    return 1 if failures else 0


# ----------------------------------------------------------------------------- main
def _fmt_row(seed, case, s, e0, e1, extrap):
    f = lambda x: f"{x:.3f}" if math.isfinite(x) else "-"
    calibrated = case != "nocalib"
    ok = all(e1[k] < v for k, v in LIMITS.items()) and e1["ratio3s"] < 1.0 and not s["error"]
    verdict = ("PASS" if ok else "FAIL") if calibrated else ""
    cells = [f"{seed:>4}", f"{case:<8}", f"{s['ate_pos']:8.3f}", f"{s['ate_ori']:8.3f}"]
    for k in LIMITS:
        cells.append(f"{f(e0[k]):>7}>{f(e1[k]):<7}")
    cells += [f"{f(e1['ratio3s']):>6}" if calibrated else f"{'-':>6}", f"{extrap:>5}", verdict]
    return " ".join(cells)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--cases", nargs="+", choices=("sim", "nocalib", "rec"),
                    default=["sim", "nocalib", "rec"])
    ap.add_argument("--out", default=None, help="keep the run folders here")
    ap.add_argument("--duration", type=float, default=None, help="shorter runs (debugging)")
    ap.add_argument("--max-slam", type=int, default=0, help="SLAM landmarks (--imu: default 50)")
    ap.add_argument("--imu", action="store_true", help="the IMU intrinsics acceptance (see above)")
    args = ap.parse_args(argv)
    if not TRAJ.is_file():
        sys.exit(f"acceptance_calib: needs the workspace data in {SHARED}")
    from openvins_py.utils.threads import limit_blas_threads
    limit_blas_threads()
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="acc_calib_"))
    if args.imu:
        return main_imu(args, root)
    head = (f"{'seed':>4} {'case':<8} {'ATE m':>8} {'ATE deg':>8} " +
            " ".join(f"{k + ' 0>end':>15}" for k in LIMITS) + f" {'3s':>6} {'hold':>5}")
    print(head)
    print("limits (end): " + ", ".join(f"{k} < {v}" for k, v in LIMITS.items())
          + "; 3s = max |err|/(3 std) < 1; hold = IMU end-point holds (should be 0)")
    failures = 0
    for seed in args.seeds:
        for case in args.cases:
            out = root / f"{case}_seed{seed}"
            t0 = time.perf_counter()
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                if case == "rec":
                    s = run_recording_case(seed, out, args.duration, args.max_slam)
                    run_dir = out / "run"
                else:
                    s = run_simulation_case(seed, case == "sim", out, args.duration, args.max_slam)
                    run_dir = out
            holds = sum("does not cover" in str(w.message) for w in caught)
            e0 = summarize(calibration_errors(run_dir, 0))
            e1 = summarize(calibration_errors(run_dir, -1))
            row = _fmt_row(seed, case, s, e0, e1, holds)
            failures += row.endswith("FAIL")
            print(row + f"   ({time.perf_counter() - t0:.0f} s)", flush=True)
            if s["error"]:
                print(f"     stopped early: {s['error']}")
    print(f"runs in {root}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
