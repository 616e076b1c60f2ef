"""SLAM updater: delayed initialization of landmarks, their EKF updates and anchor changes.

Seed pages "Delayed Feature Initialization", "Point Feature Representations" and "MSCKF
Nullspace Projection". A SLAM landmark is a :class:`~openvins_py.types.Landmark` in the state
(value = the representation parameters ``lambda``; anchored representations live in the
anchor camera ``anchor_cam_id`` at the clone ``anchor_clone_timestamp``).

- :meth:`UpdaterSLAM.delayed_init`: triangulate tracks, linearize ``r = H_x x~ + H_f f~ + n``
  in the SLAM representation and hand it to :meth:`StateHelper.initialize` (Givens split,
  chi2 on the rows free of the feature, invertible initialization, update with the rest):
  with ``slam_delayed_init: batch`` all new landmarks of the frame together
  (:meth:`StateHelper.initialize_batch`: linearized and gated at the estimate before the
  batch, one covariance growth, one update), with ``sequential`` (default, OpenVINS) one after the
  other, each relinearized after the previous one's update (docs/estimator.md).
- :meth:`UpdaterSLAM.update`: landmarks already in the state are ordinary state variables:
  their ``H_f`` columns join ``H_x`` and the update is a plain EKF update (per-feature chi2).
  All landmarks go through one kernel call (``kernels.slam_landmarks_stack``: Jacobians,
  bearing projection, chi2 on one gathered covariance, stacking).
- ANCHORED_INVERSE_DEPTH_SINGLE keeps only ``rho`` in the state; the bearing ``b`` is fixed at
  initialization and treated as unknown (marginalized): its two Jacobian columns are projected
  out (left nullspace) both at initialization and in every update, so a measurement set needs
  at least two uv observations. Projecting the bearing out before the Givens split is the same
  linear-Gaussian result as initializing the full 3D point and marginalizing the bearing.
- Linearization (:meth:`UpdaterSLAM._linearize`): residuals at the estimate, Jacobians at
  first estimates: clones at their FEJ poses; a global landmark at its first estimate; an
  anchored landmark (invariant to a global motion) at the global point of its estimate, seen
  from the anchor's FEJ pose (OpenVINS). With the landmark's current value instead, a global
  landmark gains spurious yaw information (orientation NEES ~18 instead of ~1.5 on a 40 s
  simulation).
- :meth:`UpdaterSLAM.change_anchors`: before the oldest clone leaves the window, landmarks
  anchored in it move to the newest clone (same camera) with a covariance-correct change
  ``lambda_new = g(lambda_old, anchor_old, anchor_new, extrinsics)``; with FEJ its Jacobians
  are taken at the anchors' first estimates (issue 14: at the current anchors the change moved
  landmarks along the unobservable yaw, and SLAM on a real IMU became overconfident).
"""
import numpy as np

from ..feat.feature import clean_old_measurements_many
from ..feat.feature_initializer import FeatureInitializer
from ..state.state_helper import StateHelper
from ..types import Landmark
from . import kernels as uk
from .chi2 import chi2_table
from .jacobians import feature_jacobian_kernel
from .representations import (
    ANCHORED_INVERSE_DEPTH_SINGLE,
    ANCHORED_MSCKF_INVERSE_DEPTH,
    GLOBAL_3D,
    REP_NAMES,
    global_from_lambda,
    is_anchored,
    lambda_from_global,
    rep_code,
    representation_jacobians,
)
from .updater_helper import (UpdateWindow, landmark_unobservable_rows, project_out,
                             uses_oc_update)

# Smallest anchor-camera depth [m] accepted when re-anchoring a depth-parametrized landmark.
MIN_ANCHOR_DEPTH = 0.05


def _unobservable(window, landmarks):
    """:func:`~.updater_helper.unobservable_basis` over ``[window columns | landmarks]`` at the
    first estimates."""
    rows = [window.unobservable_directions()]
    rows += [landmark_unobservable_rows(int(lm.rep), lm.fej)
             for lm in landmarks]
    return np.vstack(rows)


