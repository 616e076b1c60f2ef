"""Shared test helpers for States with two cameras: the camera rig and projected tracks.

Importable as ``from _state_test_helpers import ...`` from any test file: pytest's default
(prepend) import mode puts ``tests/`` on ``sys.path`` when it imports ``tests/conftest.py``.
"""
import numpy as np
from scipy.spatial.transform import Rotation

from openvins_py.feat.feature import Feature
from openvins_py.utils.quat_ops import rot_2_quat
from openvins_py.utils.sensor_calib import CameraCalib


def two_camera_rig():
    """cam0 radtan (EuRoC-like intrinsics) and cam1 equidistant 512x512 (TUM-VI-like), with
    small extrinsic rotations and offsets."""
    def rot(v):
        return Rotation.from_rotvec(v).as_matrix()
    return [CameraCalib(cam_id=0, model="radtan", intrinsics=np.array([458.0, 457.0, 367.0, 248.0]),
                        distortion=np.array([-0.28, 0.074, 2e-4, 1.8e-5]),
                        q_ItoC=rot_2_quat(rot([0.02, -0.03, 0.01])), p_IinC=np.array([0.02, -0.06, 0.01])),
            CameraCalib(cam_id=1, model="equidistant", resolution=(512, 512),
                        intrinsics=np.array([190.0, 191.0, 254.0, 256.0]),
                        distortion=np.array([0.0034, 0.0007, -0.002, 0.0003]),
                        q_ItoC=rot_2_quat(rot([-0.03, 0.02, 0.05])),
                        p_IinC=np.array([-0.09, 0.01, 0.003]))]


def project_feature(state, feature_id, p_FinG, obs, rng, noise_px=0.5, extra_times_cam0=()):
    """Feature ``feature_id`` seen at ``obs = [(clone index, cam id), ...]``.

    Each raw pixel is ``p_FinG`` projected with the State's clone pose, extrinsics and camera
    model (clone index into the sorted clone times), plus N(0, ``noise_px``) noise drawn per
    camera in ascending camera-id order. ``extra_times_cam0`` appends measurements on camera 0
    at those times (repeating its last pixel), e.g. times outside the clone window.
    """
    times = np.array(sorted(state.clones_IMU))
    f = Feature(feature_id)
    for cid in sorted({c for _, c in obs}):
        ks = [k for k, c in obs if c == cid]
        ext = state.calib_IMUtoCAM[cid]
        cam = state.cam_intrinsics_cameras[cid]
        uv = np.empty((len(ks), 2))
        for i, k in enumerate(ks):
            clone = state.clones_IMU[times[k]]
            p_C = ext.Rot() @ clone.Rot() @ (p_FinG - clone.pos()) + ext.pos()
            uv[i] = cam.distort(p_C[:2] / p_C[2])
        uv += rng.normal(0, noise_px, uv.shape)
        ts = times[ks]
        if cid == 0 and len(extra_times_cam0):
            ts = np.concatenate([ts, extra_times_cam0])
            uv = np.vstack([uv, uv[-1:].repeat(len(extra_times_cam0), 0)])
        f.set_measurements(cid, ts, uv, cam.undistort(uv))
    return f


def window_feature_jacobian(window, feat, rep):
    """``(r, H_f, H_x)`` of one triangulated feature in the ``UpdateWindow`` layout (or None):
    the analytic Jacobian kernel for a single feature, for tests that check it against finite
    differences of the State (the updaters call the batched kernels instead)."""
    from openvins_py.update.jacobians import feature_jacobian_kernel
    from openvins_py.update.representations import is_anchored

    obs = window.observations(feat)
    if obs is None or obs[0].size < 2:
        return None
    obs_clone, obs_cam, uv = obs
    anchor_clone, anchor_cam = 0, 0
    if is_anchored(rep):
        anchor_clone = window.clone_index(feat.anchor_clone_timestamp)
        anchor_cam = window.cam_index[feat.anchor_cam_id]
    lam, bearing = window.representation_params(rep, feat.p_FinG, anchor_clone, anchor_cam)
    r, H_f, H_x, ok = feature_jacobian_kernel(
        rep, lam, bearing, anchor_clone, anchor_cam, window.R_GtoI, window.p_IinG,
        window.R_GtoI_lin, window.p_IinG_lin, window.zeros_K3, window.zeros_K3, obs_clone,
        obs_cam, uv, window.R_ItoC, window.p_IinC, window.calib8, window.model_codes,
        window.calib_ext, window.calib_intr, False)
    return (r, H_f, H_x) if ok else None


def fd_discrete_noise(prop, x, ts, wms, ams, noise, boxminus):
    """Reference ``Qd`` of one propagation interval by finite differences of the mean:
    ``sum_k (dx_N/dn_k) Qc/dt (dx_N/dn_k)^T`` for white noise on reading ``k`` (gyro, accel),
    plus the bias random walks injected over step ``k`` and carried by the remaining steps.
    ``prop(x, ts, wms, ams)`` returns ``(x_new, Phi)`` with ``Phi``'s first 15 columns the IMU
    block; ``noise = [sigma_w, sigma_a, sigma_wb, sigma_ab]``; ``boxminus(a, b)`` the 15-dof
    error between two IMU states."""
    x_new = prop(x, ts, wms, ams)[0]
    eps = 1e-6
    Q_ref = np.zeros((15, 15))
    for k in range(ts.size - 1):
        dt = ts[k + 1] - ts[k]
        J = np.empty((15, 6))
        for j in range(6):
            wp, wmn, ap, amn = wms.copy(), wms.copy(), ams.copy(), ams.copy()
            if j < 3:
                wp[k, j] += eps
                wmn[k, j] -= eps
            else:
                ap[k, j - 3] += eps
                amn[k, j - 3] -= eps
            J[:, j] = (boxminus(prop(x, ts, wp, ap)[0], x_new)
                       - boxminus(prop(x, ts, wmn, amn)[0], x_new)) / (2 * eps)
        Qc = np.diag(np.r_[[noise[0] ** 2] * 3, [noise[1] ** 2] * 3]) / dt
        Q_ref += J @ Qc @ J.T
        if k + 1 < ts.size - 1:
            x_k = prop(x, ts[:k + 2], wms[:k + 2], ams[:k + 2])[0]
            Phi_rest = prop(x_k, ts[k + 1:], wms[k + 1:], ams[k + 1:])[1][:, :15]
        else:
            Phi_rest = np.eye(15)
        B = np.zeros((15, 15))
        B[9:12, 9:12] = noise[2] ** 2 * dt * np.eye(3)
        B[12:15, 12:15] = noise[3] ** 2 * dt * np.eye(3)
        Q_ref += Phi_rest @ B @ Phi_rest.T
    return Q_ref
