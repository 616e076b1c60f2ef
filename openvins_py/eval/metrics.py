"""Accuracy and consistency metrics: ATE (3D / 2D), RPE, per-timestep RMSE and NEES over runs,
single-run errors with sigma bounds.

Error conventions (truth ``x``, estimate ``x_hat``, error ``x (-) x_hat``):
- position ``e_p = p_gt - p_est`` (global frame);
- orientation: left error of the JPL ``q_GtoI``: ``q_gt = dq (x) q_est``,
  ``dtheta = 2 vec(q_gt (x) q_est^-1)`` (body frame), as in the estimator's error state;
- scalar orientation errors (ATE/RPE) are the rotation angle of ``R_gt^T R_est`` in degrees.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from openvins_py.utils import quat_ops

from .loaders import FullState, Trajectory, quats_to_rotations

DEFAULT_SEGMENTS = (8.0, 16.0, 24.0, 32.0, 40.0, 48.0)
STAT_NAMES = ("rmse", "mean", "median", "std", "min", "max")


# --------------------------------------------------------------------------------------------
# Basics
# --------------------------------------------------------------------------------------------

def rotation_angles(R) -> np.ndarray:
    """Rotation angle (rad) of each (N,3,3) matrix; accurate near 0 and pi."""
    R = np.asarray(R).reshape(-1, 3, 3)
    ax = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0],
                   R[:, 1, 0] - R[:, 0, 1]], axis=1)
    s = 0.5 * np.linalg.norm(ax, axis=1)
    c = 0.5 * (R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1.0)
    return np.arctan2(s, c)


def error_stats(values) -> dict:
    """``rmse, mean, median, std (population), min, max, samples`` of an error array."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return {k: float("nan") for k in STAT_NAMES} | {"samples": 0}
    return {"rmse": float(np.sqrt(np.mean(v * v))), "mean": float(np.mean(v)),
            "median": float(np.median(v)), "std": float(np.std(v)), "min": float(np.min(v)),
            "max": float(np.max(v)), "samples": int(v.size)}


def _check_pair(est: Trajectory, gt: Trajectory):
    if len(est) != len(gt):
        raise ValueError(f"{est.path or est.name}: estimate and ground truth must be associated "
                         f"(lengths {len(est)} vs {len(gt)})")


def left_orientation_errors(q_gt, q_est) -> np.ndarray:
    """(N,3) ``dtheta = 2 vec(q_gt (x) q_est^-1)`` (JPL) in radians."""
    q_gt = np.ascontiguousarray(q_gt, dtype=np.float64).reshape(-1, 4)
    q_est = np.ascontiguousarray(q_est, dtype=np.float64).reshape(-1, 4)
    out = np.empty((len(q_gt), 3))
    for k in range(len(q_gt)):
        dq = quat_ops.quat_multiply(q_gt[k], quat_ops.quat_inverse(q_est[k]))
        out[k] = 2.0 * dq[0:3]
    return out


# --------------------------------------------------------------------------------------------
# ATE
# --------------------------------------------------------------------------------------------

def pose_errors(est_aligned: Trajectory, gt: Trajectory):
    """Per-pose ``(ori_deg, pos_m)`` absolute errors of an aligned, associated estimate."""
    _check_pair(est_aligned, gt)
    R_e = quats_to_rotations(est_aligned.quats)
    R_g = quats_to_rotations(gt.quats)
    ori = np.degrees(rotation_angles(np.einsum("nji,njk->nik", R_g, R_e)))
    pos = np.linalg.norm(gt.positions - est_aligned.positions, axis=1)
    return ori, pos


def pose_errors_2d(est_aligned: Trajectory, gt: Trajectory):
    """Per-pose ``(heading_err_deg, xy_err_m)``: ATE restricted to the ground plane.

    The heading error is the angle of the z-rotation closest to the global error rotation
    ``R_gt R_est^T`` (well defined whatever the body axes, unlike an Euler yaw)."""
    _check_pair(est_aligned, gt)
    E = np.einsum("nij,nkj->nik", quats_to_rotations(gt.quats),
                  quats_to_rotations(est_aligned.quats))
    dyaw = np.abs(np.arctan2(E[:, 1, 0] - E[:, 0, 1], E[:, 0, 0] + E[:, 1, 1]))
    pos = np.linalg.norm(gt.positions[:, :2] - est_aligned.positions[:, :2], axis=1)
    return np.degrees(dyaw), pos


def _ori_pos_stats(ori, pos) -> dict:
    so, sp = error_stats(ori), error_stats(pos)
    out = {}
    for k in STAT_NAMES:
        out[f"{k}_ori"] = so[k]
        out[f"{k}_pos"] = sp[k]
    out["samples"] = sp["samples"]
    return out


def ate(est_aligned: Trajectory, gt: Trajectory) -> dict:
    """ATE statistics ``{rmse,mean,median,std,min,max}_{ori,pos}`` (deg, m) and ``samples``."""
    return _ori_pos_stats(*pose_errors(est_aligned, gt))


