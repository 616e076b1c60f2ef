"""VioManager: owns the state, the propagator, the feature database and the updaters.

Measurements come in through ``feed_measurement_imu`` and either
``feed_measurement_camera`` (images: the manager's own tracker, built from the config, tracks
them and hands over raw and normalized coordinates, undistorted once) or
``feed_measurement_simulation`` (tracks from the simulator, a recording or any front-end: raw
pixels per camera, undistorted here). ``get_state`` and ``predict`` serve control users.
"""
import logging
import re
import time

from dataclasses import dataclass

import cv2
import numpy as np

from ..feat.feature_database import FeatureDatabase
from ..init.inertial_initializer import TRACK_MARGIN, InertialInitializer
from ..state.propagator import Propagator
from ..state.state import State
from ..state.state_helper import StateHelper
from ..track import TrackAruco, make_tracker
from ..types import PoseJPL
from ..update.innovation_monitor import InnovationMonitor
from ..update.options import RobustOptions
from ..update.updater_msckf import UpdaterMSCKF
from ..update.updater_slam import UpdaterSLAM
from ..update.updater_zupt import UpdaterZeroVelocity
from ..utils.sensor_calib import IMU_MODEL_CODES
from ..utils.threads import limit_blas_threads

log = logging.getLogger("openvins_py")

TIMING_COMPONENTS = ("tracking", "propagation", "msckf_update", "slam_update", "slam_delayed",
                     "marginalization", "zupt")

# Initial IMU standard deviations when the run is started from the true state, as OpenVINS's
# simulation start: the error is zero, the prior is the one a real initializer would give.
GT_INIT_STD = {"ori": 0.017, "pos": 0.05, "vel": 0.01, "bg": 0.02, "ba": 0.02}

# Clones the window must hold before zero-velocity updates are tried.
ZUPT_MIN_CLONES = 3

# IMU kept before initialization beyond init_window_time [s]; the "waiting" log interval [s].
INIT_IMU_MARGIN = 0.5
INIT_LOG_PERIOD = 1.0
# A dynamic init also puts its clones (with the joint covariance) into the state. Off by
# default (as OpenVINS, which keeps only the IMU): on udel_gore seed 1 it gave the same ATE
# (0.062 m) but NEES pos/ori 5.3/11.5 against 1.75/2.15 with the IMU alone.
INIT_WITH_CLONES = False
INIT_INFLATE_CLONES = True


@dataclass
class VioStateSnapshot:
    """What :meth:`VioManager.get_state` returns (copies; IMU clock, JPL ``q_GtoI``)."""
    timestamp: float          # IMU-clock time of the estimate [s]
    q_GtoI: np.ndarray        # (4,) JPL quaternion, global to IMU (= Hamilton IMU-in-global xyzw)
    p_IinG: np.ndarray        # (3,) position [m]
    v_IinG: np.ndarray        # (3,) velocity [m/s]
    bg: np.ndarray            # (3,) gyro bias [rad/s]
    ba: np.ndarray            # (3,) accel bias [m/s^2]
    covariance: np.ndarray    # (15, 15) of [dtheta, dp, dv, dbg, dba]
    initialized: bool


@dataclass
class VioPrediction:
    """What :meth:`VioManager.predict` returns: the IMU state propagated to ``timestamp``."""
    timestamp: float          # IMU-clock time [s]
    q_GtoI: np.ndarray        # (4,)
    p_IinG: np.ndarray        # (3,)
    v_IinG: np.ndarray        # (3,)
    w_IinI: np.ndarray        # (3,) bias-corrected angular velocity [rad/s]
    covariance: np.ndarray    # (12, 12) of [dtheta, dp, dv, dw]


