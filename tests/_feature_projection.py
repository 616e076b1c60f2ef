"""Shared test helper: a feature track made by projecting a 3D point with a State.

Importable as ``from _feature_projection import ...`` from any test file: pytest's default
(prepend) import mode puts ``tests/`` on ``sys.path`` when it imports ``tests/conftest.py``.
"""
import numpy as np

from openvins_py.feat.feature import Feature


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
