"""Errors of an initialization against ground truth (yaw- and position-invariant parts).

A truth state is the 16-vector ``[q_GtoI, p_IinG, v_IinG, b_g, b_a]`` (the simulator's
``get_state`` row without its time column).
"""
import numpy as np

from ..utils.quat_ops import log_so3, quat_2_rot


def gauge_yaw(R_GtoI_true, R_GtoI_est):
    """Yaw ``psi`` of ``rot_z(psi) = R_{G_est -> G_true}`` that best maps the estimated
    attitude onto the true one (maximizes ``tr(Rz^T R_ItoG_true R_ItoG_est^T)``): defined for
    any attitude, unlike the heading of one IMU axis, which fails when that axis points up."""
    M = R_GtoI_true.T @ R_GtoI_est
    return float(np.arctan2(M[1, 0] - M[0, 1], M[0, 0] + M[1, 1]))


def rot_z(psi):
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def state_errors(est, truth):
    """``dict``: gravity direction error [deg] (angle between the global z axes seen in the IMU
    frame), IMU-frame velocity error [m/s], bias error norms."""
    Re = quat_2_rot(np.asarray(est[0:4], dtype=np.float64))
    Rt = quat_2_rot(np.asarray(truth[0:4], dtype=np.float64))
    c = np.clip(Re[:, 2] @ Rt[:, 2], -1.0, 1.0)
    return {
        "grav_deg": float(np.degrees(np.arccos(c))),
        "vel_mps": float(np.linalg.norm(Re @ est[7:10] - Rt @ truth[7:10])),
        "bg": float(np.linalg.norm(est[10:13] - truth[10:13])),
        "ba": float(np.linalg.norm(est[13:16] - truth[13:16])),
    }


def ori_vel_error(est, truth, est_anchor, truth_anchor):
    """Orientation-velocity error ``[dtheta (3), dv (3)]`` of ``est`` in the filter's error
    convention (``R_true = exp(-dtheta) R_est``, ``dv = v_true - v_est``), with the truth
    rotated about the global z axis so that the anchor (the first clone, whose yaw the
    initializer fixes) has the estimated yaw."""
    R_a_t = quat_2_rot(np.asarray(truth_anchor[0:4], dtype=np.float64))
    R_a_e = quat_2_rot(np.asarray(est_anchor[0:4], dtype=np.float64))
    Rz = rot_z(gauge_yaw(R_a_t, R_a_e))  # R_{G_est -> G_true}
    Rt = quat_2_rot(np.asarray(truth[0:4], dtype=np.float64)) @ Rz
    Re = quat_2_rot(np.asarray(est[0:4], dtype=np.float64))
    dth = -log_so3(np.ascontiguousarray(Rt @ Re.T))
    dv = Rz.T @ np.asarray(truth[7:10]) - np.asarray(est[7:10])
    return np.concatenate([dth, dv])


def nees_ori_vel(result, truth_at):
    """NEES of the orientation-velocity error (6 dof) of an :class:`InitResult`, for the
    raw (before inflation) and the inflated covariance. ``truth_at(t)`` -> truth 16-vector."""
    t0 = min(result.clone_states)
    e = ori_vel_error(result.imu_state, truth_at(result.timestamp), result.clone_states[t0],
                      truth_at(t0))
    idx = np.r_[0:3, 6:9]
    out = {}
    for name, P in (("raw", result.covariance_raw), ("inflated", result.covariance)):
        Pm = P[np.ix_(idx, idx)]
        out[name] = float(e @ np.linalg.solve(Pm, e))
    return out