class VioManager:
    def __init__(self, options):
        self.options = options
        limit_blas_threads()
        self.state = State(options.state, options.cameras, options.calib_camimu_dt,
                           options.imu_intrinsics)
        self.propagator = Propagator(options.imu_noises, options.gravity_mag,
                                     options.state.integration, options.state.do_fej,
                                     options.state.imu_max_gap)
        self.featdb = FeatureDatabase()
        # ArUco tag corners (ids 4 * tag + corner) have their own database, as in OpenVINS:
        # they never enter the MSCKF and become SLAM landmarks that stay in the state.
        self.use_aruco = bool(options.tracker.use_aruco)
        self.featdb_aruco = FeatureDatabase()
        robust = getattr(options, "robust", None) or RobustOptions()
        self.monitor = InnovationMonitor(robust)
        self.updater_msckf = UpdaterMSCKF(options.msckf, options.featinit, robust, self.monitor)
        self.updater_slam = UpdaterSLAM(options.slam, options.featinit, options.aruco,
                                        options.tracker.use_aruco)
        self.startup_time = None  # first clone time: SLAM features wait dt_slam_delay after it
        # ZUPT shares the propagator's IMU buffer; last_zupt: the last image was a ZUPT
        self.updater_zupt = (UpdaterZeroVelocity(options.zupt, options.imu_noises,
                                                 options.gravity_mag, self.propagator)
                             if options.zupt.try_zupt else None)
        self.last_zupt = False
        self._last_tracks = {}    # cam_id -> the previous frame's tracks (frozen-camera check)
        self._frozen_since = {}
        self.frozen_frames = 0
        self.is_initialized = False
        self.last_timing = {}
        self.frames_processed = 0
        self.last_imu_time = -np.inf
        # initializers (used when the run is not started from the true state)
        self.initializer = InertialInitializer(options.init)
        self.init_result = None  # the InitResult the filter started from
        # callable(InitResult) -> InitResult applied before the hand-over (runs.py's "oracle"
        # start swaps in the true state there); None: the initializer's result as it is
        self.handover_hook = None
        self.init_with_clones = INIT_WITH_CLONES
        self._init_log = ("", -np.inf)
        self._init_image_times = []  # camera times of the images seen while waiting
        self._tracker = None  # built from options.tracker on the first camera image
        self._tracker_aruco = None  # TrackAruco, with use_aruco

    # ------------------------------------------------------------------ initialization
    def initialize_with_gt(self, imu_state):
        """Start from a known IMU state ``[t, q_GtoI(4), p, v, bg, ba]`` (17 values, IMU time)."""
        imu_state = np.asarray(imu_state, dtype=np.float64)
        if imu_state.shape != (17,):
            raise ValueError(f"initialize_with_gt expects 17 values, got {imu_state.shape}")
        st = self.state
        st.imu.set_value(imu_state[1:17])
        st.imu.set_fej(imu_state[1:17])
        # The state time is in the camera clock; the IMU time is state time + t_d.
        st.timestamp = imu_state[0] - st.calib_dt_CAMtoIMU.value[0]
        P = np.zeros((15, 15))
        for i, key in enumerate(("ori", "pos", "vel", "bg", "ba")):
            P[3 * i:3 * i + 3, 3 * i:3 * i + 3] = np.eye(3) * GT_INIT_STD[key] ** 2
        st.Cov[0:15, 0:15] = P
        st.Cov[0:15, 15:] = 0.0
        st.Cov[15:, 0:15] = 0.0
        self.is_initialized = True

    def try_to_initialize(self, t):
        """One initialization attempt at the image ``t`` (camera clock), with the buffered IMU
        and the tracks of the last ``init_window_time`` (older tracks are dropped). Logs why
        it waits (at INFO, once per second or when the reason changes). True when initialized."""
        st = self.state
        W = float(self.options.init.init_window_time)
        oldest = t - W - TRACK_MARGIN
        self.featdb.cleanup_measurements(oldest)
        self._init_image_times = [x for x in self._init_image_times if x > oldest] + [float(t)]
        data = self.propagator.imu_data
        imu = np.column_stack([data.t, data.wm, data.am])
        res = self.initializer.initialize(imu, self.featdb, t, float(st.calib_dt_CAMtoIMU.value[0]),
                                          wait_for_jerk=self.updater_zupt is None)
        if res is None:
            reason = self.initializer.reason
            kind = re.sub(r"[-+]?\d[\d.e+-]*", "#", reason)  # the reason without its numbers
            if kind != self._init_log[0] or t - self._init_log[1] >= INIT_LOG_PERIOD:
                log.info("initialization waiting at t=%.3f: %s", t, reason)
                self._init_log = (kind, t)
            return False
        if self.handover_hook is not None:
            res = self.handover_hook(res)
        self.initialize_from_result(res)
        v = np.linalg.norm(res.imu_state[7:10])
        log.info("initialized (%s) at t=%.3f (state time %.3f), |v| %.3f m/s, %d clone(s), "
                 "%.0f ms", res.method, t, st.timestamp, v, len(st.clones_IMU),
                 1e3 * res.timing.get("total", 0.0))
        return True

    def _image_time(self, t_cam):
        """``t_cam`` snapped to the exact time of an image seen while waiting (clone keys must
        equal the tracks' timestamps)."""
        times = self._init_image_times
        if times:
            k = int(np.argmin(np.abs(np.asarray(times) - t_cam)))
            if abs(times[k] - t_cam) < 1e-6:
                return times[k]
        return float(t_cam)

    def initialize_from_result(self, res):
        """Start the filter from an :class:`~openvins_py.init.InitResult` (IMU-clock times).

        The IMU value and first estimate are the result's; the state time is its camera time.
        A dynamic result with ``clone_covariance`` (and ``init_with_clones``) also puts its
        clones into the state, keyed by their camera times, with the joint covariance, so the
        tracks of the window update the filter right away; the track measurements at other
        times are dropped. Otherwise the covariance is the 15x15 IMU block and the tracks up
        to the state time are dropped (as OpenVINS)."""
        st = self.state
        if st.clones_IMU or st.features_SLAM:
            raise ValueError("initialize_from_result: the state already has clones or landmarks")
        if res.calibration is not None:
            self._set_calibration(res.calibration)
        dt = float(st.calib_dt_CAMtoIMU.value[0])
        st.imu.set_value(res.imu_state)
        st.imu.set_fej(res.imu_state)
        st.timestamp = self._image_time(res.timestamp - dt)
        i0 = st.imu.id
        st.Cov[i0:i0 + 15, :] = 0.0
        st.Cov[:, i0:i0 + 15] = 0.0
        st.Cov[i0:i0 + 15, i0:i0 + 15] = res.covariance
        clones = [k for k in res.clone_covariance_order if k[0] == "clone"]
        # (filter rows, result rows) of the joint blocks beyond the IMU: the clones put into the
        # state, the calibration variables the filter estimates
        f_idx, r_idx = [np.arange(i0, i0 + 15)], [np.arange(15)]
        if self.init_with_clones and res.clone_covariance is not None and clones:
            n = st.Cov.shape[0]
            P = np.zeros((n + 6 * len(clones), n + 6 * len(clones)))
            P[:n, :n] = st.Cov
            f_idx.append(np.arange(n, n + 6 * len(clones)))
            r_idx.append(np.arange(15, 15 + 6 * len(clones)))
            idx = np.concatenate(f_idx)
            P[np.ix_(idx, idx)] = self._inflated_joint_covariance(res, len(clones))[
                np.ix_(np.concatenate(r_idx), np.concatenate(r_idx))]
            st.Cov = 0.5 * (P + P.T)
            times = []
            for k, (_, t_imu) in enumerate(clones):
                q, p = res.clones[t_imu]
                pose = PoseJPL()
                pose.set_value(np.concatenate([q, p]))
                pose.set_fej(np.concatenate([q, p]))
                pose.set_local_id(n + 6 * k)
                st.variables.append(pose)
                t_c = self._image_time(t_imu - dt)
                st.clones_IMU[t_c] = pose
                times.append(t_c)
            # the initializer's own tracks were used already: using them again would count
            # their information twice (the others are new to the filter)
            for fid in res.features:
                self.featdb.get_feature(fid, remove=True)
            for feat in self.featdb.get_internal_data().values():
                feat.clean_old_measurements(times)
            self.featdb.cleanup_measurements(-np.inf)  # drops the emptied features
        else:
            self.featdb.cleanup_measurements(st.timestamp)
        if res.calibration is not None and res.clone_covariance is not None:
            self._set_calibration_covariance(res, f_idx, r_idx)
        StateHelper.check_covariance(st, f"initialization ({res.method})")
        self.init_result = res
        self.is_initialized = True

    def _set_calibration(self, cal):
        """Take the initializer's refined calibration (``InitResult.calibration``) as the value
        and first estimate of the camera extrinsics, intrinsics (and the camera models the
        front-end undistorts with) and the time offset."""
        st = self.state
        for cid, c in cal.get("cameras", {}).items():
            ext = np.concatenate([np.asarray(c["q_ItoC"], float), np.asarray(c["p_IinC"], float)])
            st.calib_IMUtoCAM[cid].set_value(ext)
            st.calib_IMUtoCAM[cid].set_fej(ext)
            calib8 = np.asarray(c["calib8"], dtype=np.float64)
            st.cam_intrinsics[cid].set_value(calib8)
            st.cam_intrinsics[cid].set_fej(calib8)
            st.cam_intrinsics_cameras[cid].set_value(calib8)
        if cal.get("timeoffset") is not None:
            dt = [float(cal["timeoffset"])]
            st.calib_dt_CAMtoIMU.set_value(dt)
            st.calib_dt_CAMtoIMU.set_fej(dt)
            self.propagator.last_prop_time_offset = dt[0]

    def _set_calibration_covariance(self, res, f_idx, r_idx):
        """The refined calibration's covariance, jointly with the IMU (and the clones put into
        the state), for the calibration variables the filter estimates (``calib_cam_*``); the
        others keep the refined value as a fixed calibration."""
        st = self.state
        sl = res.covariance_slices()
        var_of = {"timeoffset": lambda c: st.calib_dt_CAMtoIMU,
                  "extrinsics": lambda c: st.calib_IMUtoCAM[c],
                  "intrinsics": lambda c: st.cam_intrinsics[c]}
        f_idx, r_idx = list(f_idx), list(r_idx)
        n_cal = 0
        for key, s in sl.items():
            if key[0] not in var_of:
                continue
            var = var_of[key[0]](key[1])
            if var.id < 0:
                continue
            ids = np.arange(var.id, var.id + var.size)
            st.Cov[ids, :] = 0.0
            st.Cov[:, ids] = 0.0
            f_idx.append(ids)
            r_idx.append(np.arange(s.start, s.stop))
            n_cal += 1
        if n_cal == 0:
            return  # no calibration variable in the filter
        P = (self._inflated_joint_covariance(res, len(res.clones)) if self.init_with_clones
             else np.array(res.clone_covariance, dtype=np.float64))
        f = np.concatenate(f_idx)
        r = np.concatenate(r_idx)
        st.Cov[np.ix_(f, f)] = P[np.ix_(r, r)]
        st.Cov = 0.5 * (st.Cov + st.Cov.T)

    def _inflated_joint_covariance(self, res, n_clones):
        """The initializer's joint [IMU, clones] covariance with the IMU blocks inflated (as
        ``res.covariance``) and, with ``INIT_INFLATE_CLONES``, every clone orientation block
        ``P_ii`` raised to ``init_dyn_inflation_ori * P_ii`` by adding ``(k - 1) P_ii``: an
        addition of independent blocks can only grow the covariance (a ``D P D`` scaling
        shrinks it in some directions, which made the filter overconfident)."""
        P = np.array(res.clone_covariance, dtype=np.float64)
        if INIT_INFLATE_CLONES:
            k = float(self.options.init.init_dyn_inflation_ori)
            for c in range(n_clones):
                b = slice(15 + 6 * c, 18 + 6 * c)
                P[b, b] *= k
        return P

    def init_anchor(self):
        """``(t_imu, q_GtoI, p_IinG)`` of the state whose yaw and position the initializer
        fixed (the oldest clone of a dynamic init, the static init state), or None when the
        filter was started from the true state. Errors against the truth are taken after
        moving the truth so that this state's yaw and position match (the 4 unobservable
        dofs)."""
        return None if self.init_result is None else self.init_result.gauge_anchor()

    # ------------------------------------------------------------------ measurements
    def _imu_keep_after(self, t):
        """Oldest IMU time still needed when the newest reading is at ``t``."""
        if self.state.clones_IMU:
            return self.state.margtimestep()
        if not self.is_initialized:  # the initializers need the last window only
            return t - self.options.init.init_window_time - INIT_IMU_MARGIN
        return -1

    def feed_measurement_imu(self, t, w, a):
        self.propagator.feed_imu(t, w, a, self._imu_keep_after(t))
        self.last_imu_time = t

    def feed_measurement_imu_batch(self, ts, ws, accs):
        """Feed several IMU readings at once: ``ts`` (N,), ``ws`` (N,3), ``accs`` (N,3), times
        increasing. Same buffer as :meth:`feed_measurement_imu` per reading (the pruning
        limit only grows with time, so the last reading's limit gives the same result)."""
        ts = np.asarray(ts, dtype=np.float64).reshape(-1)
        if ts.shape[0] == 0:
            return
        t = float(ts[-1])
        self.propagator.feed_imu_batch(ts, ws, accs, self._imu_keep_after(t))
        self.last_imu_time = t

    def feed_measurement_simulation(self, t, cam_ids, feats):
        """Feed one synchronized image time ``t`` (camera clock).

        ``feats[i]`` holds camera ``cam_ids[i]``'s tracks as an ``(N, 3)`` array or a list of
        ``(feature_id, u, v)`` in raw pixels (undistorted here with the current intrinsics). Returns
        True when the state is now at this image (an output for it is valid); False while not initialized or for an image not newer than
        the state (skipped).
        """
        if self.use_aruco:
            raise ValueError("use_aruco: ArUco tags need images (feed_measurement_camera); "
                             "feature tracks cannot carry them")
        t0 = time.perf_counter()
        obs = {}
        for cam_id, fl in zip(cam_ids, feats):
            arr = np.asarray(fl, dtype=np.float64).reshape(-1, 3)
            if arr.shape[0] == 0:
                continue
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"non-finite track values at t={t:.9f} for camera {cam_id}")
            if self._repeats_last_frame(t, cam_id, arr):
                continue
            ids = arr[:, 0].astype(np.int64)
            uv = np.ascontiguousarray(arr[:, 1:3])
            uv_norm = self.state.cam_intrinsics_cameras[cam_id].undistort(uv)
            ok = np.all(np.isfinite(uv_norm), axis=1)
            obs[cam_id] = (ids[ok], uv[ok], uv_norm[ok])
        return self._feed_observations(t, obs, t0)

    # ------------------------------------------------------------------ camera API
    @property
    def tracker(self):
        """The visual front-end (``make_tracker`` of ``options.tracker``: KLT or ORB) on the
        filter's camera models, so intrinsics calibrated online reach it (as in OpenVINS).
        Built on first use."""
        if self._tracker is None:
            self._tracker = make_tracker(self.state.cam_intrinsics_cameras, self.options.tracker)
        return self._tracker

    @property
    def tracker_aruco(self):
        """The ArUco tag detector (:class:`~openvins_py.track.TrackAruco`) with ``use_aruco``,
        else None. Built on first use."""
        if self._tracker_aruco is None and self.use_aruco:
            self._tracker_aruco = TrackAruco(self.state.cam_intrinsics_cameras, self.options.tracker)
        return self._tracker_aruco

    def feed_measurement_camera(self, timestamp, images, masks=None):
        """Track one synchronized set of images and update the filter (OpenVINS's
        ``feed_measurement_camera``).

        ``timestamp``: camera-clock time [s] (IMU time = camera time + ``calib_camimu_dt``);
        the IMU readings up to it must have been fed. ``images``: ``{cam_id: uint8 image}``
        (grayscale; BGR is converted) at the calibration's resolution. ``masks``: optional
        ``{cam_id: uint8 image}``, pixels > 127 where no feature may be extracted (added to the
        config's ``mask*`` images). With ``use_stereo`` and two images the pair is tracked as
        stereo, else each camera alone. With ``downsample_cameras`` the images (and masks)
        are halved here. The frame's tracking time is ``last_timing["tracking"]``.
        Returns True when the filter was updated (False while it waits to initialize).
        """
        t0 = time.perf_counter()
        t = float(timestamp)
        if not images:
            raise ValueError(f"feed_measurement_camera: no image at t={t:.9f}")
        ncam = len(self.state.cam_intrinsics_cameras)
        for c in images:
            if not 0 <= int(c) < ncam:
                raise ValueError(f"feed_measurement_camera: camera id {c} at t={t:.9f}, the "
                                 f"config has cameras 0..{ncam - 1}")
        if self.options.tracker.downsample_cameras:
            images = {c: cv2.pyrDown(im) for c, im in images.items()}
            if masks:
                masks = {c: cv2.pyrDown(np.asarray(m, dtype=np.uint8)) for c, m in masks.items()}
        stereo = bool(self.options.use_stereo) and len(images) == 2
        tracker = self.tracker
        tracker.feed(t, images, masks, stereo=stereo)
        if self.use_aruco:  # OpenVINS runs both trackers on the same images
            aruco = self.tracker_aruco
            aruco.feed(t, images, masks, stereo=False)
            for cam_id, (ids, uv, uv_norm) in aruco.last_observations().items():
                if ids.shape[0]:
                    self.featdb_aruco.update_features(t, cam_id, ids, uv, uv_norm)
        return self._feed_observations(t, tracker.last_observations(), t0)

    def get_state(self):
        """A copy of the current IMU estimate (:class:`VioStateSnapshot`, IMU clock)."""
        st = self.state
        i0 = st.imu.id
        x = np.array(st.imu.value, dtype=np.float64)
        return VioStateSnapshot(float(self.imu_time()), x[0:4], x[4:7], x[7:10], x[10:13],
                                x[13:16], np.array(st.Cov[i0:i0 + 15, i0:i0 + 15]),
                                bool(self.is_initialized))

    def predict(self, t):
        """IMU-rate odometry: the IMU state propagated from the last update to the IMU-clock
        time ``t`` with the buffered readings (OpenVINS's ``fast_state_propagate``), without
        changing the filter. Returns a :class:`VioPrediction`, or None before initialization
        or when ``t`` is not after the state time."""
        if not self.is_initialized:
            return None
        st = self.state
        t_cam = float(t) - float(st.calib_dt_CAMtoIMU.value[0])
        if t_cam <= st.timestamp:
            return None
        x, cov = self.propagator.fast_state_propagate(st, t_cam)
        return VioPrediction(float(t), x[0:4], x[4:7], x[7:10], x[10:13], cov)

    def _feed_observations(self, t, obs, t0):
        """Insert one image time's ``{cam_id: (ids, uv, uv_norm)}`` into the feature database
        (one bulk call per camera), then initialize or propagate and update. ``t0``: the
        perf_counter at which the frame's front-end work began (its 'tracking' time)."""
        for cam_id, (ids, uv, uv_norm) in obs.items():
            if ids.shape[0]:
                self.featdb.update_features(t, cam_id, ids, uv, uv_norm)
        timing = {"tracking": time.perf_counter() - t0}
        if not self.is_initialized:
            t0 = time.perf_counter()
            ok = self.try_to_initialize(t)
            timing["initialization"] = time.perf_counter() - t0
            if not ok:  # tags seen while waiting: keep the last window only
                self.featdb_aruco.cleanup_measurements(
                    t - self.options.init.init_window_time - INIT_IMU_MARGIN)
            if not ok or self.state.timestamp >= t - 1e-6:
                # a dynamic init is at this image already: it is the first output
                self.last_timing = timing
                return ok
        processed = self._propagate_and_update(t, timing) is not False
        self.last_timing = timing
        return processed

    def _repeats_last_frame(self, t, cam_id, arr):
        """True when camera ``cam_id``'s tracks ``arr`` are exactly those of its previous frame
        (a frozen driver re-sending one image: real pixel positions never repeat to the last
        bit): the frame's tracks are skipped, with one WARNING per frozen stretch."""
        prev = self._last_tracks.get(cam_id)
        self._last_tracks[cam_id] = arr
        same = prev is not None and prev.shape == arr.shape and np.array_equal(prev, arr)
        if same:
            if cam_id not in self._frozen_since:
                self._frozen_since[cam_id] = t
                log.warning("camera %d: the frame at t=%.6f repeats the previous one exactly "
                            "(frozen camera?); its tracks are skipped until the images change",
                            cam_id, t)
            self.frozen_frames += 1
        elif cam_id in self._frozen_since:
            log.warning("camera %d: images change again at t=%.6f (frozen for %.3f s)", cam_id, t,
                        t - self._frozen_since.pop(cam_id))
        return same

    # ------------------------------------------------------------------ core step
    def _propagate_and_update(self, t, timing):
        st = self.state
        self.last_zupt = False
        if t <= st.timestamp + 1e-6:
            if abs(t - st.timestamp) <= 1e-6 and not st.clones_IMU:
                log.debug("first image at the initial state time %.6f: nothing to propagate", t)
                return
            log.warning("image at %.6f is not newer than the state (%.6f); skipped", t, st.timestamp)
            return False  # the state is not at this image's time: nothing to output for it
        if self.updater_zupt is not None and len(st.clones_IMU) >= ZUPT_MIN_CLONES:
            # At rest: propagated without a clone and updated; no feature update this image.
            t0 = time.perf_counter()
            self.last_zupt = self.updater_zupt.try_update(st, t, self.featdb)
            timing["zupt"] = time.perf_counter() - t0
            if self.last_zupt:
                return
        t0 = time.perf_counter()
        self.propagator.propagate_and_clone(st, t)
        timing["propagation"] = time.perf_counter() - t0

        if len(st.clones_IMU) < min(st.options.max_clone_size, 5):
            return

        # SLAM landmarks not tracked into this image (or failing updates) leave the state.
        t0 = time.perf_counter()
        if self.startup_time is None:
            self.startup_time = st.margtimestep()
        slam = st.features_SLAM
        feats_slam_update = self._slam_tracks()
        self.updater_slam.marginalize_lost(st)
        feats_slam_update = [f for f in feats_slam_update if f.featid in slam]
        # ArUco corners seen now and not yet in the state are initialized (as OpenVINS: no
        # dt_slam_delay, no max_slam_features limit).
        feats_aruco_new = [f for f in self.featdb_aruco.features_containing(st.timestamp, False, True)
                           if f.featid not in slam] if self.use_aruco else []
        t_slam = time.perf_counter() - t0

        t0 = time.perf_counter()
        feats_lost = [f for f in self.featdb.features_not_containing_newer(st.timestamp, False, True)
                      if f.featid not in slam]
        feats_marg = []
        if len(st.clones_IMU) > st.options.max_clone_size:
            feats_marg = self.featdb.features_containing(st.margtimestep(), False, True)
        lost_ids = {f.featid for f in feats_lost}
        feats_marg = [f for f in feats_marg if f.featid not in lost_ids and f.featid not in slam]
        feats_marg, feats_slam_new = self._select_new_slam(feats_marg)
        feats = feats_lost + feats_marg
        # Longest tracks carry the most information: use those first.
        feats.sort(key=lambda f: f.num_measurements(), reverse=True)
        # The updater flags the features it is given (used or failed) for deletion. The ones
        # beyond max_msckf_in_update stay in the database, as in OpenVINS: a lost track is
        # offered again with the next image, a track reaching the oldest clone loses that
        # measurement with the marginalization and is offered again while it spans the window.
        use = feats[:st.options.max_msckf_in_update]
        self.updater_msckf.update(st, use)
        timing["msckf_update"] = time.perf_counter() - t0

        # SLAM: update the landmarks in batches, then initialize the new ones.
        t0 = time.perf_counter()
        batch = max(1, st.options.max_slam_in_update)
        for i in range(0, len(feats_slam_update), batch):
            self.updater_slam.update(st, feats_slam_update[i:i + batch])
            self.monitor.observe_counts(self.updater_slam.last_stats)
        timing["slam_update"] = t_slam + time.perf_counter() - t0
        t0 = time.perf_counter()
        self.updater_slam.delayed_init(st, feats_aruco_new + feats_slam_new)
        timing["slam_delayed"] = time.perf_counter() - t0
        self.featdb.cleanup()
        self._aruco_cleanup()

        t0 = time.perf_counter()
        if len(st.clones_IMU) > st.options.max_clone_size:
            self.updater_slam.change_anchors(st)
            self.featdb.cleanup_measurements(st.margtimestep())
            self.featdb_aruco.cleanup_measurements(st.margtimestep())
            StateHelper.marginalize_old_clone(st)
        timing["marginalization"] = time.perf_counter() - t0
        self.frames_processed += 1

    def _aruco_cleanup(self):
        """After the SLAM steps: the measurements of tag corners in the state were used (the
        next update takes the new ones only); a corner not initialized yet keeps its
        measurements and is tried again with the next image (a longer baseline)."""
        slam = self.state.features_SLAM
        for f in self.featdb_aruco.get_internal_data().values():
            f.to_delete = f.featid in slam
        self.featdb_aruco.cleanup()

    # ------------------------------------------------------------------ SLAM selection
    def _slam_tracks(self):
        """Feature-database entries of the SLAM landmarks tracked into the newest image; flags
        ``should_marg`` on the lost landmarks and on those that failed updates twice. ArUco
        corners come from their own database and are never flagged (they stay)."""
        st = self.state
        tracked = []
        for fid, lm in st.features_SLAM.items():
            aruco = StateHelper.is_aruco_feature(st, fid, self.use_aruco)
            f = (self.featdb_aruco if aruco else self.featdb).get_feature(fid)
            if f is not None and f.newest_timestamp() >= st.timestamp:
                tracked.append(f)
            elif not aruco:
                lm.should_marg = True
            if lm.update_fail_count > 1:
                lm.should_marg = True
        return tracked

    def _select_new_slam(self, feats_marg):
        """Split ``feats_marg`` into (MSCKF features, new SLAM features): tracks spanning the
        whole window become SLAM landmarks while there is room, after ``dt_slam_delay``."""
        st = self.state
        max_slam = st.options.max_slam_features
        n_aruco = sum(1 for fid in st.features_SLAM
                      if StateHelper.is_aruco_feature(st, fid, self.use_aruco))
        room = max_slam - (len(st.features_SLAM) - n_aruco)  # tags do not take natural room
        if (max_slam <= 0 or room <= 0 or self.startup_time is None
                or st.timestamp - self.startup_time < self.options.dt_slam_delay):
            return feats_marg, []
        n_max = st.options.max_clone_size
        maxtracks = [f for f in feats_marg if f.max_track_length() > n_max]
        if not maxtracks:
            return feats_marg, []
        maxtracks.sort(key=lambda f: f.featid)
        new = maxtracks[-room:]
        new_ids = {f.featid for f in new}
        return [f for f in feats_marg if f.featid not in new_ids], new

    # ------------------------------------------------------------------ outputs
    def fault_summary(self):
        """The innovation monitor's and the robust gating's counts (run summary)."""
        out = self.monitor.summary()
        out.update({f"msckf_{k}": v for k, v in self.updater_msckf.totals.items()})
        out.update(self.propagator.gap_summary())
        out["frozen_frames"] = self.frozen_frames
        return out

    def imu_time(self):
        return self.state.timestamp + self.state.calib_dt_CAMtoIMU.value[0]

    def full_state_row(self):
        """Values of one ``state_estimate.txt`` row after the timestamp."""
        st = self.state
        vals = [st.imu.value, st.calib_dt_CAMtoIMU.value, [len(st.cam_intrinsics)]]
        for c in sorted(st.cam_intrinsics):
            vals += [st.cam_intrinsics[c].value, st.calib_IMUtoCAM[c].value]
        vals += [[IMU_MODEL_CODES[st.imu_model]], st.calib_imu_dw.value, st.calib_imu_da.value,
                 st.calib_imu_tg.value, st.calib_imu_GYROtoIMU.value, st.calib_imu_ACCtoIMU.value]
        return np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in vals])

    def full_std_row(self):
        """Standard deviations in the order of ``state_std.txt`` (0 where not estimated)."""
        st = self.state
        sd = np.sqrt(np.maximum(np.diag(st.Cov), 0.0))  # one gather for all variables
        std = lambda var: sd[var.id:var.id + var.size] if var.id >= 0 else np.zeros(var.size)
        vals = [std(st.imu), std(st.calib_dt_CAMtoIMU), [len(st.cam_intrinsics)]]
        for c in sorted(st.cam_intrinsics):
            vals += [std(st.cam_intrinsics[c]), std(st.calib_IMUtoCAM[c])]
        vals += [[IMU_MODEL_CODES[st.imu_model]], std(st.calib_imu_dw), std(st.calib_imu_da),
                 std(st.calib_imu_tg), std(st.calib_imu_GYROtoIMU), std(st.calib_imu_ACCtoIMU)]
        return np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in vals])
