"""Per-feature triangulation paths for the triangulation tests (not a test module).

``SingleFeatureInitializer`` adds OpenVINS's per-feature calls (``single_triangulation``,
``single_triangulation_1d``, ``single_gaussnewton``) on top of the package's batched
``FeatureInitializer``, from the same kernels: the tests use them to isolate one stage (the
linear solution, the refinement, a rejection) of one feature; the estimator only calls the
batched ``triangulate_features``.
"""
import numpy as np

from openvins_py.feat import kernels
from openvins_py.feat.feature_initializer import FeatureInitializer, _as_stacked, _stack_features


class SingleFeatureInitializer(FeatureInitializer):
    def _prepare(self, feat, clones, use_feature_anchor=False):
        st = _stack_features([feat], clones)
        if not use_feature_anchor and st.anchor_cams[0] is not None:
            feat.anchor_cam_id = st.anchor_cams[0]
            feat.anchor_clone_timestamp = st.anchor_times[0]
        if st.offsets[1] < 2:
            return None
        if use_feature_anchor:
            a = clones.pose_indices(feat.anchor_cam_id, [feat.anchor_clone_timestamp])[0]
            if a < 0:
                raise KeyError(f"feature {feat.featid}: no clone pose for anchor camera "
                               f"{feat.anchor_cam_id} at time {feat.anchor_clone_timestamp!r}")
        else:
            a = st.pose_idx[st.anchor_meas[0]]
        R_AtoCi, p_AinCi = kernels.relative_poses(clones.R_GtoC, clones.p_CinG, st.pose_idx, a)
        return st, a, R_AtoCi, p_AinCi

    def _store(self, feat, clones, a, p_FinA):
        R_GtoA = clones.R_GtoC[a]
        feat.p_FinA = np.array(p_FinA, dtype=np.float64)
        feat.p_FinG = R_GtoA.T @ feat.p_FinA + clones.p_CinG[a]

    def _linear_ok(self, p, cond_ok):
        o = self.options
        return bool(cond_ok and np.all(np.isfinite(p)) and o.min_dist <= p[2] <= o.max_dist)

    def single_triangulation(self, feat, clonesCAM):
        """Linear 3D triangulation in the anchor frame; rejects a condition number above
        ``max_cond_number`` and an anchor depth outside ``[min_dist, max_dist]``."""
        clones = _as_stacked(clonesCAM)
        prep = self._prepare(feat, clones)
        if prep is None:
            return False
        st, a, R_AtoCi, p_AinCi = prep
        p, cond = kernels.linear_triangulation(R_AtoCi, p_AinCi, st.uv_norm)
        if not self._linear_ok(p, abs(cond) <= self.options.max_cond_number):
            return False
        self._store(feat, clones, a, p)
        return True

    def single_triangulation_1d(self, feat, clonesCAM):
        """Depth-only triangulation along the bearing of the anchor measurement."""
        clones = _as_stacked(clonesCAM)
        prep = self._prepare(feat, clones)
        if prep is None:
            return False
        st, a, R_AtoCi, p_AinCi = prep
        p, A = kernels.linear_triangulation_1d(R_AtoCi, p_AinCi, st.uv_norm, int(st.anchor_meas[0]))
        if not self._linear_ok(p, A > 0.0):
            return False
        self._store(feat, clones, a, p)
        return True

    def single_gaussnewton(self, feat, clonesCAM):
        """Levenberg-Marquardt refinement of ``feat.p_FinA`` (from a triangulation) in inverse
        depth, then the validity checks (in front of every camera, distance limits, ratio of
        distance to the largest baseline at most ``max_baseline``)."""
        if feat.p_FinA is None or feat.anchor_cam_id is None:
            raise ValueError(f"feature {feat.featid}: single_gaussnewton needs p_FinA and the "
                             f"anchor from a triangulation first")
        clones = _as_stacked(clonesCAM)
        prep = self._prepare(feat, clones, use_feature_anchor=True)
        if prep is None:
            return False
        st, a, R_AtoCi, p_AinCi = prep
        o = self.options
        p0 = np.ascontiguousarray(feat.p_FinA, dtype=np.float64).reshape(3)
        p, _cost, _runs = kernels.gauss_newton_refine(
            R_AtoCi, p_AinCi, st.uv_norm, p0, float(o.init_lamda), float(o.max_lamda),
            float(o.lam_mult), float(o.min_dx), float(o.min_dcost), int(o.max_runs))
        if not kernels.refined_feature_valid(R_AtoCi, p_AinCi, p, float(o.min_dist),
                                             float(o.max_dist), float(o.max_baseline)):
            return False
        self._store(feat, clones, a, p)
        return True

