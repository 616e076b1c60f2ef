"""Synthetic evaluation inputs (trajectories, run folders, full-state, timing and resource files)
for tests and examples. All randomness from ``numpy.random.default_rng(seed)``."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from openvins_py.utils import quat_ops

from .alignment import Alignment
from .loaders import Trajectory, rotations_to_quats, write_timing, write_tum, quats_to_rotations


def synthetic_trajectory(n=800, dt=0.05, t0=1000.0, seed=0, name="synthetic") -> Trajectory:
    """Smooth 3D figure-eight-like path with heading along the velocity and small roll/pitch."""
    rng = np.random.default_rng(seed)
    t = t0 + dt * np.arange(n)
    s = (t - t0) * (2 * np.pi / (n * dt))
    a, b, ph = 6.0 + rng.uniform(-1, 1), 4.0 + rng.uniform(-1, 1), rng.uniform(0, np.pi)
    p = np.column_stack([a * np.sin(s), b * np.sin(2 * s + ph), 1.0 + 0.5 * np.sin(3 * s)])
    v = np.gradient(p, axis=0)
    yaw = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
    roll = 0.1 * np.sin(5 * s)
    pitch = 0.08 * np.cos(4 * s)
    R = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll])).as_matrix()
    return Trajectory(t, p, rotations_to_quats(R), name=name)


def perturb_trajectory(traj: Trajectory, seed=1, pos_walk=0.003, ori_walk_deg=0.05,
                       name=None) -> Trajectory:
    """Copy with random-walk position and orientation drift (like an odometry estimate)."""
    rng = np.random.default_rng(seed)
    n = len(traj)
    dp = np.cumsum(rng.normal(0, pos_walk, (n, 3)), axis=0)
    dth = np.cumsum(rng.normal(0, np.radians(ori_walk_deg), (n, 3)), axis=0)
    R = quats_to_rotations(traj.quats)
    Rn = np.einsum("nij,njk->nik", R, Rotation.from_rotvec(dth).as_matrix())
    return Trajectory(traj.timestamps.copy(), traj.positions + dp, rotations_to_quats(Rn),
                      name=name or traj.name + "_perturbed")


def random_rotation(rng) -> np.ndarray:
    return Rotation.random(random_state=int(rng.integers(2 ** 31))).as_matrix()


def transform_trajectory(traj: Trajectory, R, t, s=1.0) -> Trajectory:
    """``p' = s R p + t``, ``R_ItoG' = R R_ItoG``."""
    return Alignment(np.asarray(R, float), np.asarray(t, float), float(s)).apply(traj)


def write_run_tree(root, algorithms=("algo_a", "algo_b"), datasets=("seq_1", "seq_2"),
                   runs=2, n=400, seed=0):
    """``root/truth/<dataset>.txt`` and ``root/algorithms/<alg>/<dataset>/runN.txt``.

    Algorithm k has drift growing with k. Returns ``(truth_dir, algorithms_dir)``."""
    root = Path(root)
    truth, algs = root / "truth", root / "algorithms"
    truth.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for di, d in enumerate(datasets):
        gt = synthetic_trajectory(n=n, seed=seed + 17 * di, name=d)
        write_tum(truth / f"{d}.txt", gt)
        for ai, a in enumerate(algorithms):
            folder = algs / a / d
            folder.mkdir(parents=True, exist_ok=True)
            for r in range(runs):
                est = perturb_trajectory(gt, seed=int(rng.integers(2 ** 31)),
                                         pos_walk=0.002 * (ai + 1), ori_walk_deg=0.03 * (ai + 1))
                R = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix()
                est = transform_trajectory(est, R, rng.normal(0, 2, 3))
                write_tum(folder / f"run{r + 1}.txt", est)
    return truth, algs


def write_state_files(folder, n=300, num_cams=1, seed=0, dt=0.1):
    """``state_groundtruth.txt``, ``state_estimate.txt``, ``state_std.txt`` where the estimate
    errors are drawn from the std file's sigmas (a consistent estimator). Returns the paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    gt_traj = synthetic_trajectory(n=n, dt=dt, seed=seed)
    rows_gt, rows_est, rows_std = [], [], []
    for k in range(n):
        q_gt = gt_traj.quats[k]  # TUM components == JPL q_GtoI
        sig = np.concatenate([np.full(3, np.radians(0.5)), np.full(3, 0.05), np.full(3, 0.02),
                              np.full(3, 1e-3), np.full(3, 1e-2), [1e-3]])
        sig *= 1.0 + 0.5 * np.sin(0.05 * k)
        cam_gt, cam_est, cam_sig = [], [], []
        for c in range(num_cams):
            intr = np.array([458.0, 457.0, 367.0, 248.0, -0.28, 0.07, 2e-4, 1.8e-5])
            q_ic = quat_ops.rot_2_quat(np.ascontiguousarray(quat_ops.rot_x(np.pi / 2)))
            p_ic = np.array([0.05, -0.01, 0.02 * (c + 1)])
            s_i = np.array([1.0, 1.0, 1.0, 1.0, 1e-3, 1e-3, 1e-5, 1e-5])
            s_o, s_p = np.full(3, np.radians(0.2)), np.full(3, 0.005)
            e_i, e_o, e_p = rng.normal(0, s_i), rng.normal(0, s_o), rng.normal(0, s_p)
            # q_gt = dq (x) q_est  ->  q_est = dq^-1 (x) q_gt
            q_ic_est = quat_ops.quat_multiply(quat_ops.quat_inverse(
                quat_ops.quat_from_small_angle(e_o)), q_ic)
            cam_gt.append(np.concatenate([intr, q_ic, p_ic]))
            cam_est.append(np.concatenate([intr - e_i, q_ic_est, p_ic - e_p]))
            cam_sig.append(np.concatenate([s_i, s_o, s_p]))
        e = rng.normal(0, sig)
        q_est = quat_ops.quat_multiply(quat_ops.quat_inverse(
            quat_ops.quat_from_small_angle(e[0:3])), q_gt)
        v = np.array([1.0, 0.5, 0.0]) * np.sin(0.01 * k)
        bg, ba = np.array([1e-3, -2e-3, 5e-4]), np.array([0.02, -0.01, 0.03])
        t = gt_traj.timestamps[k]
        base_gt = np.concatenate([[t], q_gt, gt_traj.positions[k], v, bg, ba, [0.001],
                                  [num_cams]])
        base_est = np.concatenate([[t], q_est, gt_traj.positions[k] - e[3:6], v - e[6:9],
                                   bg - e[9:12], ba - e[12:15], [0.001 - e[15]], [num_cams]])
        rows_gt.append(np.concatenate([base_gt] + cam_gt))
        rows_est.append(np.concatenate([base_est] + cam_est))
        rows_std.append(np.concatenate([[t], sig, [num_cams]] + cam_sig))
    cam_hdr = " ".join(f"cam{c}_intrinsics(8) cam{c}_q_ItoC(4) cam{c}_p_IinC(3)"
                       for c in range(num_cams))
    hdr = ("# timestamp q_GtoI(4) p_IinG(3) v_IinG(3) b_g(3) b_a(3) t_offset num_cams "
           + cam_hdr)
    hdr_std = "# timestamp std: ori(3) pos(3) vel(3) bg(3) ba(3) toff num_cams per-cam(14)"
    paths = {}
    for name, rows, h in (("state_groundtruth.txt", rows_gt, hdr),
                          ("state_estimate.txt", rows_est, hdr),
                          ("state_std.txt", rows_std, hdr_std)):
        path = folder / name
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(h + "\n")
            np.savetxt(fh, np.array(rows), fmt="%.12g")
        paths[name] = path
    return paths["state_estimate.txt"], paths["state_std.txt"], paths["state_groundtruth.txt"]


