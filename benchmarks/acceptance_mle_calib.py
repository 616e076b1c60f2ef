#!/usr/bin/env python
"""``init_dyn_mle_opt_calib`` through the filter: the simulator perturbs the calibration given
to the estimator (``sim_do_perturbation``, OpenVINS's simulator stds), the filter estimates it
online (``calib_cam_*`` true) and starts from the dynamic initializer, whose MLE keeps the
perturbed calibration fixed (``false``) or refines it (``true``).

    python benchmarks/acceptance_mle_calib.py [--seeds 1 2 3] [--duration 30]
                                              [--config FILE] [--traj FILE] [--set KEY=VALUE ...]

Per seed (measurements and perturbation ``sim_seed_preturb`` both = seed) the same simulation
is run with both values. Printed: the calibration error at the hand-over (against the
simulator's truth) and its NEES against the hand-over covariance (the MLE's with ``true``, the
filter's prior with ``false``), the error at the end of the run, and ATE / NEES of the run (truth
moved onto the initializer's gauge, as ``acceptance_init.py``).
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

from openvins_py.cli.run_simulation import build_simulation, run_estimator_on_simulation  # noqa: E402
from openvins_py.utils.quat_ops import log_so3, quat_2_rot  # noqa: E402

CONFIG = REPO / "configs" / "sim_default" / "estimator_config.yaml"
TRAJ = REPO / "data" / "trajectories" / "handheld_walk.txt"
BASE = {"calib_cam_extrinsics": True, "calib_cam_intrinsics": True, "calib_cam_timeoffset": True,
        "sim_do_perturbation": True, "init_dyn_mle_max_time": 1e3}


def calib_errors(state, cams_true, dt_true):
    """Per camera ``[ori (3), pos (3), intr (8)]`` then the time offset, in the filter's error
    coordinates, and the matching covariance blocks (None where the state has no covariance)."""
    e, idx = [], []
    for c, cam in enumerate(cams_true):
        ext, intr = state.calib_IMUtoCAM[c], state.cam_intrinsics[c]
        R_e = quat_2_rot(ext.value[0:4])
        e += list(-log_so3(np.ascontiguousarray(quat_2_rot(cam.q_ItoC) @ R_e.T)))
        e += list(np.asarray(cam.p_IinC) - ext.value[4:7])
        e += list(cam.calib8 - intr.value)
        idx += list(range(ext.id, ext.id + 6)) + list(range(intr.id, intr.id + 8))
    e.append(dt_true - state.calib_dt_CAMtoIMU.value[0])
    idx.append(state.calib_dt_CAMtoIMU.id)
    e = np.array(e)
    P = state.Cov[np.ix_(idx, idx)] if min(idx) >= 0 else None
    return e, P


def summary(e):
    return (f"ori {np.degrees(np.linalg.norm(e[0:3])):.3f} deg, pos {1e3 * np.linalg.norm(e[3:6]):.1f} mm, "
            f"fc {np.abs(e[6:10]).max():.2f} px, dist {np.abs(e[10:14]).max():.4f}, "
            f"dt {1e3 * abs(e[-1]):.2f} ms")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--config", default=str(CONFIG))
    ap.add_argument("--traj", default=str(TRAJ))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    logging.getLogger("openvins_py").setLevel(logging.WARNING)
    warnings.simplefilter("ignore")
    from openvins_py.cli.common import parse_overrides
    extra = parse_overrides(a.set)
    out = Path(a.out or tempfile.mkdtemp(prefix="mlecalib_"))
    rows = []
    for seed in a.seeds:
        for opt_calib in (False, True):
            ov = dict(BASE, sim_seed_preturb=seed, init_dyn_mle_opt_calib=opt_calib, **extra)
            est, sim = build_simulation(a.config, a.traj, seed=seed, duration=a.duration, overrides=ov)
            d = out / f"s{seed}_{int(opt_calib)}"
            s = run_estimator_on_simulation(est, sim, str(d), init="dynamic")
            vio = s.extra.get("vio")
            if s.error or vio is None:
                print(f"seed {seed} opt_calib {opt_calib}: {s.error}")
                continue
            res = vio.init_result
            e0 = P0 = None
            if res.calibration is not None:
                cams = res.calibration["cameras"]
                e0 = []
                for c, cam in enumerate(sim.true_cameras):
                    R_e = quat_2_rot(cams[c]["q_ItoC"])
                    e0 += list(-log_so3(np.ascontiguousarray(quat_2_rot(cam.q_ItoC) @ R_e.T)))
                    e0 += list(np.asarray(cam.p_IinC) - cams[c]["p_IinC"])
                    e0 += list(cam.calib8 - cams[c]["calib8"])
                e0.append(sim.true_calib_dt - res.calibration["timeoffset"])
                e0 = np.array(e0)
                sl = res.covariance_slices()
                idx = np.concatenate([np.arange(v.start, v.stop) for k, v in sl.items()
                                      if k[0] not in ("imu", "clone")])
                P0 = res.clone_covariance[np.ix_(idx, idx)]
            else:
                # the filter's prior at the perturbed calibration
                e0 = []
                for c, cam in enumerate(sim.true_cameras):
                    pc = est.cameras[c]
                    R_e = quat_2_rot(pc.q_ItoC)
                    e0 += list(-log_so3(np.ascontiguousarray(quat_2_rot(cam.q_ItoC) @ R_e.T)))
                    e0 += list(np.asarray(cam.p_IinC) - pc.p_IinC)
                    e0 += list(cam.calib8 - pc.calib8)
                e0.append(sim.true_calib_dt - est.calib_camimu_dt)
                e0 = np.array(e0)
                so = est.state
                sig = np.r_[[so.prior_std_ext_ori] * 3, [so.prior_std_ext_pos] * 3,
                            [so.prior_std_focal_center] * 4, [so.prior_std_distortion] * 4]
                sig = np.r_[np.tile(sig, len(sim.true_cameras)), so.prior_std_timeoffset]
                P0 = np.diag(sig ** 2)
            nees0 = float(e0 @ np.linalg.solve(P0, e0)) / e0.size
            e1, P1 = calib_errors(vio.state, sim.true_cameras, sim.true_calib_dt)
            nees1 = float(e1 @ np.linalg.solve(P1, e1)) / e1.size if P1 is not None else float("nan")
            print(f"seed {seed} opt_calib {str(opt_calib):5s} | hand-over: {summary(e0)}, NEES/dof {nees0:.2f}"
                  f" | end: {summary(e1)}, NEES/dof {nees1:.2f} | {s.line()}", flush=True)
            rows.append((seed, opt_calib, nees0, nees1, s.ate_pos, s.ate_ori, s.nees_pos, s.nees_ori,
                         np.sum((e0 / np.sqrt(np.diag(P0))) ** 2)))
    for opt_calib in (False, True):
        r = np.array([x[2:8] for x in rows if x[1] == opt_calib])
        if r.size:
            m = r.mean(axis=0)
            print(f"mean opt_calib {opt_calib}: hand-over calib NEES/dof {m[0]:.2f}, end {m[1]:.2f}, "
                  f"ATE {m[2]:.3f} m / {m[3]:.3f} deg, NEES pos {m[4]:.2f} ori {m[5]:.2f}")


if __name__ == "__main__":
    main()
