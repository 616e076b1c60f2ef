"""Descriptor tracker (OpenVINS ``TrackDescriptor`` behaviour).

Every frame gets a fresh grid-FAST detection described by ORB (unoriented BRIEF at the FAST
corners). Frames are associated by a robust match: 2-NN Hamming matching both ways, the
``knn_ratio`` ratio test, the symmetry (mutual best) test, then epipolar RANSAC on normalized
coordinates. A matched feature inherits the id of its match in the previous frame; the rest get
new ids. Stereo: left and right detections are matched the same way; a right feature matched to
a left one takes the left id, other right features inherit by temporal matching in the right.
"""
import cv2
import numpy as np

from . import kernels as _k
from .grid import detect_grid_features, select_spaced
from .track_base import CameraTrackState, TrackBase

__all__ = ["TrackDescriptor", "knn_ratio_mutual_matches"]


def knn_ratio_mutual_matches(desc0, desc1, knn_ratio):
    """Mutual best matches passing the ratio test in both directions.

    ``desc0`` (N,32) / ``desc1`` (M,32) uint8 ORB descriptors. Returns ``(i0, i1)`` index
    arrays of the matched pairs.
    """
    if desc0.shape[0] == 0 or desc1.shape[0] == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    w0 = np.ascontiguousarray(desc0).view(np.uint64)
    w1 = np.ascontiguousarray(desc1).view(np.uint64)
    idx01, d01 = _k.hamming_knn2(w0, w1)
    idx10, d10 = _k.hamming_knn2(w1, w0)
    # Ratio test (a missing second neighbour has a distance above any real one).
    pass01 = d01[:, 0] < knn_ratio * d01[:, 1]
    pass10 = d10[:, 0] < knn_ratio * d10[:, 1]
    i0 = np.flatnonzero(pass01)
    i1 = idx01[i0, 0]
    mutual = pass10[i1] & (idx10[i1, 0] == i0)
    return i0[mutual], i1[mutual]