TIMING_COMPONENTS = ("tracking", "propagation", "msckf update", "slam update", "slam delayed",
                     "marginalization")


def write_timing_file(path, n=500, seed=0, scale=1.0, ov_eval_header=False):
    """Synthetic per-frame timing CSV (components + total). Returns the values (n, C+1)."""
    rng = np.random.default_rng(seed)
    means = np.array([3.7e-3, 4e-4, 3.2e-3, 3.4e-3, 1.2e-3, 9e-4]) * scale
    vals = np.abs(rng.gamma(4.0, means / 4.0, (n, len(means))))
    total = vals.sum(axis=1, keepdims=True)
    allv = np.hstack([vals, total])
    t = 1000.0 + 0.05 * np.arange(n)
    names = list(TIMING_COMPONENTS) + ["total"]
    if ov_eval_header:
        with open(path, "w", encoding="utf-8") as fh:
            fh.write("#timestamp (sec)," + ",".join(names) + "\n")
            for ti, row in zip(t, allv):
                fh.write(f"{ti:.6f}," + ",".join(f"{v:.8f}" for v in row) + "\n")
    else:
        write_timing(path, names, t, allv)
    return allv


def write_resource_log(path, n=100, seed=0, cpu=80.0, mem=0.3, threads=12):
    """Synthetic resource log in the ``record_resources`` format."""
    rng = np.random.default_rng(seed)
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("# timestamp(s) summed_%CPU summed_%MEM summed_threads\n")
        for k in range(n):
            c = max(0.0, rng.normal(cpu, 10.0))
            m = max(0.0, rng.normal(mem, 0.02))
            th = int(threads + rng.integers(0, 2))
            fh.write(f"{1000 + 0.5 * k:.3f} {c:.3f} {m:.4f} {th} {c:.3f} {m:.4f} {th}\n")
