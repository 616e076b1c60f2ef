"""Stacked camera-measurement Jacobians of one feature (seed: "Camera Measurement Update").

Measurement chain for observation ``i`` of clone ``k`` through camera ``c``::

    p_FinG  = h_r(lambda, anchor clone, anchor camera extrinsics)   (representations.py)
    p_FinIi = R_GtoIk (p_FinG - p_IkinG)
    p_FinCi = R_ItoC_c p_FinIi + p_IinC_c                           (h_t)
    z_n     = [x/z, y/z]                                            (h_p)
    z       = distort(z_n, zeta_c)                                  (h_d, cam/kernels.py)

Residual ``r = z_raw - h(x)`` in raw pixels; ``r ~ H_x dx + H_f dlambda + n``.

Error conventions (left errors): clone ``[dtheta, dp_IinG]`` with
``R_GtoI = (I - [dtheta]x) R_hat``; extrinsics ``[dtheta, dp_IinC]`` with
``R_ItoC = (I - [dtheta]x) R_hat``; intrinsics ``zeta = [fx fy cx cy d0 d1 d2 d3]`` additive.

Column layout of ``H_x`` (``K`` clones, ``C`` cameras, all passed clones/cameras get columns)::

    [clone 0 (6) | ... | clone K-1 (6) |
     cam 0: extrinsic (6, if calib_extrinsics), intrinsic (8, if calib_intrinsics) | ... cam C-1 |
     time offset (1, if calib_timeoffset)]

Anchored representations add their anchor Jacobians into the anchor clone's columns and (when
extrinsics are calibrated) into the anchor camera's extrinsic columns.

Time offset. Convention ``t_imu = t_cam + t_d``: the image stamped ``t_cam`` was taken at IMU time
``t_cam + t_d``; clones are taken at ``t_cam + t_d_hat``. A true offset ``t_d_hat + dt`` means the
true pose at image time is the clone pose moved forward by ``dt``. With IMU kinematics
``dR_GtoI/dt = -[w_I]x R_GtoI`` (``w_I`` angular velocity in the IMU frame, i.e. ``w_m - b_g``)::

    R_GtoI(t + dt) = (I - [w_I dt]x) R_GtoI(t)   ->  dtheta/dt_d = w_I
    p_IinG(t + dt) = p_IinG(t) + v_IinG dt      ->  dp/dt_d     = v_IinG

so ``dpose_k/dt_d = [w_I_k, v_IinG_k]`` (OpenVINS's ``[last_w, v]`` at cloning; equivalently
``R_GtoI w_G`` if the angular velocity is known in the global frame). The time-offset column is
``sum_k H_clone_k @ [w_k; v_k]`` over all clones, anchor included. NOTE: OpenVINS itself moves
this dependence into the clone covariance at cloning time; use this column only if the clone
covariance does not already carry it (otherwise pass ``calib_timeoffset=False``).

First-estimate Jacobians: the residual uses ``R_GtoI, p_IinG``; the ``h_t`` Jacobians use
``R_GtoI_lin, p_IinG_lin`` (pass the same arrays without FEJ). As in OpenVINS, ``p_FinG``, the
representation Jacobians and the distortion Jacobian use the current estimate.
"""
from typing import NamedTuple, Optional

import numpy as np
from numba import njit

from openvins_py.cam.kernels import MODEL_EQUI, MODEL_RADTAN, distort_point, jacobians_point
from openvins_py.update.representations import (
    REP_NAMES,
    is_anchored,
    rep_code,
    rep_size,
    representation_jacobians,
)

CLONE_WIDTH = 6
EXTRINSIC_WIDTH = 6
INTRINSIC_WIDTH = 8
TIMEOFFSET_WIDTH = 1


@njit(cache=True)
def _num_state_cols(n_clones, n_cams, calib_extrinsics, calib_intrinsics, calib_timeoffset):
    per_cam = (6 if calib_extrinsics else 0) + (8 if calib_intrinsics else 0)
    return 6 * n_clones + n_cams * per_cam + (1 if calib_timeoffset else 0)


