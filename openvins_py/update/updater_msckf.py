"""MSCKF update: triangulate lost/old tracks, project out the feature, gate, compress, update."""
import numpy as np

from ..feat.feature_initializer import FeatureInitializer
from ..state.state_helper import StateHelper
from . import kernels as uk
from .chi2 import chi2_threshold
from .representations import rep_code
from .updater_helper import UpdateWindow


class UpdaterMSCKF:
    """Uses features that left the window (or span all of it) and are then discarded."""

    def __init__(self, options, featinit_options):
        self.options = options
        self.initializer = FeatureInitializer(featinit_options)
        self.last_stats = {}

    def update(self, state, features):
        """Update ``state`` with the given ``Feature`` tracks; marks every one ``to_delete``."""
        stats = {"given": len(features), "triangulated": 0, "chi2_rejected": 0, "used": 0}
        self.last_stats = stats
        if not features or len(state.clones_IMU) == 0:
            return
        clone_times = np.array(list(state.clones_IMU.keys()))
        for feat in features:
            feat.clean_old_measurements(clone_times)
        features = [f for f in features if f.num_measurements() >= 2]
        for f in features:
            f.to_delete = True
        if not features:
            return

        window = UpdateWindow(state)
        good = [f for f, ok in zip(features, window.triangulate(self.initializer, features)) if ok]
        stats["triangulated"] = len(good)
        if not good:
            return

        rep = rep_code(state.options.feat_rep_msckf)
        P_win = window.marginal_covariance()
        sigma2 = self.options.sigma_pix_sq
        Hx_rows, res_rows = [], []
        for feat in good:
            out = window.feature_jacobian(feat, rep)
            if out is None:
                continue
            r, H_f, H_x = out
            H_x, r = uk.nullspace_project_inplace(H_f, H_x, r)
            if r.size == 0:
                continue
            S = H_x @ P_win @ H_x.T
            S[np.diag_indices_from(S)] += sigma2
            chi2 = float(r @ np.linalg.solve(S, r))
            if chi2 > self.options.chi2_multipler * chi2_threshold(r.size):
                stats["chi2_rejected"] += 1
                continue
            Hx_rows.append(H_x)
            res_rows.append(r)
        if not Hx_rows:
            return
        H = np.vstack(Hx_rows)
        res = np.concatenate(res_rows)
        stats["used"] = len(Hx_rows)
        if H.shape[0] > H.shape[1]:
            H, res = uk.measurement_compress_inplace(H, res)
        R = sigma2 * np.eye(res.size)
        StateHelper.EKFUpdate(state, window.H_order, H, res, R)
