"""Closed-form trajectory alignment (Umeyama-based), modes as in ov_eval.

An :class:`Alignment` maps the estimate frame into the ground-truth frame:
``p_gt ~ s R p_est + t`` and ``R_ItoG_gt ~ R R_ItoG_est``.

Modes:
- ``posyaw``: yaw and translation (4 dof) from all positions (scale 1); the unobservable
  directions of VIO. Roll/pitch of the estimate are left untouched.
- ``posyawsingle``: yaw and translation from the first pose only.
- ``se3``: rotation and translation (6 dof) from all positions (Umeyama, scale 1).
- ``se3single``: rotation and translation from the first pose only.
- ``sim3``: rotation, translation and scale (7 dof) from all positions (Umeyama).
- ``none``: identity.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .loaders import EvalInputError, Trajectory, quats_to_rotations, rotations_to_quats

ALIGN_MODES = ("posyaw", "posyawsingle", "se3", "se3single", "sim3", "none")


@dataclass
class Alignment:
    """Similarity ``(R, t, s)`` taking estimate coordinates into ground-truth coordinates."""
    R: np.ndarray
    t: np.ndarray
    s: float = 1.0
    mode: str = "none"

    def apply(self, traj: Trajectory) -> Trajectory:
        """Aligned copy of ``traj`` (positions and orientations)."""
        p = self.s * traj.positions @ self.R.T + self.t
        Rs = np.einsum("ij,njk->nik", self.R, quats_to_rotations(traj.quats))
        out = Trajectory(traj.timestamps.copy(), p, rotations_to_quats(Rs), traj.name,
                         traj.path)
        if traj.has_covariance():
            # The left orientation error of q_GtoI lives in the body frame (unchanged by a
            # global transform); the position error rotates with R and scales with s.
            out.cov_ori = traj.cov_ori.copy()
            out.cov_pos = (self.s ** 2) * np.einsum("ij,njk,lk->nil", self.R, traj.cov_pos,
                                                    self.R)
        return out


def umeyama(x, y, with_scale=True, yaw_only=False):
    """Least-squares similarity ``y_i ~ s R x_i + t`` (Umeyama 1991) for (N,3) points.

    ``yaw_only`` restricts ``R`` to a rotation about z (closed form from the cross-covariance).
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 3:
        raise ValueError("umeyama: x and y must both be (N,3)")
    n = len(x)
    mu_x, mu_y = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mu_x, y - mu_y
    var_x = float(np.sum(xc * xc)) / n
    # Cross-covariance Sigma = 1/n sum yc xc^T; maximize tr(R^T Sigma).
    Sigma = yc.T @ xc / n
    if yaw_only:
        # tr(Rz^T Sigma) = c (S00 + S11) + s (S10 - S01)
        theta = np.arctan2(Sigma[1, 0] - Sigma[0, 1], Sigma[0, 0] + Sigma[1, 1])
        R = _rot_z(theta)
        if with_scale:
            s = float(np.trace(R.T @ Sigma)) / var_x if var_x > 0 else 1.0
        else:
            s = 1.0
    else:
        if n < 2:
            raise ValueError("umeyama: need at least 2 points for a rotation")
        U, d, Vt = np.linalg.svd(Sigma)
        S = np.eye(3)
        if np.linalg.det(U) * np.linalg.det(Vt) < 0.0:
            S[2, 2] = -1.0
        R = U @ S @ Vt
        s = float(np.sum(d * np.diag(S))) / var_x if with_scale else 1.0
    t = mu_y - s * R @ mu_x
    return R, t, s


def _rot_z(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def best_yaw(A) -> float:
    """Yaw ``theta`` maximizing ``tr(Rz(theta)^T A)`` (closest z-rotation to ``A``)."""
    return float(np.arctan2(A[1, 0] - A[0, 1], A[0, 0] + A[1, 1]))


def align(est: Trajectory, gt: Trajectory, mode: str, n_aligned: int = -1) -> Alignment:
    """Alignment of an associated estimate (same length as ``gt``) onto ground truth.

    ``n_aligned`` > 0 uses only the first poses for the multi-pose modes.
    """
    if mode not in ALIGN_MODES:
        raise EvalInputError(f"unknown alignment mode {mode!r} (choose from "
                             f"{', '.join(ALIGN_MODES)})")
    if len(est) != len(gt):
        raise ValueError("align: est and gt must be associated (same length)")
    if len(est) == 0:
        raise EvalInputError(f"{est.path or est.name}: nothing to align")
    if mode == "none":
        return Alignment(np.eye(3), np.zeros(3), 1.0, mode)
    if mode in ("posyawsingle", "se3single") or len(est) == 1:
        R_e = quats_to_rotations(est.quats[:1])[0]
        R_g = quats_to_rotations(gt.quats[:1])[0]
        R = R_g @ R_e.T
        if mode.startswith("posyaw"):
            R = _rot_z(best_yaw(R))
        t = gt.positions[0] - R @ est.positions[0]
        return Alignment(R, t, 1.0, mode)
    k = len(est) if n_aligned is None or n_aligned <= 0 else min(n_aligned, len(est))
    x, y = est.positions[:k], gt.positions[:k]
    if mode == "posyaw":
        R, t, s = umeyama(x, y, with_scale=False, yaw_only=True)
    elif mode == "se3":
        R, t, s = umeyama(x, y, with_scale=False)
    else:  # sim3
        R, t, s = umeyama(x, y, with_scale=True)
    return Alignment(R, t, s, mode)


def align_trajectory(est: Trajectory, gt: Trajectory, mode: str, n_aligned: int = -1):
    """``(aligned_est, alignment)`` for associated trajectories."""
    a = align(est, gt, mode, n_aligned)
    return a.apply(est), a