@njit(cache=True)
def _point_in_frames(R_GtoI, p_IinG, p_FinG, R_ItoC, p_IinC, d, p_FinI, p_FinC):
    """Fill ``d = p_FinG - p_IinG``, ``p_FinI = R_GtoI d`` and ``p_FinC = R_ItoC p_FinI + p_IinC``."""
    for a in range(3):
        d[a] = p_FinG[a] - p_IinG[a]
    for a in range(3):
        p_FinI[a] = R_GtoI[a, 0] * d[0] + R_GtoI[a, 1] * d[1] + R_GtoI[a, 2] * d[2]
    for a in range(3):
        p_FinC[a] = R_ItoC[a, 0] * p_FinI[0] + R_ItoC[a, 1] * p_FinI[1] \
            + R_ItoC[a, 2] * p_FinI[2] + p_IinC[a]


@njit(cache=True)
def feature_jacobian_kernel(rep, lam, bearing, anchor_clone, anchor_cam,
                            R_GtoI, p_IinG, R_GtoI_lin, p_IinG_lin, w_I, v_IinG,
                            obs_clone, obs_cam, uv,
                            R_ItoC, p_IinC, calib8, model_codes,
                            calib_extrinsics, calib_intrinsics, calib_timeoffset):
    """Residual and Jacobians of one feature with ``M`` observations.

    Shapes: ``lam (rep_size,)``, ``bearing (3,)``, ``R_GtoI/R_GtoI_lin (K,3,3)``,
    ``p_IinG/p_IinG_lin/w_I/v_IinG (K,3)``, ``obs_clone/obs_cam (M,) int``, ``uv (M,2)``,
    ``R_ItoC (C,3,3)``, ``p_IinC (C,3)``, ``calib8 (C,8)``, ``model_codes (C,) int``.
    Returns ``(r (2M,), H_f (2M, rep_size), H_x (2M, n_x), all_positive_depth)``; the column
    layout is in the module docstring. Indices are not range-checked here (the Python wrapper
    :func:`get_feature_jacobian_full` does).
    """
    n_clones = R_GtoI.shape[0]
    n_cams = R_ItoC.shape[0]
    n_obs = uv.shape[0]
    n_f = rep_size(rep)
    per_cam = (6 if calib_extrinsics else 0) + (8 if calib_intrinsics else 0)
    intr_off = 6 if calib_extrinsics else 0
    cam_base = 6 * n_clones
    n_x = _num_state_cols(n_clones, n_cams, calib_extrinsics, calib_intrinsics, calib_timeoffset)
    res = np.zeros(2 * n_obs)
    H_f = np.zeros((2 * n_obs, n_f))
    H_x = np.zeros((2 * n_obs, n_x))

    anchored = is_anchored(rep)
    if anchored:
        p_FinG, dpf_dlam, dpf_da, dpf_de = representation_jacobians(
            rep, lam, R_GtoI[anchor_clone], p_IinG[anchor_clone],
            R_ItoC[anchor_cam], p_IinC[anchor_cam], bearing)
    else:
        p_FinG, dpf_dlam, dpf_da, dpf_de = representation_jacobians(
            rep, lam, R_GtoI[0], p_IinG[0], R_ItoC[0], p_IinC[0], bearing)

    all_positive = True
    zn = np.empty(2)
    d = np.empty(3)
    p_FinI = np.empty(3)
    p_FinC = np.empty(3)
    dzn_dpc = np.zeros((2, 3))
    A = np.empty((2, 3))     # dz/dp_FinC
    B = np.empty((2, 3))     # dz/dp_FinI = A R_ItoC
    D = np.empty((2, 3))     # dz/dp_FinG = B R_GtoI
    for i in range(n_obs):
        k = obs_clone[i]
        c = obs_cam[i]
        Rc = R_ItoC[c]
        # --- residual at the current estimate
        _point_in_frames(R_GtoI[k], p_IinG[k], p_FinG, Rc, p_IinC[c], d, p_FinI, p_FinC)
        if not (p_FinC[2] > 0.0):
            all_positive = False
        zn[0] = p_FinC[0] / p_FinC[2]
        zn[1] = p_FinC[1] / p_FinC[2]
        uv_pred = distort_point(model_codes[c], zn, calib8[c])
        res[2 * i] = uv[i, 0] - uv_pred[0]
        res[2 * i + 1] = uv[i, 1] - uv_pred[1]
        dz_dzn, dz_dzeta = jacobians_point(model_codes[c], zn, calib8[c])

        # --- h_t Jacobians at the linearization (FEJ) pose
        Rk = R_GtoI_lin[k]
        _point_in_frames(Rk, p_IinG_lin[k], p_FinG, Rc, p_IinC[c], d, p_FinI, p_FinC)
        iz = 1.0 / p_FinC[2]
        dzn_dpc[0, 0] = iz
        dzn_dpc[0, 2] = -p_FinC[0] * iz * iz
        dzn_dpc[1, 1] = iz
        dzn_dpc[1, 2] = -p_FinC[1] * iz * iz
        for r in range(2):
            for a in range(3):
                A[r, a] = dz_dzn[r, 0] * dzn_dpc[0, a] + dz_dzn[r, 1] * dzn_dpc[1, a]
        for r in range(2):
            for a in range(3):
                B[r, a] = A[r, 0] * Rc[0, a] + A[r, 1] * Rc[1, a] + A[r, 2] * Rc[2, a]
        for r in range(2):
            for a in range(3):
                D[r, a] = B[r, 0] * Rk[0, a] + B[r, 1] * Rk[1, a] + B[r, 2] * Rk[2, a]

        for r in range(2):
            row = 2 * i + r
            # feature
            for j in range(n_f):
                H_f[row, j] = D[r, 0] * dpf_dlam[0, j] + D[r, 1] * dpf_dlam[1, j] \
                    + D[r, 2] * dpf_dlam[2, j]
            # clone k: dtheta -> B [p_FinI]x, dp -> -D
            col = 6 * k
            H_x[row, col + 0] += B[r, 1] * p_FinI[2] - B[r, 2] * p_FinI[1]
            H_x[row, col + 1] += B[r, 2] * p_FinI[0] - B[r, 0] * p_FinI[2]
            H_x[row, col + 2] += B[r, 0] * p_FinI[1] - B[r, 1] * p_FinI[0]
            for a in range(3):
                H_x[row, col + 3 + a] -= D[r, a]
            # anchor terms through p_FinG
            if anchored:
                col = 6 * anchor_clone
                for j in range(6):
                    H_x[row, col + j] += D[r, 0] * dpf_da[0, j] + D[r, 1] * dpf_da[1, j] \
                        + D[r, 2] * dpf_da[2, j]
                if calib_extrinsics:
                    col = cam_base + per_cam * anchor_cam
                    for j in range(6):
                        H_x[row, col + j] += D[r, 0] * dpf_de[0, j] + D[r, 1] * dpf_de[1, j] \
                            + D[r, 2] * dpf_de[2, j]
            # extrinsics of camera c: dtheta -> A [p_FinC - p_IinC]x, dp -> A
            if calib_extrinsics:
                col = cam_base + per_cam * c
                q0 = p_FinC[0] - p_IinC[c, 0]
                q1 = p_FinC[1] - p_IinC[c, 1]
                q2 = p_FinC[2] - p_IinC[c, 2]
                H_x[row, col + 0] += A[r, 1] * q2 - A[r, 2] * q1
                H_x[row, col + 1] += A[r, 2] * q0 - A[r, 0] * q2
                H_x[row, col + 2] += A[r, 0] * q1 - A[r, 1] * q0
                for a in range(3):
                    H_x[row, col + 3 + a] += A[r, a]
            if calib_intrinsics:
                col = cam_base + per_cam * c + intr_off
                for j in range(8):
                    H_x[row, col + j] += dz_dzeta[r, j]

    if calib_timeoffset:
        col_td = n_x - 1
        for row in range(2 * n_obs):
            s = 0.0
            for k in range(n_clones):
                for a in range(3):
                    s += H_x[row, 6 * k + a] * w_I[k, a] + H_x[row, 6 * k + 3 + a] * v_IinG[k, a]
            H_x[row, col_td] = s
    return res, H_f, H_x, all_positive


