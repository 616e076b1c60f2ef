"""Feature triangulation (linear 3D or 1D depth) and inverse-depth Levenberg-Marquardt refinement.

``clonesCAM`` is ``dict[cam_id, dict[timestamp, (R_GtoCi (3,3), p_CiinG (3,))]]``: the camera
poses at the clone times (built by the caller from the IMU clones and the extrinsics). It can be
converted once per frame with :class:`StackedClones` and passed in that form to save time.

Anchor frame (as OpenVINS): the camera with the most measurements of the feature (ties: lowest
camera id), at the time of its newest measurement; the newest clone stays longest in the window.
"""
import numpy as np

from . import kernels
from .feature import stack_measurements
from .options import FeatureInitializerOptions


class StackedClones:
    """Clone camera poses of ``clonesCAM`` in contiguous arrays.

    ``R_GtoC`` (K,3,3), ``p_CinG`` (K,3); camera ``c`` owns rows ``offsets[c] : offsets[c] +
    len(times[c])`` with ``times[c]`` sorted increasing.
    """

    def __init__(self, clonesCAM):
        R_list = []
        p_list = []
        self.times = {}
        self.offsets = {}
        k = 0
        for cam_id in sorted(clonesCAM):
            poses = clonesCAM[cam_id]
            keys = list(poses.keys())
            ts = np.array(keys, dtype=np.float64).reshape(-1)
            order = np.argsort(ts, kind="stable")
            for j in order.tolist():
                pose = poses[keys[j]]
                try:
                    R, p = pose
                except (TypeError, ValueError):
                    raise ValueError(f"clonesCAM[{cam_id}][{keys[j]!r}]: expected a pair "
                                     f"(R_GtoCi (3,3), p_CiinG (3,)), got {type(pose).__name__}")
                R = np.asarray(R, dtype=np.float64)
                p = np.asarray(p, dtype=np.float64).reshape(-1)
                if R.shape != (3, 3) or p.shape != (3,):
                    raise ValueError(f"clonesCAM[{cam_id}][{keys[j]!r}]: R_GtoCi must be (3,3) "
                                     f"and p_CiinG (3,), got {R.shape} and {p.shape}")
                R_list.append(R)
                p_list.append(p)
            self.times[cam_id] = ts[order]
            self.offsets[cam_id] = k
            k += ts.shape[0]
        self.R_GtoC = np.ascontiguousarray(np.array(R_list, dtype=np.float64).reshape(-1, 3, 3))
        self.p_CinG = np.ascontiguousarray(np.array(p_list, dtype=np.float64).reshape(-1, 3))

    def pose_indices(self, cam_id, ts):
        """Rows of the poses of camera ``cam_id`` at times ``ts`` (exact match); -1 if absent."""
        times = self.times.get(cam_id)
        ts = np.asarray(ts, dtype=np.float64)
        if times is None or times.shape[0] == 0:
            return np.full(ts.shape[0], -1, dtype=np.int64)
        idx = np.searchsorted(times, ts)
        np.minimum(idx, times.shape[0] - 1, out=idx)
        ok = times[idx] == ts
        out = idx.astype(np.int64) + self.offsets[cam_id]
        out[~ok] = -1
        return out


def _as_stacked(clonesCAM):
    return clonesCAM if isinstance(clonesCAM, StackedClones) else StackedClones(clonesCAM)


class _Stack:
    """Measurements of several features stacked for :func:`kernels.triangulate_batch`."""
    __slots__ = ("pose_idx", "uv_norm", "offsets", "anchor_meas", "anchor_cams", "anchor_times")


def _stack_features(features, clones):
    counts, cams, ts_all, uvn, anchor, anchor_cam = stack_measurements(
        features, normalized=True, anchors=True)
    st = _Stack()
    st.offsets = np.zeros(len(features) + 1, dtype=np.int64)
    np.cumsum(counts, out=st.offsets[1:])
    st.anchor_meas = anchor
    st.anchor_cams = [None if c < 0 else c for c in anchor_cam.tolist()]
    st.anchor_times = [None if a < 0 else t for a, t in
                       zip(anchor.tolist(), ts_all[np.maximum(anchor, 0)].tolist()
                           if ts_all.shape[0] else [None] * len(features))]
    total = ts_all.shape[0]
    if total == 0:
        st.pose_idx = np.zeros(0, dtype=np.int64)
        st.uv_norm = np.zeros((0, 2))
        return st
    st.uv_norm = uvn
    present = np.unique(cams).tolist()
    if len(present) == 1:
        pose_idx = clones.pose_indices(present[0], ts_all)
    else:
        pose_idx = np.empty(total, dtype=np.int64)
        for cam_id in present:
            mask = cams == cam_id
            pose_idx[mask] = clones.pose_indices(cam_id, ts_all[mask])
    if (pose_idx < 0).any():
        j = int(np.flatnonzero(pose_idx < 0)[0])
        f = int(np.searchsorted(st.offsets, j, side="right")) - 1
        raise KeyError(f"feature {features[f].featid}: no clone pose for camera {cams[j]} at "
                       f"time {ts_all[j]!r} in clonesCAM (clean the measurements first)")
    st.pose_idx = pose_idx
    return st


def _options_args(o):
    return (float(o.max_cond_number), float(o.min_dist), float(o.max_dist),
            float(o.max_baseline), float(o.init_lamda), float(o.max_lamda), float(o.lam_mult),
            float(o.min_dx), float(o.min_dcost), int(o.max_runs))


def triangulate_features(features, clonesCAM, options=None):
    """Triangulates (``options.triangulate_1d``: 1D, else 3D) and, if ``options.refine_features``,
    refines every feature of ``features`` in one kernel call.

    Sets ``anchor_cam_id`` and ``anchor_clone_timestamp`` of every feature with measurements,
    and ``p_FinA``/``p_FinG`` of the successful ones. Features with fewer than two measurements
    fail. Raises KeyError when a measurement time has no clone pose. Returns ``list[bool]``.
    """
    if options is None:
        options = FeatureInitializerOptions()
    features = list(features)
    if not features:
        return []
    clones = _as_stacked(clonesCAM)
    st = _stack_features(features, clones)
    mode = kernels.MODE_1D if options.triangulate_1d else kernels.MODE_3D
    p_A, p_G, ok = kernels.triangulate_batch(
        clones.R_GtoC, clones.p_CinG, st.pose_idx, st.uv_norm, st.offsets, st.anchor_meas,
        mode, bool(options.refine_features), *_options_args(options))
    ok_list = ok.tolist()
    for i, feat in enumerate(features):
        if st.anchor_cams[i] is not None:
            feat.anchor_cam_id = st.anchor_cams[i]
            feat.anchor_clone_timestamp = st.anchor_times[i]
        if ok_list[i]:
            feat.p_FinA = p_A[i]
            feat.p_FinG = p_G[i]
    return ok_list


class FeatureInitializer:
    """Batched triangulation and refinement with fixed options (OpenVINS ``FeatureInitializer``)."""

    def __init__(self, options=None):
        self.options = FeatureInitializerOptions() if options is None else options

    def config(self):
        """The :class:`FeatureInitializerOptions` in use."""
        return self.options

    def triangulate_features(self, features, clonesCAM):
        """Batched triangulation (+ refinement) with these options, see
        :func:`triangulate_features`."""
        return triangulate_features(features, clonesCAM, self.options)