def ate_2d(est_aligned: Trajectory, gt: Trajectory) -> dict:
    """ATE statistics on yaw and xy position only."""
    return _ori_pos_stats(*pose_errors_2d(est_aligned, gt))


# --------------------------------------------------------------------------------------------
# RPE
# --------------------------------------------------------------------------------------------

def accumulated_distances(positions) -> np.ndarray:
    """Travelled distance from the first position at every sample."""
    p = np.asarray(positions, dtype=np.float64)
    return np.concatenate(([0.0], np.cumsum(np.linalg.norm(p[:-1] - p[1:], axis=1))))


def rpe_pairs(positions, delta, rel_tol=0.1):
    """Segment index pairs ``(i, j)`` of travelled length ``delta`` on the given (ground-truth)
    positions: for every start ``i`` the end ``j > i`` whose path length from ``i`` is closest to
    ``delta``, kept when within ``rel_tol * delta``. Identical to evo's
    ``filter_pairs_by_path(all_pairs=True)``."""
    d = accumulated_distances(positions)
    n = len(d)
    if n < 2:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    tol = delta * rel_tol
    i = np.arange(n - 1)
    k = np.searchsorted(d, d[i] + delta, side="left")
    cand = np.stack([k - 2, k - 1, k, k + 1], axis=1)
    valid = (cand >= (i + 1)[:, None]) & (cand < n)
    cand_c = np.clip(cand, 0, n - 1)
    f = np.abs((d[cand_c] - d[i][:, None]) - delta)
    f = np.where(valid, f, np.inf)
    pick = np.argmin(f, axis=1)
    best = cand_c[i, pick]
    fbest = f[i, pick]
    # First index holding the same accumulated distance (evo's argmin picks the first).
    best = np.maximum(np.searchsorted(d, d[best], side="left"), i + 1)
    keep = np.isfinite(fbest) & (fbest <= tol)
    return i[keep].astype(np.int64), best[keep].astype(np.int64)


def rpe_errors(est_aligned: Trajectory, gt: Trajectory, delta, rel_tol=0.1):
    """Per-segment ``(ori_deg, pos_m, i, j)`` relative errors for segment length ``delta``.

    Error of a pair: ``E = (T_gt_i^-1 T_gt_j)^-1 (T_est_i^-1 T_est_j)``; position error is
    ``|t(E)|``, orientation error the angle of ``R(E)``."""
    _check_pair(est_aligned, gt)
    i, j = rpe_pairs(gt.positions, delta, rel_tol)
    if len(i) == 0:
        return np.zeros(0), np.zeros(0), i, j
    R_e = quats_to_rotations(est_aligned.quats)
    R_g = quats_to_rotations(gt.quats)
    Re_rel = np.einsum("nji,njk->nik", R_e[i], R_e[j])
    Rg_rel = np.einsum("nji,njk->nik", R_g[i], R_g[j])
    te = np.einsum("nji,nj->ni", R_e[i], est_aligned.positions[j] - est_aligned.positions[i])
    tg = np.einsum("nji,nj->ni", R_g[i], gt.positions[j] - gt.positions[i])
    ori = np.degrees(rotation_angles(np.einsum("nji,njk->nik", Rg_rel, Re_rel)))
    pos = np.linalg.norm(te - tg, axis=1)
    return ori, pos, i, j


def rpe(est_aligned: Trajectory, gt: Trajectory, segments=DEFAULT_SEGMENTS, rel_tol=0.1):
    """``{segment: {"ori": deg array, "pos": m array, "stats": {...}}}`` for each length."""
    out = {}
    for seg in segments:
        ori, pos, i, j = rpe_errors(est_aligned, gt, float(seg), rel_tol)
        out[float(seg)] = {"ori": ori, "pos": pos, "start": i, "end": j,
                           "stats": _ori_pos_stats(ori, pos)}
    return out


# --------------------------------------------------------------------------------------------
# NEES, RMSE over runs
# --------------------------------------------------------------------------------------------

def nees(errors, cov) -> np.ndarray:
    """Per-row ``e^T P^-1 e`` for errors (N,d) with covariances (N,d,d), or with standard
    deviations (N,d) (diagonal covariance)."""
    e = np.asarray(errors, dtype=np.float64)
    P = np.asarray(cov, dtype=np.float64)
    if P.ndim == e.ndim:  # sigmas
        return np.sum((e / P) ** 2, axis=-1)
    sol = np.linalg.solve(P, e[..., None])[..., 0]
    return np.sum(e * sol, axis=-1)


def _time_keys(t):
    return np.round(np.asarray(t, dtype=np.float64) * 1e6).astype(np.int64)


