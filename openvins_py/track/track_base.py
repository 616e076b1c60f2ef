"""Common machinery of the visual trackers (OpenVINS ``TrackBase`` behaviour).

A tracker takes grayscale images (``feed_monocular`` / ``feed_stereo``) and keeps, per camera,
the last image, its pyramid, the last points and their ids. Ids come from one counter shared by
all cameras and only grow; a stereo match carries the same id in both cameras. After each feed
call, :meth:`TrackBase.get_last_obs` returns the observations of that frame, ready for
:meth:`openvins_py.feat.FeatureDatabase.update_features` (a database passed to the constructor
is updated automatically).
"""
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .klt_anchor import AnchorRefiner
from .options import HISTOGRAM_METHODS, TrackerOptions

__all__ = ["TrackBase", "CameraTrackState"]

_MIN_RANSAC_POINTS = 10


@dataclass
class CameraTrackState:
    """What a tracker remembers of one camera's last frame."""
    timestamp: float
    image: np.ndarray          # pre-processed (equalized) uint8 image
    pyramid: object            # tracker specific (KLT: list of pyramid levels)
    uv: np.ndarray             # (N,2) float64 raw pixels
    uv_norm: np.ndarray        # (N,2) float64 undistorted normalized coordinates
    ids: np.ndarray            # (N,) int64
    extra: object = None       # tracker specific (descriptors)