def _single_to_msckf_lambda(bearing, rho):
    """MSCKF inverse depth ``[alpha, beta, rho_z]`` of the point ``bearing / rho``."""
    p = np.asarray(bearing, dtype=np.float64) / rho
    return np.array([p[0] / p[2], p[1] / p[2], 1.0 / p[2]])


def _project_bearing(r, H_x, H_f_msckf, bearing):
    """Single-depth system from an MSCKF-inverse-depth linearization at the same point.

    ``rho = 1/|p|`` along the fixed unit ``bearing`` and ``rho_z = 1/p_z = rho / b_z``, so the
    depth column is ``H_f[:, 2] / b_z``; the bearing columns ``H_f[:, :2]`` are projected out.
    Returns ``(r, H_x, H_rho)`` with ``2M - 2`` rows.
    """
    H_xf = np.empty((H_x.shape[0], H_x.shape[1] + 1))
    H_xf[:, :-1] = H_x
    H_xf[:, -1] = H_f_msckf[:, 2] / bearing[2]
    H_b = np.ascontiguousarray(H_f_msckf[:, :2])
    r = np.array(r, dtype=np.float64)
    H_xf, r = uk.nullspace_project_inplace(H_b, H_xf, r)
    return np.ascontiguousarray(r), np.ascontiguousarray(H_xf[:, :-1]), \
        np.ascontiguousarray(H_xf[:, -1:])


def anchor_change_jacobian(rep, lam_old, bearing_old, R_GtoI_old, p_IinG_old, R_ItoC_old,
                           p_IinC_old, R_GtoI_new, p_IinG_new, R_ItoC_new, p_IinC_new):
    """New parameters of a landmark re-anchored from one camera pose to another, and Jacobians.

    ``lambda_new = g(lambda_old, anchor_old, anchor_new, ext_old, ext_new)`` keeps ``p_FinG``
    fixed. With ``p_FinG = f(lambda, anchor, ext)`` (representations.py) the implicit-function
    Jacobians are ``dg = F_new^-1 (F_old dlambda_old + A_old dx_old + E_old de_old
    - A_new dx_new - E_new de_new)`` (for the single depth ``F_new^-1`` is the least-squares
    inverse of its 3x1 column). Clone and extrinsic errors are ``[dtheta, dp]`` (left errors).

    Returns ``(lam_new, bearing_new, J_lam (n,n), J_anchor_old (n,6), J_anchor_new (n,6),
    J_ext_old (n,6), J_ext_new (n,6))`` with ``n`` the representation size; ``bearing_new`` is
    the unit bearing of the point in the new anchor camera (used by the single depth only).
    """
    rep = rep_code(rep)
    if not is_anchored(rep):
        raise ValueError(f"anchor_change_jacobian: {REP_NAMES[rep]} is not anchored")
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)
    lam_old = f64(np.atleast_1d(lam_old))
    bearing_old = f64(np.zeros(3) if bearing_old is None else bearing_old)
    R_GtoI_old, p_IinG_old, R_ItoC_old, p_IinC_old = map(f64, (R_GtoI_old, p_IinG_old,
                                                               R_ItoC_old, p_IinC_old))
    R_GtoI_new, p_IinG_new, R_ItoC_new, p_IinC_new = map(f64, (R_GtoI_new, p_IinG_new,
                                                               R_ItoC_new, p_IinC_new))
    return uk.anchor_change_kernel(rep, lam_old, bearing_old, R_GtoI_old, p_IinG_old, R_ItoC_old,
                                   p_IinC_old, R_GtoI_new, p_IinG_new, R_ItoC_new, p_IinC_new)


