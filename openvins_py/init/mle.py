"""Maximum likelihood refinement of the dynamic initialization (report Section 4).

Variables: ``C`` clone states ``x_k = [R_GtoI, p_IinG, v_IinG, b_g, b_a]`` (15 error dofs each,
``[dtheta, p, v, b_g, b_a]``, left IMU-frame orientation error) and ``N`` features
``p_FinG``; columns: clone ``k`` at ``15 k``, feature ``j`` at ``15 C + 3 j``.

Factors (all whitened):
- inertial: combined preintegration factor between consecutive clones
  (:func:`kernels.inertial_factor`) with the preintegration covariance;
- camera: raw-pixel reprojection through the camera model (:func:`kernels.camera_factors`),
  noise ``sigma_pix``;
- prior (Section 4.3): on the first clone, global yaw and position at the linear estimate
  (the 4 unobservable dofs, ``sigma_gauge``), and the biases at their prior guess.

With a :class:`MleCalibration` (``init_dyn_mle_opt_calib``) the camera calibration is a
variable too, after the features: per camera (in camera order) the extrinsics
``[dtheta_ItoC, p_IinC]`` (6) and the intrinsics ``[fx fy cx cy d0..d3]`` (8), then the time
offset ``t_d`` (1); the camera rows are :func:`kernels.camera_factors_calib` and each
calibration variable has a prior at its configured value with the filter's prior stds
(``prior_std_*``), as its rows after the 10 of Section 4.3. The state then also holds
``R_ItoC (M,3,3), p_IinC (M,3), calibs (M,8), td (1,)``.

Solved by Levenberg-Marquardt on the manifold with analytic Jacobians (dense normal
equations with Jacobi scaling), bounded by an iteration count and a wall-time budget.
"""
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..utils.quat_ops import Jl_so3, exp_so3, log_so3
from . import kernels as K


@dataclass
class MleCalibration:
    """Which calibration the MLE optimizes, its prior stds and the time-offset model.

    The priors are at the problem's ``R_ItoC``, ``p_IinC``, ``calibs`` and at ``td_prior`` (the
    time offset the clone times were computed with). ``w_I`` (C,3): each clone's angular rate
    (gyro reading at the clone time minus the prior gyro bias), for the time-offset model of
    :func:`kernels.camera_factors_calib`."""
    sigma_ext_ori: float = 0.005
    sigma_ext_pos: float = 0.015
    sigma_focal_center: float = 1.0
    sigma_distortion: float = 0.005
    sigma_timeoffset: float = 0.01
    td_prior: float = 0.0
    w_I: np.ndarray = None
    opt_extrinsics: bool = True
    opt_intrinsics: bool = True
    opt_timeoffset: bool = True


