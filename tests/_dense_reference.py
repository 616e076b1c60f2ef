"""Plain dense NumPy reference of the visual EKF updates (not a test module).

Nothing here calls the package's Jacobian, nullspace, compression or update kernels:

- the measurement model is written out (point in the camera through the clone pose and the
  extrinsics, pixel through OpenCV's ``projectPoints`` / ``fisheye.projectPoints``);
- every Jacobian is a central finite difference on the State's error states (left rotation
  errors ``R = exp(-[dtheta]x) R_hat``, additive positions, intrinsics and landmarks);
- the feature is removed with the left nullspace of its Jacobian from an SVD;
- the update is the textbook EKF on the full covariance, ``K = P H^T (H P H^T + R)^-1``.

Importable as ``from _dense_reference import ...`` (``tests/`` is on ``sys.path``, see
``_state_test_helpers``).
"""
import copy

import cv2
import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

FD_STEP = 1e-6
# |error of a central difference| ~ h^2 |f'''| + eps |f| / h: with pixels of ~500 and unit
# third derivatives, ~1e-10 relative to H; the comparisons below allow 1e-6 (relative).


def left_rotate(R, dtheta):
    return Rotation.from_rotvec(-np.asarray(dtheta, dtype=np.float64)).as_matrix() @ R


def rotation_error(R_new, R_old):
    """``dtheta`` with ``R_new = exp(-[dtheta]x) R_old``."""
    return -Rotation.from_matrix(R_new @ R_old.T).as_rotvec()


def project(model_code, calib8, p_C):
    """Pixel of the camera-frame point ``p_C`` (model 0 radtan, 1 equidistant) by OpenCV."""
    fx, fy, cx, cy = calib8[:4]
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    pts = np.asarray(p_C, dtype=np.float64).reshape(1, 1, 3)
    z = np.zeros((3, 1))
    if model_code == 0:
        uv, _ = cv2.projectPoints(pts, z, z, K, np.asarray(calib8[4:8], dtype=np.float64))
    else:
        uv, _ = cv2.fisheye.projectPoints(pts, z, z, K, np.asarray(calib8[4:8], dtype=np.float64))
    return uv.reshape(2)


def _sph(theta, phi):
    return np.array([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)])


def local_point(rep, lam, bearing=None):
    """The point of representation code ``rep`` in its own frame (G or the anchor camera), from
    the definitions in the seed's "Point Feature Representations"."""
    lam = np.asarray(lam, dtype=np.float64)
    if rep in (0, 2):
        return lam.copy()
    if rep in (1, 3):
        return _sph(lam[0], lam[1]) / lam[2]
    if rep == 4:
        return np.array([lam[0], lam[1], 1.0]) / lam[2]
    if rep == 5:
        return np.asarray(bearing, dtype=np.float64) / lam[0]
    raise ValueError(rep)


class Point:
    """An evaluation point of the measurement model: clone poses, extrinsics, intrinsics and
    landmark parameters, each perturbable along its error state."""

    def __init__(self, state, fej=False):
        self.clones = {t: [c.Rot_fej() if fej else c.Rot(), c.pos_fej() if fej else c.pos()]
                       for t, c in state.clones_IMU.items()}
        self.ext = {c: [e.Rot(), e.pos()] for c, e in state.calib_IMUtoCAM.items()}
        self.intr = {c: np.array(v.value, dtype=np.float64) for c, v in state.cam_intrinsics.items()}
        self.models = {c: int(cam.model_code) for c, cam in state.cam_intrinsics_cameras.items()}
        self.lms = {f: np.array(lm.fej if fej else lm.value, dtype=np.float64)
                    for f, lm in state.features_SLAM.items()}

    def moved(self, handle, j, h):
        """Copy with error component ``j`` of variable ``handle`` moved by ``h``."""
        out = copy.copy(self)
        kind, key = handle
        if kind in ("clone", "ext"):
            table = dict(self.clones if kind == "clone" else self.ext)
            R, p = table[key]
            d = np.zeros(3)
            d[j % 3] = h
            table[key] = [left_rotate(R, d), p] if j < 3 else [R, p + d]
            setattr(out, "clones" if kind == "clone" else "ext", table)
        else:
            table = dict(self.intr if kind == "intr" else self.lms)
            v = table[key].copy()
            v[j] += h
            table[key] = v
            setattr(out, "intr" if kind == "intr" else "lms", table)
        return out

    def pixel(self, p_FinG, t, cam):
        R_GtoI, p_IinG = self.clones[t]
        R_ItoC, p_IinC = self.ext[cam]
        return project(self.models[cam], self.intr[cam], R_ItoC @ (R_GtoI @ (p_FinG - p_IinG)) + p_IinC)

    def landmark_in_global(self, lm, bearing=None, lam=None, rep=None):
        """The landmark's global point; ``lam``/``rep`` replace its parameters/representation."""
        rep = _rep(lm) if rep is None else rep
        p = local_point(rep, self.lms[lm.featid] if lam is None else lam, bearing)
        if rep in (0, 1):
            return p
        R_GtoI, p_IinG = self.clones[lm.anchor_clone_timestamp]
        R_ItoC, p_IinC = self.ext[lm.anchor_cam_id]
        return R_GtoI.T @ (R_ItoC.T @ (p - p_IinC)) + p_IinG