def anchored_linearization_lambda(rep, lam, bearing, R_GtoIa, p_IainG, R_GtoIa_lin,
                                  p_IainG_lin, R_ItoC, p_IinC):
    """Linearization parameters of an anchored landmark with FEJ (OpenVINS): the estimate's
    global point ``p_FinG = f(lam, anchor)`` expressed in the first-estimate anchor,
    ``lambda_from_global(p_FinG, anchor_lin)``. Its value in the anchor frame does not matter
    for the unobservable directions (an anchored landmark is invariant to a global motion);
    this way the Jacobians are taken where the estimate puts the point. ``rep`` is one of the
    3-parameter anchored representations (the single depth is linearized as
    ANCHORED_MSCKF_INVERSE_DEPTH)."""
    p_FinG = global_from_lambda(rep, lam, R_GtoIa, p_IainG, R_ItoC, p_IinC, bearing)
    return lambda_from_global(rep, p_FinG, R_GtoIa_lin, p_IainG_lin, R_ItoC, p_IinC, bearing)


class UpdaterSLAM:
    """Delayed initialization, EKF update and anchor changes of SLAM landmarks.

    ``UpdaterSLAM(options_slam, featinit_options, options_aruco=None, use_aruco=False)``:
    ``options_slam`` / ``options_aruco`` are :class:`~openvins_py.update.options.UpdaterOptions`
    (``up_slam_*`` / ``up_aruco_*``). Feature ids below ``4 * max_aruco_features`` are ArUco
    tags only when ``use_aruco`` (natural features may use any id otherwise).
    """

    def __init__(self, options_slam, featinit_options, options_aruco=None, use_aruco=False):
        self.options = options_slam
        self.options_aruco = options_aruco if options_aruco is not None else options_slam
        self.use_aruco = bool(use_aruco)
        self.initializer = FeatureInitializer(featinit_options)
        self.last_stats = {}
        self._window_cache = None

    # ------------------------------------------------------------------ helpers
    def _is_aruco(self, state, featid):
        return StateHelper.is_aruco_feature(state, featid, self.use_aruco)

    def _opts(self, state, featid):
        return self.options_aruco if self._is_aruco(state, featid) else self.options

    def _window(self, state, oc):
        """The :class:`UpdateWindow` of ``state``: the previous call's, refreshed to the
        current estimates, while the clones and the calibration variables are the same ones
        (the SLAM updates and the delayed initialization of one frame share it), else new."""
        key = (id(state), tuple(id(c) for c in state.clones_IMU.values()),
               tuple(id(v) for v in state.calib_IMUtoCAM.values()),
               tuple(id(v) for v in state.cam_intrinsics.values()), bool(oc))
        cached = self._window_cache
        if cached is not None and cached[0] == key and cached[1].state is state:
            return cached[1].refresh()
        window = UpdateWindow(state, current_jacobians=oc)
        self._window_cache = (key, window)
        return window

    @staticmethod
    def _clean(state, features):
        clone_times = np.array(list(state.clones_IMU.keys()), dtype=np.float64)
        clean_old_measurements_many(features, clone_times)

    # ------------------------------------------------------------------ delayed init
    def _init_system(self, window, feat, rep):
        """``(landmark, r, H_x, H_f)`` of a triangulated feature in representation ``rep``."""
        obs = window.observations(feat)
        if obs is None or obs[0].size < 2:
            return None
        obs_clone, obs_cam, uv = obs
        lm = Landmark(REP_NAMES[rep], feat.featid)
        lm.unique_camera_id = int(feat.anchor_cam_id)
        anchor_clone = anchor_cam = 0
        bearing = np.zeros(3)
        if is_anchored(rep):
            anchor_clone = window.clone_index(feat.anchor_clone_timestamp)
            anchor_cam = window.cam_index[feat.anchor_cam_id]
            lm.anchor_cam_id = int(feat.anchor_cam_id)
            lm.anchor_clone_timestamp = float(feat.anchor_clone_timestamp)
        args = (window.R_GtoI[anchor_clone], window.p_IinG[anchor_clone],
                window.R_ItoC[anchor_cam], window.p_IinC[anchor_cam])
        if is_anchored(rep):
            # The relative position is what the triangulation estimated best (the window
            # may have moved since, with earlier initializations).
            p_FinA = np.asarray(feat.p_FinA, dtype=np.float64)
            p_FinG = args[0].T @ (args[2].T @ (p_FinA - args[3])) + args[1]
        else:
            p_FinG = np.asarray(feat.p_FinG, dtype=np.float64)
        krep = rep
        if rep == ANCHORED_INVERSE_DEPTH_SINGLE:
            p_FinCa = args[2] @ (args[0] @ (p_FinG - args[1])) + args[3]
            bearing = p_FinCa / np.linalg.norm(p_FinCa)
            krep = ANCHORED_MSCKF_INVERSE_DEPTH
        lam = lambda_from_global(krep, p_FinG, *args, bearing)
        out = self._linearize(window, krep, lam, lam, anchor_clone, anchor_cam, obs_clone,
                              obs_cam, uv)
        if out is None:
            return None
        r, H_f, H_x = out
        if rep == ANCHORED_INVERSE_DEPTH_SINGLE:
            r, H_x, H_f = _project_bearing(r, H_x, H_f, bearing)
            lm.set_from_xyz(p_FinCa, reset_bearing=True)
            lm.set_from_xyz(p_FinCa, isfej=True)
        else:
            lm.set_value(lam)
            lm.set_fej(lam)
        return lm, r, H_x, H_f

    def delayed_init(self, state, features):
        """Initialize new SLAM landmarks from ``features`` (tracks spanning the window).

        Every given feature is marked ``to_delete`` (its measurements are used or bad).
        Returns the list of landmarks added to ``state.features_SLAM``.
        """
        stats = {"given": len(features), "triangulated": 0, "initialized": 0, "rejected": 0}
        self.last_stats = stats
        if not features or not state.clones_IMU:
            return []
        self._clean(state, features)
        for f in features:
            f.to_delete = True
        feats = [f for f in features if f.num_measurements() >= 2
                 and f.featid not in state.features_SLAM]
        if not feats:
            return []
        oc = uses_oc_update(state)
        window = self._window(state, oc)
        ok = window.triangulate(self.initializer, feats)
        rep_slam = rep_code(state.options.feat_rep_slam)
        rep_aruco = rep_code(state.options.feat_rep_aruco)
        batch = state.options.slam_delayed_init == "batch"
        added, pending = [], []
        for feat, good in zip(feats, ok):
            if not good:
                continue
            stats["triangulated"] += 1
            rep = rep_aruco if self._is_aruco(state, feat.featid) else rep_slam
            system = self._init_system(window, feat, rep)
            if system is None:
                stats["rejected"] += 1
                continue
            lm, r, H_x, H_f = system
            if oc:
                H = project_out(np.hstack([H_x, H_f]), _unobservable(window, [lm]))
                H_x, H_f = H[:, :H_x.shape[1]], H[:, H_x.shape[1]:]
            opts = self._opts(state, feat.featid)
            R = opts.sigma_pix_sq * np.eye(r.size)
            if batch:
                pending.append((lm, H_x, H_f, R, r, opts.chi2_multipler))
            elif StateHelper.initialize(state, lm, window.H_order, H_x, H_f, R, r,
                                        opts.chi2_multipler):
                state.features_SLAM[feat.featid] = lm
                added.append(lm)
                # The state moved: relinearize the next features at the new estimate.
                window.refresh()
            else:
                stats["rejected"] += 1
        if pending:
            # slam_delayed_init batch: all linearized at this estimate, chi2-tested against
            # this covariance, added in one growth and one update (StateHelper.initialize_batch)
            for item, good in zip(pending, StateHelper.initialize_batch(state, pending,
                                                                        window.H_order)):
                if good:
                    state.features_SLAM[item[0].featid] = item[0]
                    added.append(item[0])
                else:
                    stats["rejected"] += 1
        stats["initialized"] = len(added)
        return added

    # ------------------------------------------------------------------ update
    @staticmethod
    def _linearize(window, rep, lam, lam_fej, anchor_clone, anchor_cam, obs_clone, obs_cam, uv):
        """``(r, H_f, H_x)`` of a landmark: residual at the estimate, Jacobians at the
        window's linearization points: the first estimates (FEJ), so that global yaw and
        translation stay unobservable, or the current ones (FEJ off, or ``oc``: the caller
        then projects those directions out).

        Clones use their first-estimate poses (as in the MSCKF). A global landmark enters
        the unobservable directions itself, so its Jacobians use its first estimate
        ``lam_fej``. An anchored landmark is invariant to a global motion of all poses: the
        global point of its estimate is used, seen from the anchor's first-estimate pose
        (:func:`anchored_linearization_lambda`).
        """
        bearing = np.zeros(3)
        common = (window.zeros_K3, window.zeros_K3, obs_clone, obs_cam, uv, window.R_ItoC,
                  window.p_IinC, window.calib8, window.model_codes, window.calib_ext,
                  window.calib_intr, False)
        r, H_f, H_x, ok = feature_jacobian_kernel(
            rep, lam, bearing, anchor_clone, anchor_cam, window.R_GtoI, window.p_IinG,
            window.R_GtoI_lin, window.p_IinG_lin, *common)
        if not ok:
            return None
        if window.R_GtoI_lin is window.R_GtoI:
            return r, H_f, H_x
        if is_anchored(rep):
            lam_lin = anchored_linearization_lambda(
                rep, lam, bearing, window.R_GtoI[anchor_clone], window.p_IinG[anchor_clone],
                window.R_GtoI_lin[anchor_clone], window.p_IinG_lin[anchor_clone],
                window.R_ItoC[anchor_cam], window.p_IinC[anchor_cam])
        else:
            lam_lin = lam_fej
        _, H_f, H_x, ok = feature_jacobian_kernel(
            rep, lam_lin, bearing, anchor_clone, anchor_cam, window.R_GtoI_lin,
            window.p_IinG_lin, window.R_GtoI_lin, window.p_IinG_lin, *common)
        if not ok:
            return None
        return r, H_f, H_x

    def update(self, state, features):
        """One EKF update with the new measurements of tracked SLAM landmarks.

        ``features`` are the feature-database entries of landmarks in ``state.features_SLAM``.
        A landmark failing the chi2 gate gets ``update_fail_count += 1``. Used or rejected
        features are marked ``to_delete`` (their measurements are spent); a single-depth
        landmark with one observation keeps it for the next frame.
        """
        stats = {"given": len(features), "used": 0, "chi2_rejected": 0, "skipped": 0}
        self.last_stats = stats
        if not features or not state.clones_IMU:
            return
        self._clean(state, features)
        cand = []
        for f in features:
            lm = state.features_SLAM.get(f.featid)
            if lm is None:
                continue
            n = f.num_measurements()
            need = 2 if lm.rep == ANCHORED_INVERSE_DEPTH_SINGLE else 1
            if n < 1:
                f.to_delete = True
            elif n < need:
                stats["skipped"] += 1
            else:
                cand.append((f, lm))
        if not cand:
            return
        for f, _ in cand:
            f.to_delete = True
        oc = uses_oc_update(state)
        window = self._window(state, oc)
        H, res, R_diag, status = self._stack_landmarks(state, window, cand)
        for (f, lm), st in zip(cand, status.tolist()):
            if st == uk.FEATURE_USED:
                continue
            if st == uk.FEATURE_SKIPPED or not self._is_aruco(state, f.featid):
                lm.update_fail_count += 1
            stats["chi2_rejected"] += 1
        used = [lm for (_, lm), st in zip(cand, status.tolist()) if st == uk.FEATURE_USED]
        if not used:
            return
        order = list(window.H_order) + used
        stats["used"] = len(used)
        if H.shape[0] > H.shape[1] and np.all(R_diag == R_diag[0]):
            H, res = uk.measurement_compress_householder_inplace(H, res)
            R_diag = R_diag[:res.size]
        if oc:  # after the compression, as the MSCKF update
            H = project_out(H, _unobservable(window, used))
        StateHelper.EKFUpdate(state, order, H, res, np.diag(R_diag))

    def landmark_observations(self, window, features):
        """Observations of ``features`` in ``window`` (:meth:`UpdateWindow.observations_batch`)."""
        return window.observations_batch(features)

    def _stack_landmarks(self, state, window, cand):
        """``(H, res, R_diag, status)`` of :func:`kernels.slam_landmarks_stack` for the
        ``(feature, landmark)`` pairs ``cand``; one covariance gather for all chi2 gates."""
        L = len(cand)
        feats = [f for f, _ in cand]
        lms = [lm for _, lm in cand]
        offsets, obs_clone, obs_cam, uv = self.landmark_observations(window, feats)
        reps = np.fromiter([int(lm.rep) for lm in lms], dtype=np.int64, count=L)
        sizes = np.fromiter([lm._size for lm in lms], dtype=np.int64, count=L)
        lam_all = np.zeros((L, 3))
        lam_lin = np.zeros((L, 3))
        bearing_all = np.zeros((L, 3))
        anchor_t = np.zeros(L)
        anchor_cam = np.zeros(L, dtype=np.int64)
        anchored = np.zeros(L, dtype=bool)
        for i, lm in enumerate(lms):
            rep = int(reps[i])
            if rep == ANCHORED_INVERSE_DEPTH_SINGLE:
                bearing = np.asarray(lm.bearing_single, dtype=np.float64)
                bearing_all[i] = bearing
                lam_all[i] = _single_to_msckf_lambda(bearing, lm.value[0])
                lam_lin[i] = lam_all[i]
            else:
                lam_all[i, :sizes[i]] = lm.value
                lam_lin[i, :sizes[i]] = lm.value if is_anchored(rep) else lm.fej
            if is_anchored(rep):
                anchored[i] = True
                anchor_t[i] = lm.anchor_clone_timestamp
                anchor_cam[i] = window.cam_index[lm.anchor_cam_id]
        if self.use_aruco:
            opts = [self._opts(state, f.featid) for f in feats]
            sigma = np.array([o.sigma_pix_sq for o in opts])
            mult = np.array([o.chi2_multipler for o in opts])
        else:   # no ArUco: every landmark is a natural feature
            sigma = np.full(L, self.options.sigma_pix_sq)
            mult = np.full(L, float(self.options.chi2_multipler))
        lm_cols = window.num_cols + np.cumsum(sizes) - sizes
        anchor_clone = np.zeros(L, dtype=np.int64)
        if anchored.any():
            t = anchor_t[anchored]
            k = np.minimum(np.searchsorted(window.times, t), len(window.times) - 1)
            if np.any(window.times[k] != t):
                bad = t[np.argmax(window.times[k] != t)]
                raise KeyError(f"no clone at time {bad:.9f}")
            anchor_clone[anchored] = k
        P_big = StateHelper.get_marginal_covariance(state, list(window.H_order) + lms)
        # with FEJ the kernel takes an anchored landmark's linearization value itself
        # (anchored_linearization_lambda)
        relinearize = window.R_GtoI_lin is not window.R_GtoI
        return uk.slam_landmarks_stack(
            reps, lam_all, lam_lin, bearing_all, anchor_clone, anchor_cam,
            window.R_GtoI, window.p_IinG, window.R_GtoI_lin, window.p_IinG_lin, relinearize,
            window.zeros_K3, offsets, obs_clone, obs_cam, uv, window.R_ItoC, window.p_IinC,
            window.calib8, window.model_codes, window.calib_ext, window.calib_intr, P_big,
            lm_cols, sigma, mult, chi2_table())

    # ------------------------------------------------------------------ anchors
    def change_anchors(self, state):
        """Re-anchor landmarks whose anchor is the clone about to be marginalized.

        Call right before :meth:`StateHelper.marginalize_old_clone`. The new anchor is the
        newest clone (``state.timestamp``) seen through the same camera. A depth-parametrized
        landmark that would be behind the new anchor camera is marginalized instead (an ArUco
        corner becomes a global point). All changes go through one covariance propagation
        (each touches only its landmark's rows, so this equals the changes one by one).
        """
        if len(state.clones_IMU) <= state.options.max_clone_size:
            return
        t_marg = state.margtimestep()
        drop, changes = [], []
        for fid, lm in state.features_SLAM.items():
            if not is_anchored(int(lm.rep)):
                continue
            if lm.anchor_clone_timestamp < t_marg:
                raise RuntimeError(f"SLAM landmark {fid}: anchor clone {lm.anchor_clone_timestamp} "
                                   f"is older than the oldest clone {t_marg}")
            if lm.anchor_clone_timestamp == t_marg:
                change = self._anchor_change_terms(state, lm, state.timestamp, lm.anchor_cam_id)
                if change is not None:
                    changes.append(change)
                # an ArUco corner (kept out of view) becomes a global point instead
                elif not (self._is_aruco(state, fid) and self.convert_to_global(state, lm)):
                    drop.append(fid)
        self._apply_anchor_changes(state, changes)
        StateHelper.marginalize_many(state, [state.features_SLAM.pop(fid) for fid in drop])

    def perform_anchor_change(self, state, lm, new_anchor_timestamp, new_cam_id):
        """Move ``lm`` to the anchor (clone at ``new_anchor_timestamp``, camera ``new_cam_id``).

        The landmark's covariance rows/cols become ``Phi P Phi^T`` (``Phi`` from
        :func:`anchor_change_jacobian`, columns [landmark, old anchor, new anchor,
        extrinsics if calibrated]). Returns False (nothing changed) when a depth
        representation would put the point behind the new anchor camera.
        """
        change = self._anchor_change_terms(state, lm, new_anchor_timestamp, new_cam_id)
        if change is None:
            return False
        self._apply_anchor_changes(state, [change])
        return True

    @staticmethod
    def _anchor_change_terms(state, lm, new_anchor_timestamp, new_cam_id):
        """``(lm, [(variable, d lambda_new / d variable)], finish)`` of the change of ``lm`` to
        the new anchor, ``finish()`` setting its new value, first estimate and anchor; None
        when a depth representation would put the point behind the new anchor camera."""
        rep = int(lm.rep)
        old_clone = state.clones_IMU[lm.anchor_clone_timestamp]
        new_clone = state.clones_IMU[new_anchor_timestamp]
        old_ext = state.calib_IMUtoCAM[lm.anchor_cam_id]
        new_ext = state.calib_IMUtoCAM[new_cam_id]
        bearing = None if lm.bearing_single is None else np.array(lm.bearing_single)

        b_arg = np.zeros(3) if bearing is None else bearing
        ext = (old_ext.Rot(), old_ext.pos(), new_ext.Rot(), new_ext.pos())
        # With FEJ the Jacobians are taken at the first-estimate anchor poses (OpenVINS): the
        # estimate's global point seen from the FEJ old and new anchors. Every visual Jacobian
        # keeps the first estimates' global yaw unobservable; with the current anchors here,
        # the re-anchored landmark would move along it (Phi N != 0) and the next updates
        # would take yaw information the images do not carry.
        lam_new, bearing_new, J_lam, J_ao, J_an, J_eo, J_en, lam_fej, bearing_fej = \
            uk.anchor_change_terms_kernel(
                rep, lm.value, lm.fej, b_arg, old_clone.Rot(), old_clone.pos(), new_clone.Rot(),
                new_clone.pos(), old_clone.Rot_fej(), old_clone.pos_fej(), new_clone.Rot_fej(),
                new_clone.pos_fej(), ext[0], ext[1], ext[2], ext[3], bool(state.options.do_fej))
        p_new = None
        if rep in (ANCHORED_MSCKF_INVERSE_DEPTH, ANCHORED_INVERSE_DEPTH_SINGLE):
            p_new = global_from_lambda(rep, np.atleast_1d(lam_new), np.eye(3), np.zeros(3),
                                       np.eye(3), np.zeros(3), bearing_new)
            if not (p_new[2] > MIN_ANCHOR_DEPTH and np.all(np.isfinite(lam_new))):
                return None
        terms = [(lm, J_lam), (old_clone, J_ao), (new_clone, J_an)]
        if state.options.do_calib_camera_pose:
            terms += [(old_ext, J_eo), (new_ext, J_en)]

        def finish():
            lm.anchor_clone_timestamp = float(new_anchor_timestamp)
            lm.anchor_cam_id = int(new_cam_id)
            if rep == ANCHORED_INVERSE_DEPTH_SINGLE:
                lm.set_from_xyz(p_new, reset_bearing=True)
                lm.set_from_xyz(bearing_fej / lam_fej[0], isfej=True)
            else:
                lm.set_value(lam_new)
                lm.set_fej(lam_fej)
        return lm, terms, finish

    @staticmethod
    def _apply_anchor_changes(state, changes):
        """One :meth:`StateHelper.EKFPropagation` of the landmarks of ``changes`` (from
        :meth:`_anchor_change_terms`): new landmark rows ``Phi P Phi^T``, the Jacobians of a
        variable met twice (the same extrinsics for both anchors) summed; then the values."""
        if not changes:
            return
        order_new = [lm for lm, _, _ in changes]
        order_old = list(order_new)
        offsets = []
        off = 0
        for v in order_old:
            offsets.append(off)
            off += v.size
        col = {id(v): o for v, o in zip(order_old, offsets)}
        for _, terms, _ in changes:
            for var, _ in terms:
                if id(var) not in col:
                    col[id(var)] = off
                    order_old.append(var)
                    off += var.size
        Phi = np.zeros((sum(lm.size for lm in order_new), off))
        row = 0
        for lm, terms, _ in changes:
            for var, J in terms:
                c = col[id(var)]
                Phi[row:row + lm.size, c:c + var.size] += J
            row += lm.size
        Q = np.zeros((row, row))
        StateHelper.EKFPropagation(state, order_new, order_old, Phi, Q)
        for _, _, finish in changes:
            finish()

    @staticmethod
    def convert_to_global(state, lm):
        """Change an anchored 3-parameter landmark into GLOBAL_3D ``p_FinG`` in place: the
        covariance rows/cols become ``Phi P Phi^T`` with ``Phi = [dp/dlambda, dp/danchor,
        dp/dextrinsics]`` (:func:`representation_jacobians`); the first estimate is the point
        of the first estimates. Used when re-anchoring would put a kept ArUco corner behind
        the new anchor camera. False (nothing changed) for the single depth (size 1)."""
        rep = rep_code(lm.feat_representation)
        if not is_anchored(rep) or lm.size != 3:
            return False
        clone = state.clones_IMU[lm.anchor_clone_timestamp]
        ext = state.calib_IMUtoCAM[lm.anchor_cam_id]
        f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)
        p_G, F, A, E = representation_jacobians(rep, f64(lm.value), f64(clone.Rot()), f64(clone.pos()),
                                                f64(ext.Rot()), f64(ext.pos()), np.zeros(3))
        p_fej = global_from_lambda(rep, f64(lm.fej), f64(clone.Rot_fej()), f64(clone.pos_fej()),
                                   f64(ext.Rot()), f64(ext.pos()), np.zeros(3))
        if not (np.all(np.isfinite(p_G)) and np.all(np.isfinite(p_fej))):
            return False
        order, blocks = [lm, clone], [F, A]
        if state.options.do_calib_camera_pose:
            order.append(ext)
            blocks.append(E)
        StateHelper.EKFPropagation(state, [lm], order, np.hstack(blocks), np.zeros((3, 3)))
        lm.feat_representation = REP_NAMES[GLOBAL_3D]
        lm.anchor_clone_timestamp = -1.0
        lm.set_value(p_G)
        lm.set_fej(p_fej)
        return True

    # ------------------------------------------------------------------ marginalization
    def marginalize_lost(self, state):
        """Marginalize the landmarks flagged ``should_marg`` (ArUco tags are kept)."""
        StateHelper.marginalize_slam(state, use_aruco=self.use_aruco)
