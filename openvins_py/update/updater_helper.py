"""Gathers the sliding window of a State into arrays for the update kernels.

One ``UpdateWindow`` is built per update: it stacks every clone pose, every camera's
extrinsics and intrinsics once, and defines the common column layout of ``H_x``
(``[clone_0 .. clone_K-1 | per camera: extrinsic?, intrinsic?]``) together with the matching
``H_order`` of state variables, so per-feature work is only kernel calls.
"""
import numpy as np

from ..feat.feature import stack_measurements
from ..feat.feature_initializer import StackedClones, triangulate_features
from .representations import (
    ANCHORED_INVERSE_DEPTH_SINGLE,
    GLOBAL_3D,
    REP_SIZES,
    bearing_from_global,
    is_anchored,
    lambda_from_global,
    local_point_and_jacobian,
)


def uses_oc_update(state):
    """True for the observability-constrained visual update (``update_jacobians: oc`` with
    ``use_fej``): Jacobians at the current estimates, :func:`project_out` of the first
    estimates' unobservable directions."""
    return bool(state.options.do_fej) and state.options.update_jacobians == "oc"


def unobservable_basis(R_GtoI, p_IinG, num_cols):
    """``(num_cols, 4)``: the global yaw and the 3 global translations as directions of the
    error state of the clone columns (``6 k .. 6 k + 5`` = ``[dtheta, dp]`` of clone ``k``;
    the columns after the clones, calibration, get zeros). With the JPL error
    ``R = (I - [dtheta]x) R_hat``, a yaw ``d psi`` about the gravity axis ``e_z`` moves a clone by
    ``dtheta = R_GtoI e_z d psi`` and ``dp = e_z x p d psi``. Scaled arbitrarily per column."""
    K = R_GtoI.shape[0]
    N = np.zeros((num_cols, 4))
    blocks = N[:6 * K].reshape(K, 6, 4)
    blocks[:, 0:3, 0] = R_GtoI[:, :, 2]          # R_GtoI e_z
    blocks[:, 3, 0] = -p_IinG[:, 1]              # e_z x p
    blocks[:, 4, 0] = p_IinG[:, 0]
    blocks[:, 3:6, 1:4] = np.eye(3)
    return N


def project_out(H, N):
    """``H (I - N (N^T N)^-1 N^T)``: the smallest change of ``H`` (Frobenius) with ``H N = 0``.

    The observability-constrained update: ``H`` from the current estimates is accurate but
    sees the yaw of the first estimates (``N``), whose unobservability the FEJ propagation
    keeps; projecting it out keeps the filter from gaining information along it. The three
    translations are in ``N`` too (``H`` annihilates them at any linearization point) so that
    the yaw column is, in effect, taken about the window and not about the global origin: a
    yaw about a far origin is mostly a translation and the projection would then bend the
    position columns (and make the scale of the window look observable)."""
    HN = H @ N
    return H - HN @ np.linalg.solve(N.T @ N, N.T)


def landmark_unobservable_rows(rep, lam_fej):
    """``(rep_size, 4)`` rows of :func:`unobservable_basis` for a SLAM landmark of
    representation code ``rep`` at its first estimate ``lam_fej``: a global yaw moves a global
    point by ``e_z x p`` and a translation by ``I`` (mapped through ``d lambda / d p`` for the
    global inverse depth); an anchored landmark moves with its anchor (zero rows)."""
    if is_anchored(rep):
        return np.zeros((REP_SIZES[rep], 4))
    lam = np.asarray(lam_fej, dtype=np.float64)
    p, J = local_point_and_jacobian(rep, lam, np.zeros(3))
    D = np.zeros((3, 4))
    D[:, 0] = [-p[1], p[0], 0.0]
    D[:, 1:4] = np.eye(3)
    return np.linalg.solve(J, D)