def _rep(lm):
    from openvins_py.update.representations import rep_code
    return rep_code(lm.feat_representation)


def handles(state):
    """``{variable id: (kind, key)}`` of the variables a visual measurement depends on."""
    out = {}
    for t, v in state.clones_IMU.items():
        out[v.id] = ("clone", t)
    if state.options.do_calib_camera_pose:
        for c, v in state.calib_IMUtoCAM.items():
            out[v.id] = ("ext", c)
    if state.options.do_calib_camera_intrinsics:
        for c, v in state.cam_intrinsics.items():
            out[v.id] = ("intr", c)
    for f, v in state.features_SLAM.items():
        out[v.id] = ("lm", f)
    return out


def window_measurements(state, feat):
    """``[(t, cam, uv)]`` of the feature's measurements at clone times of known cameras."""
    out = []
    for cam, ts in feat.timestamps.items():
        if cam not in state.calib_IMUtoCAM:
            continue
        for t, uv in zip(ts, np.asarray(feat.uvs[cam], dtype=np.float64).reshape(-1, 2)):
            if float(t) in state.clones_IMU:
                out.append((float(t), cam, uv))
    return out


def clones_cam(state):
    """``{cam: {t: (R_GtoC, p_CinG)}}`` of the clone camera poses, for triangulation."""
    out = {}
    for c, e in state.calib_IMUtoCAM.items():
        R_ItoC, p_IinC = e.Rot(), e.pos()
        out[c] = {t: (R_ItoC @ v.Rot(), v.pos() - (R_ItoC @ v.Rot()).T @ p_IinC)
                  for t, v in state.clones_IMU.items()}
    return out


def _fd(fun, x_point, n_state, hmap, extra=None):
    """``d fun / d x`` by central differences of ``fun(point)`` over the state's error columns (and ``extra``:
    a list of functions ``g(h) -> residual`` for nuisance columns). Returns ``(H, H_extra)``."""
    r0 = fun(x_point)
    H = np.zeros((r0.size, n_state))
    for vid, handle in hmap.items():
        size = 8 if handle[0] == "intr" else (6 if handle[0] in ("clone", "ext")
                                              else x_point.lms[handle[1]].size)
        for j in range(size):
            rp_ = fun(x_point.moved(handle, j, FD_STEP))
            rm_ = fun(x_point.moved(handle, j, -FD_STEP))
            H[:, vid + j] = (rp_ - rm_) / (2 * FD_STEP)
    Hx = None
    if extra:
        Hx = np.column_stack([(g(FD_STEP) - g(-FD_STEP)) / (2 * FD_STEP) for g in extra])
    return H, Hx


def left_nullspace(A):
    """Orthonormal basis ``(m, m - rank)`` of ``{y : y^T A = 0}`` from an SVD."""
    U, s, _ = np.linalg.svd(A, full_matrices=True)
    rank = int(np.sum(s > s[0] * 1e-10)) if s.size else 0
    return U[:, rank:]


def msckf_feature_system(state, feat, p_FinG, lin=None):
    """``(r, H)`` of one MSCKF feature at the global point ``p_FinG``: full-state columns,
    the point's 3 columns projected out (SVD). ``lin``: linearization point (default: the
    current estimates)."""
    cur = Point(state)
    lin = cur if lin is None else lin
    meas = window_measurements(state, feat)
    n = state.Cov.shape[0]
    hmap = {k: v for k, v in handles(state).items() if v[0] != "lm"}

    def h(point, p=p_FinG):
        return np.concatenate([point.pixel(p, t, c) for t, c, _ in meas])

    z = np.concatenate([uv for _, _, uv in meas])
    r = z - h(cur)
    H, H_f = _fd(h, lin, n, hmap,
                 extra=[(lambda s, k=k: h(lin, p_FinG + s * np.eye(3)[k])) for k in range(3)])
    U2 = left_nullspace(H_f)
    return U2.T @ r, U2.T @ H


