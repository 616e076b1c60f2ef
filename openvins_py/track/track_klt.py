"""KLT tracker (OpenVINS ``TrackKLT`` behaviour).

Per frame and camera: pyramidal Lucas-Kanade from the last frame (tracks whose LK residual is
above ``klt_max_err`` grey levels, or that fail the optional forward-backward check
``klt_fb_px``, are dropped: OpenVINS keeps every LK success, ``klt_max_err: 0``), epipolar
RANSAC on normalized coordinates, optionally (``track_anchor_px`` > 0) each survivor refined
against its first-frame patch (:mod:`.klt_anchor`; drifted tracks dropped), then FAST grid re-detection in the empty parts of the current image to
keep ``num_pts`` features (new features are reported in the frame they are found in). Stereo:
both cameras are tracked in time; the surviving stereo pairs are re-checked against one
epipolar geometry; every left feature without a right partner (new ones and earlier failures)
is tracked into the right image by KLT, gated forward-backward and by RANSAC together with the
verified pairs, and shares the left id; the right image is then topped up with right-only
features (new ids). Fewer than 10 correspondences cannot be verified and are rejected.
"""
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from .grid import detect_grid_features
from .track_base import CameraTrackState, TrackBase

__all__ = ["TrackKLT"]


class TrackKLT(TrackBase):
    """Pyramidal-LK tracker. ``win_size`` is the LK window, ``pyr_levels`` the pyramid levels
    above the base image (5 -> 6 levels, OpenVINS's ``pyr_levels``; the top level at 1/32
    keeps fast frame-to-frame motions in the LK basin; 3 levels lose ~20 % of the tracks of a
    60 px motion, and tracks left behind pass the epipolar RANSAC: docs/renderer.md), ``stereo_fb_px``
    the forward-backward gate of left-right matches; other parameters as :class:`TrackBase`."""

    def __init__(self, cameras, options=None, database=None, ransac_px=1.0, win_size=None,
                 pyr_levels=None, stereo_fb_px=1.0):
        super().__init__(cameras, options, database, ransac_px)
        o = self.options
        # None: the options' klt_win_size / klt_pyr_levels (defaults 15 / 5, OpenVINS's).
        win_size = o.klt_win_size if win_size is None else win_size
        pyr_levels = o.klt_pyr_levels if pyr_levels is None else pyr_levels
        # Forward-backward gate of stereo matches [px]; 0 or None disables it (saves one LK call).
        self.stereo_fb_px = float(stereo_fb_px) if stereo_fb_px else 0.0
        if int(win_size) < 3 or int(pyr_levels) < 0:
            raise ValueError(f"TrackKLT: win_size >= 3 and pyr_levels >= 0 required, got {win_size}, {pyr_levels}")
        self.win_size = (int(win_size), int(win_size))
        self.pyr_levels = int(pyr_levels)
        self._criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 30, 0.01)
        self._worker = None    # thread of the right camera's temporal tracking (made on first use)
        # track_anchor_px > 0: each track refined against its first-frame patch (track/klt_anchor.py).
        self._anchor = self._make_anchor_refiner(self.win_size[0] // 2)

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_worker"] = None
        return state

    # ------------------------------------------------------------------ primitives
    def _pyramid(self, img):
        # OpenCV's Python bindings (5.x) reject a prebuilt pyramid in calcOpticalFlowPyrLK
        # (its images are plain InputArrays), so the image itself is kept and LK builds the
        # levels internally; a native pyramid would save ~1 ms per LK call.
        return img

    def _klt(self, pyr0, pyr1, uv0, guess, max_err=0.0):
        """Track ``uv0`` from pyramid 0 into pyramid 1 starting at ``guess``: ``(uv1, ok)``.
        ``max_err`` > 0: also fail the points whose LK residual (mean absolute difference of
        the window, grey levels) is above it."""
        if uv0.shape[0] == 0:
            return np.zeros((0, 2)), np.zeros(0, dtype=bool)
        p0 = np.ascontiguousarray(uv0.astype(np.float32).reshape(-1, 1, 2))
        p1 = np.ascontiguousarray(guess.astype(np.float32).reshape(-1, 1, 2))
        p1, status, err = cv2.calcOpticalFlowPyrLK(
            pyr0, pyr1, p0, p1, winSize=self.win_size, maxLevel=self.pyr_levels,
            criteria=self._criteria, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        ok = status.reshape(-1).astype(bool)
        if max_err > 0.0:
            ok &= err.reshape(-1) <= max_err
        return p1.reshape(-1, 2).astype(np.float64), ok

    def _track_temporal(self, cam_id, pyr):
        """Track the last points of ``cam_id`` into ``pyr``: ``(ids, uv, uv_norm)`` survivors."""
        st = self._state.get(cam_id)
        if st is None or st.uv.shape[0] == 0:
            return np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2))
        uv1, ok = self._klt(st.pyramid, pyr, st.uv, st.uv, float(self.options.klt_max_err))
        ok &= self._in_image(cam_id, uv1)
        fb = float(self.options.klt_fb_px)
        if fb > 0.0 and ok.any():
            # Forward-backward check: track the survivors back into the last frame; a track
            # that does not return to within ``klt_fb_px`` of where it started is dropped.
            idx = np.flatnonzero(ok)
            back, ok_b = self._klt(pyr, st.pyramid, uv1[idx], st.uv[idx])
            ok[idx[~(ok_b & (np.linalg.norm(back - st.uv[idx], axis=1) < fb))]] = False
        uvn1, valid = self._undistort(cam_id, uv1)
        ok &= valid
        idx = np.flatnonzero(ok)
        inl = self._ransac_inliers(st.uv_norm[idx], uvn1[idx], cam_id, cam_id)
        idx = idx[inl]
        return st.ids[idx], uv1[idx], uvn1[idx]

    def _anchor_refine(self, cam_id, img, ids, uv, uvn):
        """``track_anchor_px``: the temporal survivors refined against their first-frame patches
        (drifted ones dropped); unchanged when off."""
        if self._anchor is None or ids.shape[0] == 0:
            return ids, uv, uvn
        uv, uvn, ok = self._refine_to_anchor(cam_id, img, ids, uv, uvn)
        return ids[ok], uv[ok], uvn[ok]

    def _anchor_register(self, cam_id, img, ids, uv):
        if self._anchor is not None:
            self._anchor.register(cam_id, img, ids, uv)

    def _top_up(self, img, cam_id, ids, uv, uvn):
        """Drop converged/masked tracks, add new FAST corners: ``(ids, uv, uvn, n_new)``."""
        o = self.options
        new_uv, keep = detect_grid_features(img, o.num_pts, o.grid_x, o.grid_y, o.fast_threshold,
                                            o.min_px_dist, uv, self._mask(cam_id),
                                            min_missing=o.detect_min_missing)
        new_uvn, valid = self._undistort(cam_id, new_uv)
        new_uv, new_uvn = new_uv[valid], new_uvn[valid]
        if keep.sum() > o.num_pts:
            # Only stereo matches appended to a full right camera get here: drop the last.
            keep[np.flatnonzero(keep)[o.num_pts:]] = False
        ids = np.concatenate([ids[keep], self._new_ids(new_uv.shape[0])])
        uv = np.concatenate([uv[keep], new_uv])
        uvn = np.concatenate([uvn[keep], new_uvn])
        return ids, uv, uvn, new_uv.shape[0]

    def _stereo_match(self, pyr0, pyr1, c0, c1, ids, uv0, uvn0, pair_uvn0, pair_uvn1, disparity):
        """Left points -> right image: KLT from ``uv0 + disparity``, forward-backward check
        (``stereo_fb_px``), epipolar RANSAC together with the verified pairs. Returns the
        right-image ``(ids, uv, uv_norm)`` of the matches."""
        empty = (np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)))
        if ids.shape[0] == 0:
            return empty
        r_uv, ok = self._klt(pyr0, pyr1, uv0, uv0 + disparity)
        ok &= self._in_image(c1, r_uv)
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            return empty
        if self.stereo_fb_px > 0.0:
            back, ok_b = self._klt(pyr1, pyr0, r_uv[idx], uv0[idx])
            ok_b &= np.linalg.norm(back - uv0[idx], axis=1) < self.stereo_fb_px
            idx = idx[ok_b]
        r_uvn, valid = self._undistort(c1, r_uv[idx])
        idx, r_uvn = idx[valid], r_uvn[valid]
        if idx.size == 0:
            return empty
        n_pairs = pair_uvn0.shape[0]
        inl = self._ransac_inliers(np.concatenate([pair_uvn0, uvn0[idx]]),
                                   np.concatenate([pair_uvn1, r_uvn]), c0, c1)[n_pairs:]
        return ids[idx[inl]], r_uv[idx[inl]], r_uvn[inl]

    # ------------------------------------------------------------------ public
    def feed_monocular(self, timestamp, img, cam_id):
        """Track camera ``cam_id`` into ``img`` (uint8 grayscale) taken at ``timestamp`` [s]."""
        cam_id = int(cam_id)
        t = self._check_time(timestamp, cam_id)
        img = self._preprocess(img, cam_id)
        pyr = self._pyramid(img)
        ids, uv, uvn = self._anchor_refine(cam_id, img, *self._track_temporal(cam_id, pyr))
        ids, uv, uvn, _ = self._top_up(img, cam_id, ids, uv, uvn)
        self._state[cam_id] = CameraTrackState(t, img, pyr, uv, uvn, ids)
        self._anchor_register(cam_id, img, ids, uv)
        self._publish(t, {cam_id: (ids, uv, uvn)})

    def feed_stereo(self, timestamp, img0, img1, cam_id0, cam_id1):
        """Track a synchronized pair (``cam_id0`` left, ``cam_id1`` right)."""
        t, c0, c1, im0, im1 = self._stereo_inputs(timestamp, img0, img1, cam_id0, cam_id1)
        pyr0, pyr1 = self._pyramid(im0), self._pyramid(im1)
        if cv2.getNumThreads() > 1:
            # As OpenVINS (parallel_for_ over the two cameras): the two temporal trackings
            # run side by side when OpenCV may use threads; each is independent of the other,
            # so the result is the serial one (OpenCV releases the GIL inside LK and RANSAC, the
            # bulk of the work).
            if self._worker is None:
                self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="TrackKLT")
            right = self._worker.submit(self._track_temporal, c1, pyr1)
            ids0, uv0, uvn0 = self._track_temporal(c0, pyr0)
            ids1, uv1, uvn1 = right.result()
        else:
            ids0, uv0, uvn0 = self._track_temporal(c0, pyr0)
            ids1, uv1, uvn1 = self._track_temporal(c1, pyr1)
        ids0, uv0, uvn0 = self._anchor_refine(c0, im0, ids0, uv0, uvn0)
        ids1, uv1, uvn1 = self._anchor_refine(c1, im1, ids1, uv1, uvn1)

        # Existing stereo pairs must still agree with one epipolar geometry (looser threshold:
        # they passed once, and re-running RANSAC on the same pairs every frame would erode the
        # borderline ones).
        _, i0, i1 = np.intersect1d(ids0, ids1, assume_unique=True, return_indices=True)
        if i0.size:
            bad = ~self._ransac_inliers(uvn0[i0], uvn1[i1], c0, c1, scale=2.0)
            keep1 = np.ones(ids1.shape[0], dtype=bool)
            keep1[i1[bad]] = False
            i0, i1 = i0[~bad], i1[~bad]
            ids1, uv1, uvn1 = ids1[keep1], uv1[keep1], uvn1[keep1]
            i1 = np.searchsorted(np.flatnonzero(keep1), i1)
        pair_uvn0, pair_uvn1 = uvn0[i0], uvn1[i1]
        disparity = np.median(uv1[i1] - uv0[i0], axis=0) if i0.size else np.zeros(2)

        # New left features; then every left feature without a right partner (new ones and
        # earlier failures) is tracked into the right image and keeps its id there.
        ids0, uv0, uvn0, _ = self._top_up(im0, c0, ids0, uv0, uvn0)
        cand = np.flatnonzero(~np.isin(ids0, ids1))
        r_ids, r_uv, r_uvn = self._stereo_match(pyr0, pyr1, c0, c1, ids0[cand], uv0[cand],
                                                uvn0[cand], pair_uvn0, pair_uvn1, disparity)
        # Stereo-linked right points first, so the top-up drops right-only duplicates of them.
        linked = np.isin(ids1, ids0)
        ids1, uv1, uvn1 = (np.concatenate([a[linked], r, a[~linked]])
                           for a, r in ((ids1, r_ids), (uv1, r_uv), (uvn1, r_uvn)))
        ids1, uv1, uvn1, _ = self._top_up(im1, c1, ids1, uv1, uvn1)

        self._state[c0] = CameraTrackState(t, im0, pyr0, uv0, uvn0, ids0)
        self._state[c1] = CameraTrackState(t, im1, pyr1, uv1, uvn1, ids1)
        self._anchor_register(c0, im0, ids0, uv0)
        self._anchor_register(c1, im1, ids1, uv1)
        self._publish(t, {c0: (ids0, uv0, uvn0), c1: (ids1, uv1, uvn1)})
