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

    def __init__(self, options, featinit_options, robust=None, monitor=None):
        """``robust``: :class:`~openvins_py.update.options.RobustOptions` (the reprojection
        check and the re-test; default: their defaults); ``monitor``: an
        :class:`~openvins_py.update.innovation_monitor.InnovationMonitor` or None."""
        from .options import RobustOptions
        self.options = options
        self.robust = robust if robust is not None else RobustOptions()
        self.monitor = monitor
        self.initializer = FeatureInitializer(featinit_options)
        self.last_stats = {}
        self.totals = {"given": 0, "used": 0, "chi2_rejected": 0, "reproj_rejected": 0,
                       "retest_used": 0}

    def update(self, state, features):
        """Update ``state`` with the given ``Feature`` tracks; marks every one ``to_delete`` (the
        caller keeps the tracks it did not give, OpenVINS's ``max_msckf_in_update``).

        All features go through one kernel call (Jacobian, nullspace projection, chi2 gate,
        stacking: ``kernels.msckf_features_gate``); the stacked system is compressed by
        Householder QR, faster than the Givens kernel at every size measured (BENCHMARKS.md).
        With FEJ and ``update_jacobians: oc`` the Jacobians are taken at the current estimates
        and the first estimates' yaw/position directions are projected out of the stacked
        ``H`` (:func:`~openvins_py.update.updater_helper.project_out`).

        Robust gating (docs/faults.md): a track whose largest reprojection residual through
        its triangulated point exceeds ``max_reproj_sigma * sigma_px`` is refused; when the
        innovation monitor finds the window inconsistent it inflates the covariance and the
        features are gated again; features the chi2 gate rejected within ``retest_mult`` times
        their threshold are re-triangulated and re-tested against the updated state.
        """
        stats = {"given": len(features), "triangulated": 0, "chi2_rejected": 0, "used": 0,
                 "reproj_rejected": 0, "retest_used": 0}
        self.last_stats = stats
        try:
            self._update(state, features, stats)
        finally:
            for k in self.totals:
                self.totals[k] += stats.get(k, 0)

    def _gate(self, state, window, good, stack_all=False, reproj=True):
        """``(H, res, status, chi2, dof, thresholds)`` of the triangulated features, on the
        ``window`` of the current estimates."""
        rep = rep_code(state.options.feat_rep_msckf)
        P_win = window.marginal_covariance()
        sigma2 = self.options.sigma_pix_sq
        offsets, obs_clone, obs_cam, uv = window.observations_batch(good)
        lam, bearing, anchor_clone, anchor_cam = window.representation_batch(good, rep)
        max_obs = int(np.max(np.diff(offsets)))
        thr = chi2_thresholds(2 * max_obs)
        mult = np.inf if stack_all else float(self.options.chi2_multipler)
        H, res, status, chi2, dof, _ = uk.msckf_features_gate(
            rep, lam, bearing, anchor_clone, anchor_cam, window.R_GtoI, window.p_IinG,
            window.R_GtoI_lin, window.p_IinG_lin, window.zeros_K3, offsets, obs_clone, obs_cam,
            uv, window.R_ItoC, window.p_IinC, window.calib8, window.model_codes,
            window.calib_ext, window.calib_intr, P_win, float(sigma2), mult, thr,
            float(self.robust.max_reproj_sigma) * float(self.options.sigma_pix) if reproj else np.inf,
            np.ones(len(good), dtype=np.bool_))
        return H, res, status, chi2, dof, thr

    def _apply(self, state, window, H, res, oc):
        if res.size == 0:
            return
        if H.shape[0] > H.shape[1]:
            H, res = uk.measurement_compress_householder_inplace(H, res)
        if oc:  # after the compression (Q^T H P = (Q^T H) P), which keeps H's sparsity
            H = project_out(H, window.unobservable_directions())
        observe = None
        if self.monitor is not None and self.monitor.enabled:
            def observe(W, z):  # the drift test reuses the update's factorization
                return self.monitor.observe_update_gain(state, W, z)
        R = self.options.sigma_pix_sq * np.eye(res.size)
        StateHelper.EKFUpdate(state, window.H_order, H, res, R, observe_gain=observe)

    def _diagnose(self, state, window, good, oc, chi2, dof, status, reproj=True):
        """The monitor's diagnosis and recovery on the system of all the frame's features
        (the chi2-rejected ones too, the reprojection outliers not)."""
        H, res, st_all, _, _, _ = self._gate(state, window, good, stack_all=True, reproj=reproj)
        if res.size == 0:
            return
        if H.shape[0] > H.shape[1]:
            H, res = uk.measurement_compress_householder_inplace(H, res)
        if oc:
            H = project_out(H, window.unobservable_directions())
        cols = np.concatenate([np.arange(v.id, v.id + v.size) for v in window.H_order])
        self.monitor.diagnose_and_recover(
            state, cols, H, res, self.options.sigma_pix_sq, chi2, dof,
            int(np.count_nonzero(status == uk.FEATURE_CHI2_REJECTED)))

    def _update(self, state, features, stats):
        for f in features:  # every feature given is used up, as in OpenVINS (also the ones
            f.to_delete = True  # left with < 2 measurements or failing below)
        if not features or len(state.clones_IMU) == 0:
            return
        clone_times = frozenset(float(t) for t in state.clones_IMU)
        for feat in features:
            feat.clean_old_measurements(clone_times)
        features = [f for f in features if f.num_measurements() >= 2]
        if not features:
            return

        materialize_features(features)  # the triangulation reads the arrays
        oc = uses_oc_update(state)
        window = UpdateWindow(state, current_jacobians=oc)
        good = [f for f, ok in zip(features, window.triangulate(self.initializer, features)) if ok]
        stats["triangulated"] = len(good)
        if not good:
            return
        H, res, status, chi2, dof, thr = self._gate(state, window, good)
        counted = status != uk.FEATURE_REPROJ_REJECTED
        reproj = True
        mon = self.monitor
        if mon is not None:
            mon._state_t = float(state.timestamp)
        if mon is not None and mon.should_diagnose(chi2[counted], dof[counted]):
            # the recovery changed the covariance, not the estimates: same window
            self._diagnose(state, window, good, oc, chi2[counted], dof[counted], status, reproj)
            H, res, status, chi2, dof, thr = self._gate(state, window, good, reproj=reproj)
            counted = status != uk.FEATURE_REPROJ_REJECTED
        rejected = status == uk.FEATURE_CHI2_REJECTED
        stats["reproj_rejected"] = int(np.count_nonzero(~counted))
        stats["chi2_rejected"] = int(np.count_nonzero(rejected))
        stats["used"] = int(np.count_nonzero(status == uk.FEATURE_USED))
        if mon is not None:
            mon.observe(chi2[counted], dof[counted], stats["used"], stats["chi2_rejected"])
        self._apply(state, window, H, res, oc)

        # robust re-test of the rejected-but-close features against the updated state
        # only while the monitor recovers from an alarm (see RECOVERY_UPDATES)
        k = float(self.robust.retest_mult) if mon is not None and mon.recovering() else 0.0
        if not (k > 0 and stats["used"] and np.any(rejected)):
            return
        limit = k * float(self.options.chi2_multipler) * thr[np.maximum(dof, 0)]
        close = [f for f, r, c, lim in zip(good, rejected, chi2, limit) if r and c < lim]
        if not close:
            return
        window.refresh()  # the update changed the estimates, not the window's layout
        close = [f for f, ok in zip(close, window.triangulate(self.initializer, close)) if ok]
        if not close:
            return
        H, res, status2, _, _, _ = self._gate(state, window, close)
        n = int(np.count_nonzero(status2 == uk.FEATURE_USED))
        stats["retest_used"] = n
        stats["used"] += n
        stats["chi2_rejected"] -= n
        if n:
            self._apply(state, window, H, res, oc)