def slam_landmark_system(state, feat, lm, lin):
    """``(r, H)`` of a SLAM landmark's new measurements, full-state columns (the landmark's
    included). Residual at the current estimates, Jacobians at ``lin``. The single-depth
    landmark's bearing is a nuisance: its two directions (``alpha``, ``beta`` of the
    MSCKF inverse depth, ``p = [alpha, beta, 1] / rho`` in the anchor camera, at fixed
    ``rho``) are projected out by an SVD."""
    cur = Point(state)
    meas = window_measurements(state, feat)
    n = state.Cov.shape[0]
    hmap = handles(state)
    rep = _rep(lm)
    bearing = None if lm.bearing_single is None else np.asarray(lm.bearing_single, dtype=np.float64)

    single_lin = getattr(lin, "single_lin", {}).get(lm.featid)

    def h(point, lam=None, rep_=None):
        if lam is None and rep == 5 and getattr(point, "single_lin", None) is not None \
                and lm.featid in point.single_lin:
            # the single depth linearized through the MSCKF inverse depth of its FEJ-anchor
            # point: d lambda_3 / d rho = 1 / b_z (lambda = [b_x, b_y, rho] / b_z)
            d_rho = point.lms[lm.featid][0] - point.single_base[lm.featid]
            lam, rep_ = point.single_lin[lm.featid] + np.array([0.0, 0.0, d_rho / bearing[2]]), 4
        p = point.landmark_in_global(lm, bearing, lam, rep_)
        return np.concatenate([point.pixel(p, t, c) for t, c, _ in meas])

    z = np.concatenate([uv for _, _, uv in meas])
    r = z - h(cur)
    extra = None
    if rep == 5:
        # the same point through the MSCKF inverse depth: b / rho = [alpha, beta, 1] / rho_m
        if single_lin is not None:
            a0 = single_lin
        else:
            rho = lin.lms[lm.featid][0]
            a0 = np.array([bearing[0] / bearing[2], bearing[1] / bearing[2], rho / bearing[2]])
        extra = [(lambda s, k=k: h(lin, a0 + s * np.eye(3)[k], 4)) for k in range(2)]
    H, H_b = _fd(h, lin, n, hmap, extra=extra)
    if H_b is not None:
        U2 = left_nullspace(H_b)
        return U2.T @ r, U2.T @ H
    return r, H


def anchored_params(rep, p_A):
    """Parameters of representation ``rep`` (2, 3, 4; 5 as 4) of the anchor-camera point
    ``p_A`` (the inverse of :func:`local_point`)."""
    x, y, z = p_A
    if rep == 2:
        return np.array(p_A, dtype=np.float64)
    if rep == 3:
        d = np.linalg.norm(p_A)
        return np.array([np.arctan2(y, x), np.arccos(z / d), 1.0 / d])
    return np.array([x / z, y / z, 1.0 / z])


def linearization_point(state):
    """The point where the updaters take Jacobians: with FEJ the clones' first estimates and
    global landmarks' first estimates; an anchored landmark at the global point of its
    estimate seen from its anchor's first-estimate pose (OpenVINS: the point where the
    estimate puts it, in the FEJ anchor frame); extrinsics and intrinsics at their current
    values."""
    if not state.options.do_fej:
        return Point(state)
    cur = Point(state)
    lin = Point(state)
    fej = Point(state, fej=True)
    lin.clones = fej.clones
    lin.single_lin, lin.single_base = {}, {}
    for f, lm in state.features_SLAM.items():
        rep = _rep(lm)
        if rep in (0, 1):
            lin.lms[f] = fej.lms[f]
            continue
        bearing = None if lm.bearing_single is None else np.asarray(lm.bearing_single, dtype=np.float64)
        p_G = cur.landmark_in_global(lm, bearing)
        R_GtoI, p_IinG = lin.clones[lm.anchor_clone_timestamp]
        R_ItoC, p_IinC = lin.ext[lm.anchor_cam_id]
        p_A = R_ItoC @ (R_GtoI @ (p_G - p_IinG)) + p_IinC
        if rep == 5:
            lin.single_lin[f] = anchored_params(4, p_A)
            lin.single_base[f] = float(lin.lms[f][0])
        else:
            lin.lms[f] = anchored_params(rep, p_A)
    return lin


def gate(state, r, H, sigma2, mult, percentile=0.95):
    """Chi2 gate on the full covariance (scipy.stats threshold)."""
    S = H @ state.Cov @ H.T + sigma2 * np.eye(r.size)
    return float(r @ np.linalg.solve(S, r)) < mult * chi2.ppf(percentile, r.size)


def ekf_update(P, H, r, sigma2):
    """Textbook EKF: ``(dx, P+)`` with ``R = sigma2 I`` (Joseph form for the covariance)."""
    S = H @ P @ H.T + sigma2 * np.eye(r.size)
    K = np.linalg.solve(S, H @ P).T
    IKH = np.eye(P.shape[0]) - K @ H
    P_new = IKH @ P @ IKH.T + sigma2 * K @ K.T
    return K @ r, 0.5 * (P_new + P_new.T)


def applied_correction(state_before, state_after):
    """The error-state correction the package applied: ``dx`` over the covariance columns of
    the variables of ``state_before`` (left rotation errors for the quaternions)."""
    dx = np.zeros(state_before.Cov.shape[0])
    for vb, va in zip(state_before.variables, state_after.variables):
        if va.size == 6 and vb.value.size == 7:  # PoseJPL [q, p]
            dx[vb.id:vb.id + 3] = rotation_error(va.Rot(), vb.Rot())
            dx[vb.id + 3:vb.id + 6] = va.pos() - vb.pos()
        elif va.size == 15:  # IMU [q p v bg ba]
            dx[vb.id:vb.id + 3] = rotation_error(va.Rot(), vb.Rot())
            dx[vb.id + 3:vb.id + 15] = va.value[4:16] - vb.value[4:16]
        else:
            dx[vb.id:vb.id + va.size] = np.asarray(va.value) - np.asarray(vb.value)
    return dx