def mean_over_runs(runs, squared_root=False):
    """Per-timestep mean over runs of (K,) or (K,m) values.

    ``runs``: list of ``(timestamps, values)``. Timestamps are matched to the microsecond.
    With ``squared_root`` the values are squared before averaging and the root is taken
    (i.e. RMSE over runs). Returns ``(timestamps, means, counts)``.
    """
    keys_all = np.unique(np.concatenate([_time_keys(t) for t, _ in runs]))
    first = np.asarray(runs[0][1])
    shape = (len(keys_all),) + first.shape[1:]
    acc = np.zeros(shape)
    cnt = np.zeros(len(keys_all), dtype=np.int64)
    times = np.zeros(len(keys_all))
    for t, v in runs:
        v = np.asarray(v, dtype=np.float64)
        idx = np.searchsorted(keys_all, _time_keys(t))
        np.add.at(acc, idx, v * v if squared_root else v)
        np.add.at(cnt, idx, 1)
        times[idx] = t
    mean = acc / cnt.reshape((-1,) + (1,) * (acc.ndim - 1))
    if squared_root:
        mean = np.sqrt(mean)
    return times, mean, cnt


def rmse_over_runs(runs):
    """RMSE per timestep: ``runs`` is a list of ``(timestamps, ori_err, pos_err)``; returns
    ``(timestamps, rmse_ori, rmse_pos, counts)``."""
    t, m, c = mean_over_runs([(t, np.column_stack([o, p])) for t, o, p in runs],
                             squared_root=True)
    return t, m[:, 0], m[:, 1], c


def nees_over_runs(runs):
    """Average NEES per timestep: ``runs`` is a list of ``(timestamps, nees_ori, nees_pos)``."""
    t, m, c = mean_over_runs([(t, np.column_stack([o, p])) for t, o, p in runs])
    return t, m[:, 0], m[:, 1], c


def trajectory_nees(est_aligned: Trajectory, gt: Trajectory):
    """``(nees_ori, nees_pos)`` per pose when the estimate carries covariances, else None."""
    _check_pair(est_aligned, gt)
    if not est_aligned.has_covariance():
        return None
    e_ori = left_orientation_errors(gt.quats, est_aligned.quats)
    e_pos = gt.positions - est_aligned.positions
    return nees(e_ori, est_aligned.cov_ori), nees(e_pos, est_aligned.cov_pos)


# --------------------------------------------------------------------------------------------
# Full-state errors (simulation)
# --------------------------------------------------------------------------------------------

@dataclass
class ComponentError:
    """Error of one state block over time with its 1-sigma (None if no std file)."""
    name: str
    labels: list
    errors: np.ndarray
    sigmas: np.ndarray | None = None
    unit: str = ""

    def within_3sigma(self) -> np.ndarray | None:
        """Fraction of samples inside +-3 sigma, per axis."""
        if self.sigmas is None:
            return None
        return np.mean(np.abs(self.errors) <= 3.0 * self.sigmas, axis=0)


def state_errors(est: FullState, gt: FullState, std: FullState | None = None):
    """Errors ``x_gt (-) x_est`` of every block of associated full states (same rows), with the
    sigmas of ``std`` when given. Orientation errors in degrees (sigmas too)."""
    if len(est) != len(gt) or (std is not None and len(std) != len(est)):
        raise ValueError("state_errors: est, gt (and std) must be associated")
    if gt.num_cams != est.num_cams:
        raise ValueError(f"{gt.path}: {gt.num_cams} cameras but {est.path} has {est.num_cams}")
    out = []
    xyz = ["x", "y", "z"]

    def add(name, err, sig, unit, labels=xyz):
        out.append(ComponentError(name, list(labels), np.asarray(err).reshape(len(est), -1),
                                  None if sig is None else np.asarray(sig).reshape(len(est), -1),
                                  unit))

    s = std
    add("ori", np.degrees(left_orientation_errors(gt.q_GtoI, est.q_GtoI)),
        None if s is None else np.degrees(s.q_GtoI), "deg")
    add("pos", gt.p_IinG - est.p_IinG, None if s is None else s.p_IinG, "m")
    add("vel", gt.v_IinG - est.v_IinG, None if s is None else s.v_IinG, "m/s")
    add("bg", gt.b_g - est.b_g, None if s is None else s.b_g, "rad/s")
    add("ba", gt.b_a - est.b_a, None if s is None else s.b_a, "m/s^2")
    add("toff", gt.t_offset - est.t_offset, None if s is None else s.t_offset, "s", ["dt"])
    intr = ["fx", "fy", "cx", "cy", "d0", "d1", "d2", "d3"]
    for c in range(est.num_cams):
        add(f"cam{c}_intrinsics", gt.intrinsics[:, c] - est.intrinsics[:, c],
            None if s is None else s.intrinsics[:, c], "px", intr)
        add(f"cam{c}_ori", np.degrees(left_orientation_errors(gt.q_ItoC[:, c], est.q_ItoC[:, c])),
            None if s is None else np.degrees(s.q_ItoC[:, c]), "deg")
        add(f"cam{c}_pos", gt.p_IinC[:, c] - est.p_IinC[:, c],
            None if s is None else s.p_IinC[:, c], "m")
    return out