# ---------------------------------------------------------------------------------------------
# Python wrapper
# ---------------------------------------------------------------------------------------------
class ColumnBlock(NamedTuple):
    """A block of ``H_x`` columns: ``kind`` in {'clone', 'extrinsic', 'intrinsic', 'timeoffset'},
    ``index`` the clone / camera index (None for the time offset), ``start`` its first column
    and ``width`` its number of columns."""
    kind: str
    index: Optional[int]
    start: int
    width: int


class FeatureJacobian(NamedTuple):
    r: np.ndarray          # (2M,) raw-pixel residual z - h(x)
    H_f: np.ndarray        # (2M, rep_size)
    H_x: np.ndarray        # (2M, n_x)
    layout: list           # list of ColumnBlock, in column order
    all_positive_depth: bool


def column_layout(n_clones, n_cams, calib_extrinsics, calib_intrinsics, calib_timeoffset):
    """List of :class:`ColumnBlock` describing the ``H_x`` columns (see module docstring)."""
    blocks = []
    col = 0
    for k in range(n_clones):
        blocks.append(ColumnBlock("clone", k, col, CLONE_WIDTH))
        col += CLONE_WIDTH
    for c in range(n_cams):
        if calib_extrinsics:
            blocks.append(ColumnBlock("extrinsic", c, col, EXTRINSIC_WIDTH))
            col += EXTRINSIC_WIDTH
        if calib_intrinsics:
            blocks.append(ColumnBlock("intrinsic", c, col, INTRINSIC_WIDTH))
            col += INTRINSIC_WIDTH
    if calib_timeoffset:
        blocks.append(ColumnBlock("timeoffset", None, col, TIMEOFFSET_WIDTH))
    return blocks