class MleProblem:
    """The initialization MLE problem (see module doc)."""

    def __init__(self, gravity_mag, preints, clone_times, obs_clone, obs_feat, obs_cam,
                 uv_raw, R_ItoC, p_IinC, model_codes, calibs, sigma_pix,
                 R_lin0, p_lin0, bg_prior, ba_prior, bg_lin, ba_lin,
                 sigma_gauge=1e-5, sigma_bg=0.05, sigma_ba=0.10, calib=None):
        self.gravity = np.array([0.0, 0.0, float(gravity_mag)])
        self.C = len(clone_times)
        self.clone_times = np.asarray(clone_times, dtype=np.float64)
        self.preints = preints  # list of dicts for intervals k -> k+1
        self.obs_clone = np.ascontiguousarray(obs_clone, dtype=np.int64)
        self.obs_feat = np.ascontiguousarray(obs_feat, dtype=np.int64)
        self.obs_cam = np.ascontiguousarray(obs_cam, dtype=np.int64)
        self.uv_raw = np.ascontiguousarray(uv_raw, dtype=np.float64)
        self.R_ItoC = np.ascontiguousarray(R_ItoC, dtype=np.float64)
        self.p_IinC = np.ascontiguousarray(p_IinC, dtype=np.float64)
        self.model_codes = np.ascontiguousarray(model_codes, dtype=np.int64)
        self.calibs = np.ascontiguousarray(calibs, dtype=np.float64)
        self.inv_sigma_pix = 1.0 / float(sigma_pix)
        self.R_lin0 = np.array(R_lin0, dtype=np.float64)
        self.p_lin0 = np.array(p_lin0, dtype=np.float64)
        self.bg_prior = np.array(bg_prior, dtype=np.float64)
        self.ba_prior = np.array(ba_prior, dtype=np.float64)
        self.bg_lin = np.array(bg_lin, dtype=np.float64)
        self.ba_lin = np.array(ba_lin, dtype=np.float64)
        self.sigma_gauge = float(sigma_gauge)
        self.sigma_bg = float(sigma_bg)
        self.sigma_ba = float(sigma_ba)
        self.N = int(self.obs_feat.max()) + 1 if self.obs_feat.size else 0
        self.n_x = 15 * self.C + 3 * self.N
        self.n_inertial = 15 * (self.C - 1)
        self.n_cam = 2 * self.obs_clone.shape[0]
        self.n_prior = 10
        self.n_r = self.n_inertial + self.n_cam + self.n_prior
        self.clone_col = np.arange(self.C, dtype=np.int64) * 15
        self.feat_col = 15 * self.C + 3 * np.arange(self.N, dtype=np.int64)
        # square-root information of each preintegration
        self.sqrt_info = []
        for pre in preints:
            L = np.linalg.cholesky(pre["cov"])
            self.sqrt_info.append(scipy.linalg.solve_triangular(L, np.eye(15), lower=True))
        self.n_behind = 0
        # > 1: the camera factors run on Numba's threads (the caller sets their number)
        self.n_threads = 1
        self.calib = calib
        self.n_calib = 0
        if calib is not None:
            self._setup_calibration(calib)

    def _setup_calibration(self, cal):
        M = self.R_ItoC.shape[0]
        col = self.n_x
        self.ext_col = -np.ones(M, dtype=np.int64)
        self.intr_col = -np.ones(M, dtype=np.int64)
        # (first column, size, kind, camera) of every calibration variable, in column order
        self.calib_blocks = []
        for c in range(M):
            if cal.opt_extrinsics:
                self.ext_col[c] = col
                self.calib_blocks.append((col, 6, "extrinsics", c))
                col += 6
            if cal.opt_intrinsics:
                self.intr_col[c] = col
                self.calib_blocks.append((col, 8, "intrinsics", c))
                col += 8
        self.td_col = -1
        if cal.opt_timeoffset:
            if cal.w_I is None or np.shape(cal.w_I) != (self.C, 3):
                raise ValueError("MleProblem: the time offset needs w_I (C,3), the clones' "
                                 "angular rates")
            self.td_col = col
            self.calib_blocks.append((col, 1, "timeoffset", 0))
            col += 1
        self.w_I = (np.zeros((self.C, 3)) if cal.w_I is None
                    else np.ascontiguousarray(cal.w_I, dtype=np.float64))
        self.calib_col0 = self.n_x
        self.n_calib = col - self.n_x
        self.n_x = col
        self.n_prior += self.n_calib
        self.n_r += self.n_calib
        # prior stds of each calibration column
        s = []
        for _, size, kind, _ in self.calib_blocks:
            if kind == "extrinsics":
                s += [cal.sigma_ext_ori] * 3 + [cal.sigma_ext_pos] * 3
            elif kind == "intrinsics":
                s += [cal.sigma_focal_center] * 4 + [cal.sigma_distortion] * 4
            else:
                s += [cal.sigma_timeoffset]
        self.calib_inv_sigma = 1.0 / np.asarray(s, dtype=np.float64)

    def calibration_state(self):
        """The calibration part of an initial state: the prior values."""
        return {"R_ItoC": self.R_ItoC.copy(), "p_IinC": self.p_IinC.copy(),
                "calibs": self.calibs.copy(), "td": np.array([self.calib.td_prior])}

    def evaluate(self, x):
        """Whitened residual ``(n_r,)`` and dense Jacobian ``(n_r, n_x)`` at state ``x``
        (dict with ``R, p, v, bg, ba`` of shape ``(C,3,3)/(C,3)`` and ``pf`` ``(N,3)``)."""
        Jac = np.zeros((self.n_r, self.n_x))
        res = np.zeros(self.n_r)
        R, p, v, bg, ba = x["R"], x["p"], x["v"], x["bg"], x["ba"]
        for k in range(self.C - 1):
            pre = self.preints[k]
            r, J0, J1 = K.inertial_factor(
                R[k], p[k], v[k], bg[k], ba[k], R[k + 1], p[k + 1], v[k + 1], bg[k + 1],
                ba[k + 1], self.gravity, pre["dT"], pre["dR"], pre["alpha"], pre["beta"],
                pre["dR_dbg"], pre["dB_bg"], pre["dB_ba"], pre["dA_bg"], pre["dA_ba"],
                self.bg_lin, self.ba_lin)
            W = self.sqrt_info[k]
            rows = slice(15 * k, 15 * k + 15)
            res[rows] = W @ r
            Jac[rows, 15 * k:15 * k + 15] = W @ J0
            Jac[rows, 15 * (k + 1):15 * (k + 1) + 15] = W @ J1
        if self.calib is None:
            kernel = K.camera_factors_parallel if self.n_threads > 1 else K.camera_factors
            self.n_behind = kernel(
                self.obs_clone, self.obs_feat, self.obs_cam, self.uv_raw, R, p, x["pf"],
                self.R_ItoC, self.p_IinC, self.model_codes, self.calibs, self.inv_sigma_pix,
                self.clone_col, self.feat_col, self.n_inertial, Jac, res)
        else:
            dtd = float(x["td"][0] - self.calib.td_prior)
            kernel = (K.camera_factors_calib_parallel if self.n_threads > 1
                      else K.camera_factors_calib)
            self.n_behind = kernel(
                self.obs_clone, self.obs_feat, self.obs_cam, self.uv_raw, R, p, v, self.w_I,
                x["pf"], x["R_ItoC"], x["p_IinC"], self.model_codes, x["calibs"], dtd,
                self.inv_sigma_pix, self.clone_col, self.feat_col, self.ext_col, self.intr_col,
                self.td_col, self.n_inertial, Jac, res)
        # prior on the first clone: yaw (global z), position, biases
        r0 = self.n_inertial + self.n_cam
        phi = log_so3(np.ascontiguousarray(R[0].T @ self.R_lin0))
        dphi = np.linalg.inv(Jl_so3(phi)) @ R[0].T  # d phi / d dtheta_0
        s = 1.0 / self.sigma_gauge
        res[r0] = s * phi[2]
        Jac[r0, 0:3] = s * dphi[2]
        res[r0 + 1:r0 + 4] = s * (p[0] - self.p_lin0)
        Jac[r0 + 1:r0 + 4, 3:6] = s * np.eye(3)
        res[r0 + 4:r0 + 7] = (bg[0] - self.bg_prior) / self.sigma_bg
        Jac[r0 + 4:r0 + 7, 9:12] = np.eye(3) / self.sigma_bg
        res[r0 + 7:r0 + 10] = (ba[0] - self.ba_prior) / self.sigma_ba
        Jac[r0 + 7:r0 + 10, 12:15] = np.eye(3) / self.sigma_ba
        if self.calib is not None:
            self._calibration_priors(x, r0 + 10, res, Jac)
        return res, Jac

    def _calibration_priors(self, x, row, res, Jac):
        """Prior rows ``(x - x_prior) / sigma``; for a rotation ``-log(R R_prior^T) / sigma``
        (the error ``dtheta`` of ``R = exp(-dtheta) R_prior``), Jacobian
        ``Jl^-1(log(R R_prior^T)) / sigma`` w.r.t. the step ``R <- exp(-d) R``."""
        inv_s = self.calib_inv_sigma
        i = 0
        for col, size, kind, c in self.calib_blocks:
            w = inv_s[i:i + size]
            rr = slice(row + i, row + i + size)
            if kind == "extrinsics":
                phi = log_so3(np.ascontiguousarray(x["R_ItoC"][c] @ self.R_ItoC[c].T))
                val = np.concatenate([-phi, x["p_IinC"][c] - self.p_IinC[c]])
                J = np.eye(6)
                J[0:3, 0:3] = np.linalg.inv(Jl_so3(phi))
            elif kind == "intrinsics":
                val = x["calibs"][c] - self.calibs[c]
                J = np.eye(8)
            else:
                val = np.array([x["td"][0] - self.calib.td_prior])
                J = np.eye(1)
            res[rr] = w * val
            Jac[rr, col:col + size] = w[:, None] * J
            i += size

    def retract(self, x, dx):
        """State ``x`` moved by the error-state step ``dx`` (``R <- exp(-dtheta) R``)."""
        out = {key: val.copy() for key, val in x.items()}
        for k in range(self.C):
            c = 15 * k
            out["R"][k] = exp_so3(np.ascontiguousarray(-dx[c:c + 3])) @ x["R"][k]
            out["p"][k] += dx[c + 3:c + 6]
            out["v"][k] += dx[c + 6:c + 9]
            out["bg"][k] += dx[c + 9:c + 12]
            out["ba"][k] += dx[c + 12:c + 15]
        out["pf"] += dx[15 * self.C:15 * self.C + 3 * self.N].reshape(-1, 3)
        if self.calib is not None:
            for col, size, kind, c in self.calib_blocks:
                d = dx[col:col + size]
                if kind == "extrinsics":
                    out["R_ItoC"][c] = exp_so3(np.ascontiguousarray(-d[0:3])) @ x["R_ItoC"][c]
                    out["p_IinC"][c] += d[3:6]
                elif kind == "intrinsics":
                    out["calibs"][c] += d
                else:
                    out["td"] += d
        return out


