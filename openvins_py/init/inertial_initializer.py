"""Choice between the static and the dynamic initializer (OpenVINS's InertialInitializer).

The filter keeps the IMU readings and the feature tracks while it is not initialized and asks
:meth:`InertialInitializer.initialize` at every image. The choice:

- ``init_dyn_use`` false: the static initializer, its IMU excitation test decides (still, then a
  jerk; with ``wait_for_jerk`` false a still window is enough, as when zero-velocity updates
  follow). The image disparity is not used: on simulated tracks with 1 px noise the mean
  disparity of a resting camera is ~1.8 px (Rayleigh mean of ``sqrt(2)`` px), above the usual
  ``init_max_disparity`` of 1.5 px, so it would call every resting platform "moving".
- ``init_dyn_use`` true, as OpenVINS: the mean feature disparity of the older half window and of
  the whole window (``init_max_disparity``) tell "still", "jerk" (still, then moving) or
  "moving"; still/jerk go to the static initializer, moving to the dynamic one. With
  ``init_max_disparity <= 0`` (or too few tracks to judge) the dynamic initializer is tried
  first and the static one when the dynamic one finds too little rotation.

``reason`` always says why the last call did not initialize.
"""
import numpy as np

from ..feat.feature_helper import compute_disparity
from .dynamic_init import DynamicInitializer
from .static_init import StaticInitializer

# Fewest features with two measurements in the window to judge the disparity (OpenVINS: 15).
MIN_DISPARITY_FEATURES = 15
# Tracks older than the window by more than this are dropped while waiting [s] (OpenVINS 0.1).
TRACK_MARGIN = 0.10


def window_tracks(featdb, oldest_time):
    """Feature tracks at or after ``oldest_time`` in the layout of
    :meth:`DynamicInitializer.initialize`: ``{id: {cam: (t, uv_raw, uv_norm)}}``."""
    out = {}
    for fid, feat in featdb.get_internal_data().items():
        per_cam = {}
        for cam_id, ts in feat.timestamps.items():
            i0 = int(np.searchsorted(ts, oldest_time, side="left"))
            if len(ts) - i0 < 2:
                continue
            per_cam[cam_id] = (ts[i0:], feat.uvs[cam_id][i0:], feat.uvs_norm[cam_id][i0:])
        if per_cam:
            out[fid] = per_cam
    return out


class InertialInitializer:
    """Static or dynamic initialization from buffered IMU and the feature database.

    ``options``: :class:`~openvins_py.init.options.InitializerOptions` (with the cameras,
    noises and gravity copied in). ``static`` / ``dynamic`` are the two initializers
    (``dynamic`` is None without ``init_dyn_use``); ``method`` names the one tried last.
    """

    def __init__(self, options):
        self.options = options
        self.static = StaticInitializer(options)
        self.dynamic = DynamicInitializer(options) if options.init_dyn_use else None
        self.reason = ""
        self.method = ""
        self.last_disparity = (float("nan"), float("nan"))

    def initialize(self, imu_data, featdb, t_cam, time_offset, wait_for_jerk=True):
        """Try to initialize at the image ``t_cam`` (camera clock; ``t_imu = t_cam +
        time_offset``). ``imu_data``: (N,7) ``[t, w, a]`` buffered readings (IMU clock);
        ``featdb``: the tracks so far. Returns an :class:`~openvins_py.init.InitResult`
        (times on the IMU clock) or None with ``reason`` set."""
        opt = self.options
        W = float(opt.init_window_time)
        imu = np.asarray(imu_data, dtype=np.float64)
        have = imu[-1, 0] - imu[0, 0] if imu.shape[0] >= 2 else 0.0
        if have < W:
            self.method = ""
            self.reason = f"waiting for IMU: {have:.2f} s of the {W:.2f} s window"
            return None
        if self.dynamic is None:
            return self._static(imu, wait_for_jerk)
        moving_old = moving_new = None
        if opt.init_max_disparity > 0:
            oldest = t_cam - W - TRACK_MARGIN
            d_old, n_old = compute_disparity(featdb, t_cam - 0.5 * W, oldest)
            d_all, n_all = compute_disparity(featdb, t_cam, oldest)
            self.last_disparity = (d_old, d_all)
            if min(n_old, n_all) >= MIN_DISPARITY_FEATURES:
                moving_old = d_old > opt.init_max_disparity
                moving_new = d_all > opt.init_max_disparity
        if moving_old is not None:
            has_jerk = (not moving_old) and moving_new
            is_still = (not moving_old) and (not moving_new)
            if (has_jerk and wait_for_jerk) or (is_still and not wait_for_jerk):
                return self._static(imu, wait_for_jerk)
            if is_still:
                self.method = ""
                self.reason = (f"platform still (disparity {self.last_disparity[0]:.2f}, "
                               f"{self.last_disparity[1]:.2f} px <= init_max_disparity "
                               f"{opt.init_max_disparity:.2f} px): waiting for a jerk")
                return None
            return self._dynamic(imu, featdb, t_cam, time_offset)
        res = self._dynamic(imu, featdb, t_cam, time_offset)
        if res is None and "not enough rotation" in self.reason:
            why_dyn = self.reason
            res = self._static(imu, wait_for_jerk)
            if res is None:
                self.reason = f"dynamic: {why_dyn}; static: {self.reason}"
        return res

    def _static(self, imu, wait_for_jerk):
        self.method = "static"
        res = self.static.initialize(imu, wait_for_jerk=wait_for_jerk)
        self.reason = "" if res is not None else f"static initializer: {self.static.reason}"
        return res

    def _dynamic(self, imu, featdb, t_cam, time_offset):
        self.method = "dynamic"
        feats = window_tracks(featdb, t_cam - float(self.options.init_window_time) - TRACK_MARGIN)
        res = self.dynamic.initialize(imu, feats, time_offset=time_offset)
        self.reason = "" if res is not None else f"dynamic initializer: {self.dynamic.reason}"
        return res