class TrackBase:
    """Base tracker: options, cameras, id counter, image pre-processing, outputs.

    Parameters
    ----------
    cameras : dict[int, CamBase] (or a sequence, indexed from 0)
        Camera models from :func:`openvins_py.cam.make_camera`; used by reference, so
        intrinsics updated online (``cam.set_value``) are seen by the tracker.
    options : TrackerOptions
    database : FeatureDatabase, optional
        Receives ``update_features(t, cam_id, ids, uv, uv_norm)`` after every frame.
    ransac_px : float
        Epipolar RANSAC threshold in pixels (converted to normalized units by the focal length).
    """

    def __init__(self, cameras, options=None, database=None, ransac_px=1.0):
        if not isinstance(cameras, dict):
            cameras = dict(enumerate(cameras))
        if not cameras:
            raise ValueError("TrackBase: need at least one camera")
        self.cameras = {int(k): v for k, v in cameras.items()}
        self.options = options if options is not None else TrackerOptions()
        self._check_options()
        self.database = database
        if not (ransac_px > 0.0 and np.isfinite(ransac_px)):
            raise ValueError(f"TrackBase: ransac_px must be positive, got {ransac_px!r}")
        self.ransac_px = float(ransac_px)
        self._next_id = self.first_natural_id(self.options)
        self._state = {}
        self._last_obs = {}
        self._clahe = None
        if self.options.histogram_method == "CLAHE":
            self._clahe = cv2.createCLAHE(clipLimit=10.0, tileGridSize=(8, 8))
        if self.options.num_opencv_threads >= 0:
            # OpenVINS semantics: -1 keeps OpenCV's default, 0 disables threading.
            cv2.setNumThreads(int(self.options.num_opencv_threads))
        self.masks = self._load_masks()
        self._frame_masks = {}  # masks given with the current feed() call

    # ------------------------------------------------------------------ configuration
    def _check_options(self):
        o = self.options
        if o.histogram_method not in HISTOGRAM_METHODS:
            raise ValueError(f"TrackerOptions.histogram_method: {o.histogram_method!r} not in {HISTOGRAM_METHODS}")
        for name in ("num_pts", "grid_x", "grid_y"):
            if int(getattr(o, name)) < 1:
                raise ValueError(f"TrackerOptions.{name} must be >= 1, got {getattr(o, name)!r}")
        if o.min_px_dist < 0 or o.fast_threshold < 1:
            raise ValueError(f"TrackerOptions: min_px_dist >= 0 and fast_threshold >= 1 required, "
                             f"got {o.min_px_dist!r}, {o.fast_threshold!r}")
        if int(o.detect_min_missing) < 0:
            raise ValueError(f"TrackerOptions.detect_min_missing must be >= 0, got {o.detect_min_missing!r}")
        if not (0.0 < o.knn_ratio <= 1.0):
            raise ValueError(f"TrackerOptions.knn_ratio must be in (0, 1], got {o.knn_ratio!r}")
        if o.use_aruco and int(o.num_aruco) < 1:
            raise ValueError(f"TrackerOptions.num_aruco must be >= 1 with use_aruco, got {o.num_aruco!r}")

    def _load_masks(self):
        masks = {}
        if not self.options.use_mask:
            return masks
        for cam_id, entry in self.options.masks.items():
            key = cam_id
            if isinstance(key, str) and key.startswith("mask"):
                key = key[4:]
            key = int(key)
            if isinstance(entry, np.ndarray):
                img = entry
            else:
                path = Path(entry)
                if not path.is_file():
                    raise FileNotFoundError(f"TrackerOptions.masks[{cam_id!r}]: mask image {path} not found")
                img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
                if img is None:
                    raise ValueError(f"TrackerOptions.masks[{cam_id!r}]: cannot read image {path}")
            if img.ndim != 2:
                raise ValueError(f"TrackerOptions.masks[{cam_id!r}]: mask must be single channel, got {img.shape}")
            masks[key] = np.ascontiguousarray(img.astype(np.uint8))
        return masks

    @staticmethod
    def first_natural_id(options):
        """First id of a natural (KLT/ORB) feature: 1, or with ``use_aruco`` ``4 num_aruco +
        10`` (as OpenVINS), above the ids ``[0, 4 num_aruco)`` of the ArUco tag corners."""
        return 4 * int(options.num_aruco) + 10 if options.use_aruco else 1

    @property
    def num_pts(self):
        return int(self.options.num_pts)

    @property
    def next_id(self):
        """The id the next new feature will get."""
        return self._next_id

    # ------------------------------------------------------------------ outputs
    def get_last_obs(self):
        """``{cam_id: (ids (N,) int64, uv (N,2) float64 raw pixels)}`` of the last feed call."""
        return {c: (o[0].copy(), o[1].copy()) for c, o in self._last_obs.items()}

    def get_last_obs_full(self):
        """Like :meth:`get_last_obs` with the normalized coordinates: ``(ids, uv, uv_norm)``."""
        return {c: tuple(a.copy() for a in o) for c, o in self._last_obs.items()}

    def camera_state(self, cam_id):
        """The :class:`CameraTrackState` of ``cam_id`` (None before its first frame)."""
        return self._state.get(int(cam_id))

    def reset(self):
        """Forget all tracks (ids keep growing)."""
        self._state.clear()
        self._last_obs = {}

    def last_observations(self):
        """``{cam_id: (ids, uv, uv_norm)}`` of the last feed call, the tracker's own arrays (no
        copies: read them, do not change them). ``uv`` are raw pixels, ``uv_norm`` the
        normalized coordinates undistorted once by the tracker."""
        return self._last_obs

    def feed(self, timestamp, images, masks=None, stereo=True):
        """Feed ``{cam_id: image}``: two images and ``stereo`` -> stereo (lower id is the left),
        else each camera alone (in id order). ``masks`` (``{cam_id: uint8 image}``, pixels > 127 =
        no features there) apply to this call only, on top of the configured masks. Afterwards
        :meth:`last_observations` holds every camera's observations of this frame."""
        cams = sorted(int(c) for c in images)
        images = {int(c): im for c, im in images.items()}
        self._frame_masks = self._check_frame_masks(masks, cams)
        try:
            if stereo and len(cams) == 2:
                self.feed_stereo(timestamp, images[cams[0]], images[cams[1]], cams[0], cams[1])
                return
            obs = {}
            for c in cams:
                self.feed_monocular(timestamp, images[c], c)
                obs.update(self._last_obs)
            self._last_obs = obs
        finally:
            self._frame_masks = {}

    def _check_frame_masks(self, masks, cams):
        if not masks:
            return {}
        out = {}
        for c, m in masks.items():
            c = int(c)
            if c not in cams:
                raise ValueError(f"{type(self).__name__}.feed: mask for camera {c} without its image")
            m = np.asarray(m)
            if m.ndim != 2:
                raise ValueError(f"{type(self).__name__}.feed: mask of camera {c} must be 2-D, got {m.shape}")
            out[c] = np.ascontiguousarray(m, dtype=np.uint8)
        return out

    def _mask(self, cam_id):
        """The mask of ``cam_id`` for this frame (configured mask, this call's mask, or both
        combined), None without any."""
        fixed, frame = self.masks.get(cam_id), self._frame_masks.get(cam_id)
        if frame is None:
            return fixed
        if fixed is None or fixed.shape != frame.shape:
            return frame
        return np.maximum(fixed, frame)

    def feed_monocular(self, timestamp, img, cam_id):
        raise NotImplementedError

    def feed_stereo(self, timestamp, img0, img1, cam_id0, cam_id1):
        raise NotImplementedError

    # ------------------------------------------------------------------ helpers
    def _camera(self, cam_id):
        cam = self.cameras.get(int(cam_id))
        if cam is None:
            raise KeyError(f"{type(self).__name__}: unknown camera id {cam_id!r}; have {sorted(self.cameras)}")
        return cam

    def _check_time(self, timestamp, cam_id):
        t = float(timestamp)
        if not np.isfinite(t):
            raise ValueError(f"{type(self).__name__}: timestamp must be finite, got {timestamp!r}")
        st = self._state.get(cam_id)
        if st is not None and t <= st.timestamp:
            raise ValueError(f"{type(self).__name__}: camera {cam_id} timestamp {t:.9f} is not after "
                             f"the previous one {st.timestamp:.9f}")
        return t

    def _stereo_inputs(self, timestamp, img0, img1, cam_id0, cam_id1):
        """``(t, c0, c1, im0, im1)`` of a stereo pair: distinct camera ids, a timestamp after
        both cameras' last one, both images validated and equalized."""
        c0, c1 = int(cam_id0), int(cam_id1)
        if c0 == c1:
            raise ValueError(f"{type(self).__name__}.feed_stereo: the two camera ids must differ, got {c0}")
        t = self._check_time(timestamp, c0)
        self._check_time(timestamp, c1)
        return t, c0, c1, self._preprocess(img0, c0), self._preprocess(img1, c1)

    def _preprocess(self, img, cam_id):
        """Validate the image (2-D uint8, or BGR converted) and equalize its histogram."""
        img = np.asarray(img)
        if img.ndim == 3 and img.shape[2] in (3, 4):
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
        if img.ndim != 2 or img.dtype != np.uint8:
            raise ValueError(f"{type(self).__name__}: camera {cam_id} image must be 2-D uint8 "
                             f"(or BGR), got {img.dtype} {img.shape}")
        cam = self._camera(cam_id)
        if img.shape != (cam.height, cam.width):
            raise ValueError(f"{type(self).__name__}: camera {cam_id} image is {img.shape[1]}x{img.shape[0]}, "
                             f"its calibration says {cam.width}x{cam.height}")
        mask = self._mask(cam_id)
        if mask is not None and mask.shape != img.shape:
            raise ValueError(f"{type(self).__name__}: mask of camera {cam_id} is {mask.shape[1]}x{mask.shape[0]}, "
                             f"image is {img.shape[1]}x{img.shape[0]}")
        method = self.options.histogram_method
        if method == "HISTOGRAM":
            return cv2.equalizeHist(img)
        if method == "CLAHE":
            return self._clahe.apply(img)
        return np.ascontiguousarray(img)

    def _new_ids(self, n):
        ids = np.arange(self._next_id, self._next_id + n, dtype=np.int64)
        self._next_id += int(n)
        return ids

    def _undistort(self, cam_id, uv):
        """``(uv_norm (N,2), valid (N,) bool)``; invalid rows (NaN from the model) flagged."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        if uv.shape[0] == 0:
            return np.zeros((0, 2)), np.zeros(0, dtype=bool)
        uvn = np.asarray(self._camera(cam_id).undistort(uv), dtype=np.float64).reshape(-1, 2)
        return uvn, np.isfinite(uvn).all(axis=1)

    def _make_anchor_refiner(self, half):
        """The ``track_anchor_px`` refiner (:mod:`.klt_anchor`) with ``2 half + 1`` pixel
        templates, or None when the key is 0 (off, OpenVINS)."""
        o = self.options
        if float(o.track_anchor_px) <= 0.0:
            return None
        return AnchorRefiner(half, float(o.track_anchor_px), float(o.track_anchor_max_err))

    def _refine_to_anchor(self, cam_id, img, ids, uv, uvn):
        """Points of tracks ``ids`` aligned to their first-frame patches: ``(uv, uvn, ok)``, the
        moved points undistorted again; ``ok`` false where the alignment failed or the refined
        point left the image or the camera model (rows without a template come back as given)."""
        uv_r, ok = self._anchor.refine(cam_id, img, ids, uv)
        uvn = uvn.copy()
        moved = np.flatnonzero(ok & np.any(uv_r != uv, axis=1))
        if moved.size:
            uvn_m, valid = self._undistort(cam_id, uv_r[moved])
            uvn[moved] = uvn_m
            ok[moved[~valid]] = False
        ok &= self._in_image(cam_id, uv_r)
        return uv_r, uvn, ok

    def _in_image(self, cam_id, uv, border=0.0):
        cam = self._camera(cam_id)
        return ((uv[:, 0] >= border) & (uv[:, 1] >= border) & (uv[:, 0] <= cam.width - 1 - border)
                & (uv[:, 1] <= cam.height - 1 - border) & np.isfinite(uv).all(axis=1))

    def _ransac_inliers(self, uvn0, uvn1, cam_id0, cam_id1, scale=1.0):
        """Epipolar RANSAC (fundamental matrix on normalized coordinates, threshold
        ``scale * ransac_px`` pixels). Fewer than 10 points cannot be verified: all rejected."""
        n = uvn0.shape[0]
        if n < _MIN_RANSAC_POINTS:
            return np.zeros(n, dtype=bool)
        c0, c1 = self._camera(cam_id0), self._camera(cam_id1)
        focal = max(c0.fx, c0.fy, c1.fx, c1.fy)
        p0 = np.ascontiguousarray(uvn0, dtype=np.float64)
        p1 = np.ascontiguousarray(uvn1, dtype=np.float64)
        F, inl = cv2.findFundamentalMat(p0, p1, cv2.FM_RANSAC, scale * self.ransac_px / focal, 0.999)
        if inl is None or F is None:
            return np.zeros(n, dtype=bool)
        return inl.reshape(-1).astype(bool)

    def _publish(self, timestamp, per_cam):
        """Store ``{cam_id: (ids, uv, uv_norm)}`` as the last observations (and the database)."""
        self._last_obs = {}
        for cam_id, (ids, uv, uvn) in per_cam.items():
            self._last_obs[cam_id] = (np.asarray(ids, np.int64), np.asarray(uv, np.float64),
                                      np.asarray(uvn, np.float64))
            if self.database is not None and ids.shape[0]:
                self.database.update_features(timestamp, cam_id, ids, uv, uvn)