def _as_f64(name, a, shape):
    arr = np.ascontiguousarray(a, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"update.jacobians.get_feature_jacobian_full: {name} has shape "
                         f"{arr.shape}, expected {shape}")
    return arr


def get_feature_jacobian_full(rep, lam, R_GtoI, p_IinG, obs_clone, obs_cam, uv,
                              R_ItoC, p_IinC, calib8, model_codes,
                              calib_extrinsics=False, calib_intrinsics=False,
                              calib_timeoffset=False, anchor_clone=0, anchor_cam=0,
                              bearing=None, w_I=None, v_IinG=None,
                              R_GtoI_lin=None, p_IinG_lin=None):
    """Validated front-end of :func:`feature_jacobian_kernel`.

    ``rep`` is a code or name (see ``representations.REP_CODES``). ``w_I`` (K,3) angular
    velocities in each clone's IMU frame and ``v_IinG`` (K,3) velocities are needed only with
    ``calib_timeoffset``; ``bearing`` (3,) only for ANCHORED_INVERSE_DEPTH_SINGLE;
    ``R_GtoI_lin / p_IinG_lin`` are optional first estimates (default: the estimates).
    Returns a :class:`FeatureJacobian` ``(r, H_f, H_x, layout, all_positive_depth)``.
    """
    fn = "update.jacobians.get_feature_jacobian_full"
    code = rep_code(rep)
    n_f = 1 if code == 5 else 3
    R_GtoI = np.ascontiguousarray(R_GtoI, dtype=np.float64)
    if R_GtoI.ndim != 3 or R_GtoI.shape[1:] != (3, 3) or R_GtoI.shape[0] < 1:
        raise ValueError(f"{fn}: R_GtoI must be (K,3,3) with K >= 1, got {R_GtoI.shape}")
    n_clones = R_GtoI.shape[0]
    R_ItoC = np.ascontiguousarray(R_ItoC, dtype=np.float64)
    if R_ItoC.ndim != 3 or R_ItoC.shape[1:] != (3, 3) or R_ItoC.shape[0] < 1:
        raise ValueError(f"{fn}: R_ItoC must be (C,3,3) with C >= 1, got {R_ItoC.shape}")
    n_cams = R_ItoC.shape[0]
    uv = np.ascontiguousarray(uv, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"{fn}: uv must be (M,2), got {uv.shape}")
    n_obs = uv.shape[0]
    lam = _as_f64("lam", np.atleast_1d(lam), (n_f,))
    p_IinG = _as_f64("p_IinG", p_IinG, (n_clones, 3))
    p_IinC = _as_f64("p_IinC", p_IinC, (n_cams, 3))
    calib8 = _as_f64("calib8", calib8, (n_cams, 8))
    R_GtoI_lin = R_GtoI if R_GtoI_lin is None else _as_f64("R_GtoI_lin", R_GtoI_lin,
                                                            (n_clones, 3, 3))
    p_IinG_lin = p_IinG if p_IinG_lin is None else _as_f64("p_IinG_lin", p_IinG_lin,
                                                            (n_clones, 3))
    if calib_timeoffset:
        if w_I is None or v_IinG is None:
            raise ValueError(f"{fn}: calib_timeoffset needs w_I and v_IinG (K,3)")
        w_I = _as_f64("w_I", w_I, (n_clones, 3))
        v_IinG = _as_f64("v_IinG", v_IinG, (n_clones, 3))
    else:
        w_I = np.zeros((n_clones, 3))
        v_IinG = w_I
    if code == 5:
        if bearing is None:
            raise ValueError(f"{fn}: {REP_NAMES[5]} needs the fixed unit bearing (3,)")
        bearing = _as_f64("bearing", bearing, (3,))
    else:
        bearing = np.zeros(3) if bearing is None else _as_f64("bearing", bearing, (3,))
    obs_clone = np.ascontiguousarray(obs_clone, dtype=np.int64)
    obs_cam = np.ascontiguousarray(obs_cam, dtype=np.int64)
    if obs_clone.shape != (n_obs,) or obs_cam.shape != (n_obs,):
        raise ValueError(f"{fn}: obs_clone {obs_clone.shape} and obs_cam {obs_cam.shape} must "
                         f"be ({n_obs},) like uv")
    if n_obs and (obs_clone.min() < 0 or obs_clone.max() >= n_clones):
        raise ValueError(f"{fn}: obs_clone index out of range [0, {n_clones})")
    if n_obs and (obs_cam.min() < 0 or obs_cam.max() >= n_cams):
        raise ValueError(f"{fn}: obs_cam index out of range [0, {n_cams})")
    model_codes = np.ascontiguousarray(model_codes, dtype=np.int64)
    if model_codes.shape != (n_cams,) or not np.all(np.isin(model_codes,
                                                            (MODEL_RADTAN, MODEL_EQUI))):
        raise ValueError(f"{fn}: model_codes must be ({n_cams},) of {MODEL_RADTAN} (radtan) "
                         f"or {MODEL_EQUI} (equidistant), got {model_codes}")
    anchor_clone = int(anchor_clone)
    anchor_cam = int(anchor_cam)
    if code >= 2:
        if not 0 <= anchor_clone < n_clones:
            raise ValueError(f"{fn}: anchor_clone {anchor_clone} out of range [0, {n_clones})")
        if not 0 <= anchor_cam < n_cams:
            raise ValueError(f"{fn}: anchor_cam {anchor_cam} out of range [0, {n_cams})")
    r, H_f, H_x, ok = feature_jacobian_kernel(
        code, lam, bearing, anchor_clone, anchor_cam, R_GtoI, p_IinG, R_GtoI_lin, p_IinG_lin,
        w_I, v_IinG, obs_clone, obs_cam, uv, R_ItoC, p_IinC, calib8, model_codes,
        bool(calib_extrinsics), bool(calib_intrinsics), bool(calib_timeoffset))
    layout = column_layout(n_clones, n_cams, calib_extrinsics, calib_intrinsics,
                           calib_timeoffset)
    return FeatureJacobian(r, H_f, H_x, layout, bool(ok))
