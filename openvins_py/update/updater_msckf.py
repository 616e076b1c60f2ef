"""MSCKF update: triangulate lost/old tracks, project out the feature, gate, compress, update."""
import numpy as np

from ..feat.feature import materialize_features
from ..feat.feature_initializer import FeatureInitializer
from ..state.state_helper import StateHelper
from . import kernels as uk
from .chi2 import chi2_thresholds
from .representations import rep_code
from .updater_helper import UpdateWindow, project_out, uses_oc_update


class UpdaterMSCKF:
    """Uses features that left the window (or span all of it) and are then discarded."""

    def __init__(self, options, featinit_options):
        self.options = options
        self.initializer = FeatureInitializer(featinit_options)
        self.last_stats = {}

    def update(self, state, features):
        """Update ``state`` with the given ``Feature`` tracks; marks every one ``to_delete``.

        All features go through one kernel call (Jacobian, nullspace projection, chi2 gate,
        stacking: ``kernels.msckf_features_stack``); the stacked system is compressed by
        Householder QR, faster than the Givens kernel at every size measured (BENCHMARKS.md).
        With FEJ and ``update_jacobians: oc`` the Jacobians are taken at the current estimates
        and the first estimates' yaw/position directions are projected out of the stacked
        ``H`` (:func:`~openvins_py.update.updater_helper.project_out`).
        """
        stats = {"given": len(features), "triangulated": 0, "chi2_rejected": 0, "used": 0}
        self.last_stats = stats
        if not features or len(state.clones_IMU) == 0:
            return
        clone_times = frozenset(float(t) for t in state.clones_IMU)
        for feat in features:
            feat.clean_old_measurements(clone_times)
        features = [f for f in features if f.num_measurements() >= 2]
        for f in features:
            f.to_delete = True
        if not features:
            return

        materialize_features(features)  # the triangulation reads the arrays
        oc = uses_oc_update(state)
        window = UpdateWindow(state, current_jacobians=oc)
        good = [f for f, ok in zip(features, window.triangulate(self.initializer, features)) if ok]
        stats["triangulated"] = len(good)
        if not good:
            return

        rep = rep_code(state.options.feat_rep_msckf)
        P_win = window.marginal_covariance()
        sigma2 = self.options.sigma_pix_sq
        offsets, obs_clone, obs_cam, uv = window.observations_batch(good)
        lam, bearing, anchor_clone, anchor_cam = window.representation_batch(good, rep)
        max_obs = int(np.max(np.diff(offsets)))
        H, res, status = uk.msckf_features_stack(
            rep, lam, bearing, anchor_clone, anchor_cam, window.R_GtoI, window.p_IinG,
            window.R_GtoI_lin, window.p_IinG_lin, window.zeros_K3, offsets, obs_clone, obs_cam,
            uv, window.R_ItoC, window.p_IinC, window.calib8, window.model_codes,
            window.calib_ext, window.calib_intr, P_win, float(sigma2),
            float(self.options.chi2_multipler), chi2_thresholds(2 * max_obs))
        stats["chi2_rejected"] = int(np.count_nonzero(status == uk.FEATURE_CHI2_REJECTED))
        stats["used"] = int(np.count_nonzero(status == uk.FEATURE_USED))
        if res.size == 0:
            return
        if H.shape[0] > H.shape[1]:
            H, res = uk.measurement_compress_householder_inplace(H, res)
        if oc:  # after the compression (Q^T H P = (Q^T H) P), which keeps H's sparsity
            H = project_out(H, window.unobservable_directions())
        R = sigma2 * np.eye(res.size)
        StateHelper.EKFUpdate(state, window.H_order, H, res, R)