class TrackDescriptor(TrackBase):
    """ORB-descriptor tracker; parameters as :class:`TrackBase`."""

    def __init__(self, cameras, options=None, database=None, ransac_px=1.0):
        super().__init__(cameras, options, database, ransac_px)
        self._orb = cv2.ORB_create()
        # track_anchor_px > 0: matched corners refined against the track's first-frame patch
        # (track/klt_anchor.py).
        self._anchor = self._make_anchor_refiner(7)

    # ------------------------------------------------------------------ primitives
    def _pool_size(self):
        return int(self.options.num_pts) * max(1, int(self.options.desc_pool_factor))

    def _detect_describe(self, img, cam_id, num=None):
        """Fresh grid detection + ORB: ``(uv, uv_norm, descriptors (K,32) uint8, response (K,))``
        of up to ``num`` (default ``num_pts``) corners."""
        o = self.options
        num = o.num_pts if num is None else int(num)
        # Corners within ORB's border would be dropped by compute(): skip them up front so
        # they do not take the grid budget.
        uv, _, resp = detect_grid_features(img, num, o.grid_x, o.grid_y, o.fast_threshold,
                                           o.min_px_dist, None, self._mask(cam_id),
                                           border=self._orb.getEdgeThreshold(), with_response=True)
        empty = (np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 32), np.uint8), np.zeros(0, np.int16))
        if uv.shape[0] == 0:
            return empty
        kps = [cv2.KeyPoint(float(u), float(v), 31.0, -1.0, 0.0, 0, i)
               for i, (u, v) in enumerate(uv.tolist())]
        kps, desc = self._orb.compute(img, kps)
        if desc is None or not kps:
            return empty
        # ORB drops corners too close to the border; class_id maps back to our rows.
        rows = np.array([kp.class_id for kp in kps], dtype=np.intp)
        uv, resp = uv[rows], resp[rows]
        uvn, valid = self._undistort(cam_id, uv)
        return uv[valid], uvn[valid], np.ascontiguousarray(desc[valid]), resp[valid]

    def _robust_match(self, uvn0, desc0, uvn1, desc1, cam_id0, cam_id1):
        i0, i1 = knn_ratio_mutual_matches(desc0, desc1, self.options.knn_ratio)
        if i0.size == 0:
            return i0, i1
        inl = self._ransac_inliers(uvn0[i0], uvn1[i1], cam_id0, cam_id1)
        return i0[inl], i1[inl]

    def _temporal_match(self, cam_id, uvn, desc):
        """``(prev_ids, cur_rows)``: detections of this frame matched to ``cam_id``'s last frame
        and the ids they inherit."""
        st = self._state.get(cam_id)
        if st is None or not st.ids.shape[0] or not uvn.shape[0]:
            return np.zeros(0, np.int64), np.zeros(0, np.intp)
        j_prev, j_cur = self._robust_match(st.uv_norm, st.extra, uvn, desc, cam_id, cam_id)
        return st.ids[j_prev], j_cur

    def _select(self, cam_id, uv, resp, first):
        """Rows of the pool ``uv`` kept as this frame's features: the matched rows ``first``
        (in order) then unmatched corners by decreasing response, spread over the grid and
        ``min_px_dist`` apart, up to ``num_pts``. A pool of ``num_pts`` keeps every row."""
        n = uv.shape[0]
        o = self.options
        if n <= o.num_pts:   # OpenVINS: every detection, in the detector's order
            return np.arange(n, dtype=np.intp)
        cam = self._camera(cam_id)
        free = np.ones(n, dtype=bool)
        free[first] = False
        rest = np.flatnonzero(free)
        keep, accept = select_spaced(uv[first], uv[rest], resp[rest], cam.width, cam.height,
                                     o.num_pts, o.grid_x, o.grid_y, o.min_px_dist)
        return np.concatenate([first[keep], rest[accept]]).astype(np.intp)

    def _anchor_refine(self, cam_id, img, uv, uvn, ids):
        """``track_anchor_px``: the matched corners (``ids >= 0``) moved to where their track's
        first-frame patch aligns; a corner whose alignment fails starts a new track (id -1)."""
        if self._anchor is None:
            return uv, uvn, ids
        m = np.flatnonzero(ids >= 0)
        if m.size == 0:
            return uv, uvn, ids
        uv_r, uvn_r, ok = self._refine_to_anchor(cam_id, img, ids[m], uv[m], uvn[m])
        uv, uvn, ids = uv.copy(), uvn.copy(), ids.copy()
        uv[m[ok]], uvn[m[ok]] = uv_r[ok], uvn_r[ok]
        ids[m[~ok]] = -1
        return uv, uvn, ids

    def _fill_new(self, ids):
        missing = ids < 0
        ids[missing] = self._new_ids(int(missing.sum()))
        return ids

    def _frame_features(self, cam_id, pool, prio=(), prio_ids=()):
        """Match the pool against ``cam_id``'s last frame and choose the frame's features.

        ``prio`` rows of the pool with given ids (stereo matches) come first, then the
        temporal matches, then new corners. Returns ``(rows, ids)`` (-1: new id needed)."""
        uv, uvn, desc, resp = pool
        prev_ids, cur = self._temporal_match(cam_id, uvn, desc)
        ids_pool = np.full(uv.shape[0], -1, dtype=np.int64)
        ids_pool[cur] = prev_ids
        prio = np.asarray(prio, dtype=np.intp)
        if prio.size:
            # A temporal id that repeats a stereo-propagated id elsewhere is not that track.
            ids_pool[np.isin(ids_pool, prio_ids)] = -1
            ids_pool[prio] = prio_ids
        first = np.concatenate([prio, cur[~np.isin(cur, prio)]]).astype(np.intp)
        rows = self._select(cam_id, uv, resp, first)
        return rows, ids_pool[rows]

    # ------------------------------------------------------------------ public
    def feed_monocular(self, timestamp, img, cam_id):
        """Detect, describe and match camera ``cam_id``'s image against its last frame."""
        cam_id = int(cam_id)
        t = self._check_time(timestamp, cam_id)
        img = self._preprocess(img, cam_id)
        pool = self._detect_describe(img, cam_id, self._pool_size())
        rows, ids = self._frame_features(cam_id, pool)
        uv, uvn, desc = pool[0][rows], pool[1][rows], np.ascontiguousarray(pool[2][rows])
        uv, uvn, ids = self._anchor_refine(cam_id, img, uv, uvn, ids)
        ids = self._fill_new(ids)
        self._state[cam_id] = CameraTrackState(t, img, None, uv, uvn, ids, desc)
        if self._anchor is not None:
            self._anchor.register(cam_id, img, ids, uv)
        self._publish(t, {cam_id: (ids, uv, uvn)})

    def feed_stereo(self, timestamp, img0, img1, cam_id0, cam_id1):
        """Track a synchronized pair (``cam_id0`` left, ``cam_id1`` right)."""
        t, c0, c1, im0, im1 = self._stereo_inputs(timestamp, img0, img1, cam_id0, cam_id1)
        n = self._pool_size()
        pool0 = self._detect_describe(im0, c0, n)
        pool1 = self._detect_describe(im1, c1, n)
        rows0, ids0 = self._frame_features(c0, pool0)
        uv0, uvn0, desc0 = pool0[0][rows0], pool0[1][rows0], np.ascontiguousarray(pool0[2][rows0])
        uv0, uvn0, ids0 = self._anchor_refine(c0, im0, uv0, uvn0, ids0)
        ids0 = self._fill_new(ids0)
        # A right feature stereo-matched to a left one is that feature.
        s0, s1 = self._robust_match(uvn0, desc0, pool1[1], pool1[2], c0, c1)
        rows1, ids1 = self._frame_features(c1, pool1, s1, ids0[s0])
        uv1, uvn1, desc1 = pool1[0][rows1], pool1[1][rows1], np.ascontiguousarray(pool1[2][rows1])
        # (a newly stereo-linked id has no right template yet: kept as matched)
        uv1, uvn1, ids1 = self._anchor_refine(c1, im1, uv1, uvn1, ids1)
        ids1 = self._fill_new(ids1)

        self._state[c0] = CameraTrackState(t, im0, None, uv0, uvn0, ids0, desc0)
        self._state[c1] = CameraTrackState(t, im1, None, uv1, uvn1, ids1, desc1)
        if self._anchor is not None:
            self._anchor.register(c0, im0, ids0, uv0)
            self._anchor.register(c1, im1, ids1, uv1)
        self._publish(t, {c0: (ids0, uv0, uvn0), c1: (ids1, uv1, uvn1)})