class UpdateWindow:
    def __init__(self, state, current_jacobians=False):
        """``current_jacobians``: linearize at the current estimates even with FEJ on (the
        caller then projects out :meth:`unobservable_directions`)."""
        self.state = state
        opts = state.options
        self.current_jacobians = bool(current_jacobians)
        self.times = np.array(list(state.clones_IMU.keys()), dtype=np.float64)
        clones = list(state.clones_IMU.values())
        self.clone_vars = clones
        if opts.do_fej:
            self.R_GtoI_fej = np.array([c.Rot_fej() for c in clones])
            self.p_IinG_fej = np.array([c.pos_fej() for c in clones])
        self.zeros_K3 = np.zeros((len(clones), 3))

        self.cam_ids = sorted(state.calib_IMUtoCAM.keys())
        self.cam_index = {cid: i for i, cid in enumerate(self.cam_ids)}
        self.model_codes = np.array([state.cam_intrinsics_cameras[c].model_code for c in self.cam_ids],
                                    dtype=np.int64)
        self._stack_estimates()
        self.calib_ext = bool(opts.do_calib_camera_pose)
        self.calib_intr = bool(opts.do_calib_camera_intrinsics)

        order = list(clones)
        for c in self.cam_ids:
            if self.calib_ext:
                order.append(state.calib_IMUtoCAM[c])
            if self.calib_intr:
                order.append(state.cam_intrinsics[c])
        self.H_order = order
        self.num_cols = sum(v.size for v in order)

    def _stack_estimates(self):
        """Stacks the current estimates of the clones, extrinsics and intrinsics."""
        state = self.state
        opts = state.options
        clones = self.clone_vars
        self.R_GtoI = np.array([c.Rot() for c in clones])
        self.p_IinG = np.array([c.pos() for c in clones])
        if not opts.do_fej:
            self.R_GtoI_fej, self.p_IinG_fej = self.R_GtoI, self.p_IinG
        if opts.do_fej and not self.current_jacobians:
            self.R_GtoI_lin, self.p_IinG_lin = self.R_GtoI_fej, self.p_IinG_fej
        else:
            self.R_GtoI_lin, self.p_IinG_lin = self.R_GtoI, self.p_IinG
        exts = [state.calib_IMUtoCAM[c] for c in self.cam_ids]
        self.R_ItoC = np.array([e.Rot() for e in exts])
        self.p_IinC = np.array([e.pos() for e in exts])
        self.calib8 = np.array([state.cam_intrinsics[c].value for c in self.cam_ids])

    def refresh(self):
        """Re-reads the current estimates after an EKF update of the same state (e.g. one SLAM
        landmark initialization). The window layout (clone times, cameras, ``H_order``) and the
        first estimates stay: an update changes values, not the clones or the calibration
        variables. Same arrays as a new ``UpdateWindow(state, current_jacobians)``."""
        self._stack_estimates()
        return self

    def unobservable_directions(self):
        """:func:`unobservable_basis` of the clones' first estimates over the ``H_order``
        columns (the current estimates with FEJ off)."""
        return unobservable_basis(self.R_GtoI_fej, self.p_IinG_fej, self.num_cols)

    # ------------------------------------------------------------------ geometry
    def stacked_clones(self):
        """The clone camera poses ``(R_GtoC, p_CinG)`` of every camera as a ``StackedClones``
        (built directly, for triangulation)."""
        order = np.argsort(self.times, kind="stable")
        sc = StackedClones.__new__(StackedClones)
        sc.times, sc.offsets = {}, {}
        R_GtoI, p_IinG = self.R_GtoI[order], self.p_IinG[order]
        R_parts, p_parts = [], []
        for cid in self.cam_ids:
            i = self.cam_index[cid]
            sc.offsets[cid] = len(order) * len(R_parts)
            sc.times[cid] = self.times[order]
            # the per-clone products R_ItoC R_GtoI and R_GtoC^T p_IinC, batched (same
            # matmul inner loop per clone, so the same numbers)
            R_GtoC = self.R_ItoC[i] @ R_GtoI
            R_parts.append(R_GtoC)
            p_parts.append(p_IinG - np.matmul(R_GtoC.transpose(0, 2, 1), self.p_IinC[i]))
        sc.R_GtoC = np.ascontiguousarray(np.concatenate(R_parts).reshape(-1, 3, 3))
        sc.p_CinG = np.ascontiguousarray(np.concatenate(p_parts).reshape(-1, 3))
        return sc

    def triangulate(self, initializer, features):
        return triangulate_features(features, self.stacked_clones(), initializer.options)

    def marginal_covariance(self):
        from ..state.state_helper import StateHelper
        return StateHelper.get_marginal_covariance(self.state, self.H_order)

    def clone_index(self, t):
        k = int(np.searchsorted(self.times, t))
        if k >= len(self.times) or self.times[k] != t:
            raise KeyError(f"no clone at time {t:.9f}")
        return k

    # ------------------------------------------------------------------ observations
    def observations(self, feat):
        """Stacked ``(obs_clone, obs_cam, uv)`` of the feature's measurements in the window."""
        clone_idx, cam_idx, uvs = [], [], []
        for cid, ts in feat.timestamps.items():
            ts = np.asarray(ts, dtype=np.float64)
            if ts.size == 0:
                continue
            k = np.searchsorted(self.times, ts)
            k = np.minimum(k, len(self.times) - 1)
            ok = self.times[k] == ts
            clone_idx.append(k[ok])
            cam_idx.append(np.full(int(ok.sum()), self.cam_index[cid], dtype=np.int64))
            uvs.append(np.asarray(feat.uvs[cid], dtype=np.float64).reshape(-1, 2)[ok])
        if not clone_idx:
            return None
        return (np.ascontiguousarray(np.concatenate(clone_idx).astype(np.int64)),
                np.ascontiguousarray(np.concatenate(cam_idx)),
                np.ascontiguousarray(np.concatenate(uvs)))

    def observations_batch(self, features):
        """The features' observations in the window stacked, as :meth:`observations` per
        feature: ``(offsets (F+1,), obs_clone (N,), obs_cam (N,), uv (N,2))``, feature ``f``
        owning rows ``offsets[f]:offsets[f+1]``."""
        counts, cam_ids, ts, uv = stack_measurements(features)
        F = len(features)
        if ts.size == 0:
            z = np.zeros(0, dtype=np.int64)
            return np.zeros(F + 1, dtype=np.int64), z, z.copy(), np.zeros((0, 2))
        lut_size = max(int(cam_ids.max()), max(self.cam_ids, default=0)) + 1
        if int(cam_ids.min()) < 0:
            raise KeyError(f"no camera {int(cam_ids.min())} in the state")
        lut = np.full(lut_size, -1, dtype=np.int64)
        for cid, i in self.cam_index.items():
            lut[cid] = i
        cam_idx = lut[cam_ids]
        if (cam_idx < 0).any():
            raise KeyError(int(cam_ids[np.argmax(cam_idx < 0)]))
        k = np.searchsorted(self.times, ts)
        np.minimum(k, len(self.times) - 1, out=k)
        ok = self.times[k] == ts
        owner = np.repeat(np.arange(F, dtype=np.int64), counts)
        offsets = np.zeros(F + 1, dtype=np.int64)
        np.cumsum(np.bincount(owner[ok], minlength=F), out=offsets[1:])
        return (offsets, np.ascontiguousarray(k[ok], dtype=np.int64),
                np.ascontiguousarray(cam_idx[ok]), np.ascontiguousarray(uv[ok]))

    def representation_batch(self, features, rep):
        """``(lam (F, rep_size), bearing (F,3), anchor_clone (F,), anchor_cam (F,))`` of
        triangulated features (anchor of each feature's triangulation)."""
        F = len(features)
        anchor_clone = np.zeros(F, dtype=np.int64)
        anchor_cam = np.zeros(F, dtype=np.int64)
        if rep == GLOBAL_3D:
            lam = np.array([f.p_FinG for f in features], dtype=np.float64).reshape(F, 3)
            return lam, np.zeros((F, 3)), anchor_clone, anchor_cam
        lams, bearings = [], []
        anchored = is_anchored(rep)
        for i, feat in enumerate(features):
            if anchored:
                anchor_clone[i] = self.clone_index(feat.anchor_clone_timestamp)
                anchor_cam[i] = self.cam_index[feat.anchor_cam_id]
            lam, bearing = self.representation_params(rep, feat.p_FinG, anchor_clone[i],
                                                      anchor_cam[i])
            lams.append(np.asarray(lam, dtype=np.float64).reshape(-1))
            bearings.append(bearing)
        return (np.ascontiguousarray(np.stack(lams)), np.ascontiguousarray(np.stack(bearings)),
                anchor_clone, anchor_cam)

    def representation_params(self, rep, p_FinG, anchor_clone, anchor_cam):
        """``(lambda, bearing)`` of a global point in representation ``rep``."""
        bearing = np.zeros(3)
        if rep == GLOBAL_3D:
            return np.array(p_FinG, dtype=np.float64), bearing
        args = (self.R_GtoI[anchor_clone], self.p_IinG[anchor_clone],
                self.R_ItoC[anchor_cam], self.p_IinC[anchor_cam])
        if rep == ANCHORED_INVERSE_DEPTH_SINGLE:
            bearing = bearing_from_global(np.asarray(p_FinG, dtype=np.float64), *args)
        lam = lambda_from_global(rep, np.asarray(p_FinG, dtype=np.float64), *args, bearing)
        return lam, bearing
