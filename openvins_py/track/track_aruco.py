"""ArUco tag tracker (OpenVINS ``TrackAruco`` behaviour).

Every image of every camera is searched for tags of OpenCV's ``DICT_6X6_1000`` (the OpenVINS
dictionary) with ``cv2.aruco.ArucoDetector``. With ``downsize_aruco`` the detection runs on
the image halved by ``cv2.pyrDown`` and the corners are mapped back to full resolution
(``x_full = 2 x_half``: pyrDown smooths with a 5-tap Gaussian and keeps the even pixels, so
half-image pixel ``i`` is centred on full pixel ``2i``, as OpenVINS scales them).
The corners are then refined to sub-pixel accuracy on the full-resolution image
(``cv2.cornerSubPix``, window a fraction of the tag's cell size) unless ``refine=False``.

Corner ``k`` (OpenCV order: top-left, top-right, bottom-right, bottom-left) of tag ``t`` is
the feature ``4 t + k``; tags with ``t >= num_aruco`` are ignored, so tag features use the ids
``[0, 4 num_aruco)``. The natural-feature trackers start their ids at ``4 num_aruco + 10`` when
``use_aruco`` is set (:class:`~.track_base.TrackBase`), so the two never collide. A tag is
detected again in every image (no temporal tracking is needed: the id is the association).
Corners in a mask (pixels > 127) or that do not undistort are dropped.
"""
import cv2
import numpy as np

from .track_base import CameraTrackState, TrackBase

__all__ = ["TrackAruco", "ARUCO_DICTIONARY", "aruco_feature_ids"]

ARUCO_DICTIONARY = cv2.aruco.DICT_6X6_1000
# Cells across a DICT_6X6 tag: 6 data bits + one black border cell on each side.
_TAG_CELLS = 8


def aruco_feature_ids(tag_ids):
    """``(N*4,)`` feature ids ``4 t + k`` of the tags ``tag_ids`` (corner k = 0..3)."""
    t = np.asarray(tag_ids, dtype=np.int64).reshape(-1, 1)
    return (4 * t + np.arange(4, dtype=np.int64)).reshape(-1)


class TrackAruco(TrackBase):
    """ArUco corner detector. ``refine``: sub-pixel corner refinement on the full image.

    Options used: ``num_aruco`` (tags ``0..num_aruco-1``), ``downsize_aruco``,
    ``histogram_method``, the masks; the KLT/ORB options are not used."""

    def __init__(self, cameras, options=None, database=None, refine=True):
        super().__init__(cameras, options, database)
        self.num_aruco = int(self.options.num_aruco)
        if self.num_aruco < 1:
            raise ValueError(f"TrackAruco: num_aruco must be >= 1, got {self.options.num_aruco!r}")
        self.downsize = bool(self.options.downsize_aruco)
        self.refine = bool(refine)
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
        self._detector = cv2.aruco.ArucoDetector(
            cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARY), params)
        self._subpix_criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)

    def detect(self, img):
        """``(tag_ids (T,), corners (T,4,2) float64 full-resolution pixels)`` in a uint8 image
        (no mask, no id limit)."""
        small = cv2.pyrDown(img) if self.downsize else img
        corners, ids, _rejected = self._detector.detectMarkers(small)
        if ids is None or len(corners) == 0:
            return np.zeros(0, np.int64), np.zeros((0, 4, 2))
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        uv = np.concatenate([np.asarray(c, dtype=np.float64).reshape(1, 4, 2) for c in corners])
        if self.downsize:
            uv = 2.0 * uv
        if self.refine:
            uv = self._refine(img, uv)
        return ids, uv

    def _refine(self, img, uv):
        """Sub-pixel corners on the full image. Within about one cell (side / 8) of a tag
        corner the image is a clean L-corner (the outer black square against the white
        margin), so the window half-size is half a cell, clipped to [2, 6] px (a larger window
        reaches the data bits and biases the corner). A corner the window does not reach
        (cornerSubPix returns it unchanged: a downsized detection can be ~3 px off on a small
        tag) is tried once more with a window one pixel larger. A corner moved by more than a
        cell, or too near the image border for the window, is kept where the detector put it."""
        out = uv.copy()
        side = np.linalg.norm(uv - np.roll(uv, 1, axis=1), axis=2).min(axis=1)  # (T,)
        cell = side / _TAG_CELLS
        for i in range(uv.shape[0]):
            half = int(np.clip(np.floor(0.5 * cell[i]), 2, 6))
            q, moved = self._subpix(img, uv[i], half)
            if not moved.all():
                q2, moved2 = self._subpix(img, uv[i], half + 1)
                q[~moved] = q2[~moved]
            ok = np.linalg.norm(q - uv[i], axis=1) <= cell[i]
            out[i, ok] = q[ok]
        return out

    def _subpix(self, img, p, half):
        """``(refined (4,2), moved (4,) bool)``: cornerSubPix of the corners ``p`` with window
        half-size ``half``; corners too near the border are returned unchanged."""
        h, w = img.shape
        q = p.copy()
        inside = ((p[:, 0] >= half + 1) & (p[:, 1] >= half + 1)
                  & (p[:, 0] <= w - half - 2) & (p[:, 1] <= h - half - 2))
        if inside.any():
            r = cv2.cornerSubPix(img, np.ascontiguousarray(p[inside], np.float32).reshape(-1, 1, 2),
                                 (half, half), (-1, -1), self._subpix_criteria)
            q[inside] = r.reshape(-1, 2).astype(np.float64)
        return q, np.linalg.norm(q - p, axis=1) > 1e-3

    def feed_monocular(self, timestamp, img, cam_id):
        """Detect the tags of camera ``cam_id`` in ``img`` taken at ``timestamp`` [s]."""
        cam_id = int(cam_id)
        t = self._check_time(timestamp, cam_id)
        img = self._preprocess(img, cam_id)
        tag_ids, corners = self.detect(img)
        keep = (tag_ids >= 0) & (tag_ids < self.num_aruco)
        ids = aruco_feature_ids(tag_ids[keep])
        uv = corners[keep].reshape(-1, 2)
        ok = self._in_image(cam_id, uv)
        mask = self._mask(cam_id)
        if mask is not None and ok.any():
            px = np.clip(np.rint(uv[ok]).astype(np.int64), 0, [mask.shape[1] - 1, mask.shape[0] - 1])
            ok[np.flatnonzero(ok)] = mask[px[:, 1], px[:, 0]] <= 127
        uvn, valid = self._undistort(cam_id, uv)
        ok &= valid
        ids, uv, uvn = ids[ok], uv[ok], uvn[ok]
        self._state[cam_id] = CameraTrackState(t, img, None, uv, uvn, ids)
        self._publish(t, {cam_id: (ids, uv, uvn)})

    def feed_stereo(self, timestamp, img0, img1, cam_id0, cam_id1):
        """Both cameras alone (a tag id is its own stereo association)."""
        obs = {}
        for img, cam_id in ((img0, cam_id0), (img1, cam_id1)):
            self.feed_monocular(timestamp, img, cam_id)
            obs.update(self._last_obs)
        self._last_obs = obs