def _scaled_solve(H, g, lam):
    dH = np.sqrt(np.maximum(np.diag(H), 1e-300))
    S = 1.0 / dH
    Hs = H * S[:, None] * S[None, :]
    Hs[np.diag_indices_from(Hs)] += lam
    c = scipy.linalg.cho_factor(Hs, lower=False, check_finite=False)
    return -S * scipy.linalg.cho_solve(c, S * g, check_finite=False)


def levenberg_marquardt(problem, x0, max_iter, max_time, lam0=1e-4, ftol=1e-10, xtol=1e-12):
    """Minimize ``||r(x)||^2``; returns ``(x, info)``.

    The time budget ``max_time`` is CPU time of this process (``time.process_time``): on a
    shared machine the wall time of the same iterations depends on the other processes' load,
    and a wall-clock budget cut the MLE of a loaded run after a third of the iterations the
    same window gets alone. It starts after the first evaluation at ``x0`` (which also
    compiles the kernels on a fresh cache). ``info``: iterations, costs, status, time (CPU s).
    """
    x = x0
    r, J = problem.evaluate(x)
    cost0 = cost = float(r @ r)
    lam = lam0
    t0 = time.process_time()
    status = "max_iter"
    it = 0
    n_eval = 1
    while it < max_iter:
        if time.process_time() - t0 > max_time:
            status = "max_time"
            break
        H = J.T @ J
        g = J.T @ r
        accepted = False
        while lam < 1e10:
            try:
                dx = _scaled_solve(H, g, lam)
            except (np.linalg.LinAlgError, ValueError):
                lam *= 10.0
                continue
            x_new = problem.retract(x, dx)
            r_new, J_new = problem.evaluate(x_new)
            n_eval += 1
            cost_new = float(r_new @ r_new)
            if np.isfinite(cost_new) and cost_new <= cost:
                accepted = True
                break
            lam *= 10.0
            if time.process_time() - t0 > max_time:
                break
        it += 1
        if not accepted:
            status = "no_decrease"
            break
        rel = (cost - cost_new) / max(cost, 1e-300)
        x, r, J, cost = x_new, r_new, J_new, cost_new
        lam = max(lam / 10.0, 1e-12)
        if rel < ftol or np.max(np.abs(dx)) < xtol:
            status = "converged"
            break
    info = {"iterations": it, "cost0": cost0, "cost": cost, "status": status,
            "time": time.process_time() - t0, "evaluations": n_eval,
            "n_residuals": problem.n_r, "n_states": problem.n_x}
    return x, r, J, info


def information_covariance(J):
    """``(cov, rcond)``: inverse of the information ``J^T J`` and its reciprocal condition
    number ``min eig / max eig`` (computed on the unscaled information)."""
    H = J.T @ J
    H = 0.5 * (H + H.T)
    ev = np.linalg.eigvalsh(H)
    rcond = float(ev[0] / ev[-1]) if ev[-1] > 0 else 0.0
    dH = np.sqrt(np.maximum(np.diag(H), 1e-300))
    S = 1.0 / dH
    Hs = H * S[:, None] * S[None, :]
    w, V = np.linalg.eigh(Hs)
    if w[0] <= 0.0:
        return None, rcond
    cov = (V / w) @ V.T
    cov = cov * S[:, None] * S[None, :]
    return 0.5 * (cov + cov.T), rcond
