"""Zero-velocity update (seed: "Zero Velocity Update").

Before each new image, the IMU readings since the last state time are tested against the
synthetic measurement "true acceleration = 0 and true angular rate = 0" with a chi2 test,
plus a check on the estimated speed and (optionally) on the image disparity. When the platform
is found at rest, the state is propagated to the image time without a clone and updated with

- the synthetic measurement itself (rows ``[w, a]`` per IMU interval, whitened, noise
  ``zupt_noise_multiplier * I``), which observes roll/pitch and both biases, and
- a zero-velocity constraint ``v_IinG = 0`` with std ``velocity_sigma`` (beyond OpenVINS,
  whose synthetic measurement only says "constant velocity"; it is applied only behind the
  speed check ``|v_IinG| < zupt_max_velocity`` and the velocity chi2 test below).

Update modes (config key ``zupt_mode``):

- ``ekf``: a plain EKF update of the whole state. The stationary stretch informs the
  velocity, both biases and roll/pitch (through gravity), and through their correlations the
  position and the clone poses, as any other measurement does. The mean is not propagated
  while at rest (the stationary motion model: only the bias covariance grows), so the pose
  moves only by these corrections, mostly at the first image of a stop.
- ``hold_position`` (default): as ``ekf`` (velocity, biases, tilt and the clone poses
  updated), but the current IMU position is a Schmidt consider state: it is held while at rest (its
  cross-covariances are corrected), so the estimate cannot drift while stationary.
- ``hold``: the pose (IMU position and clone poses) is held while at rest: those states are
  Schmidt consider states of the ZUPT update (see :class:`UpdaterZeroVelocity`). The estimate
  does not move at all while stationary, but the poses learn nothing from the rest.
- ``ekf_deferred``: the ``ekf`` update (same gain, same covariance), but the IMU position's
  share of each correction is summed aside while at rest and added at the first image in
  motion. No rest measurement depends on the position and the stationary model does not
  integrate it, so the other states' updates are those of ``ekf`` exactly and, once moving,
  so is the position: the estimate of ``ekf`` with the position held while stationary.

Detection: besides the seed's chi2 test of the synthetic IMU measurement and the speed check,
the zero-velocity hypothesis itself is tested, ``v^T (P_vv + velocity_sigma^2 I)^-1 v`` against
the 3-dof chi2 threshold: a platform creeping at constant velocity (the IMU sees no motion)
whose speed the filter knows better than it is fast is not frozen.

The caller then skips the clone and the feature update for that image; the image's feature
measurements are removed from the feature database (they have no clone to refer to).
"""
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..feat.feature_helper import compute_disparity
from ..state import kernels as prop_kernels
from ..state.propagator import Propagator, ImuData, select_imu_readings
from ..state.state_helper import StateHelper
from ..utils.quat_ops import quat_2_rot
from ..utils.sensor_calib import ImuNoises
from . import kernels
from .chi2 import chi2_table, chi2_threshold
from .options import ZUPT_MODES, ZuptOptions

# Velocity constraint std [m/s] while detected stationary (see module docstring).
DEFAULT_VELOCITY_SIGMA = 1e-3
# Hysteresis: once at rest, the next image stays at rest up to this chi2 percentile (instead
# of the 95th), so that 1 in 20 images at rest is not taken for motion; the start of real
# motion gives chi2 values orders of magnitude above either threshold.
REST_CONTINUE_PERCENTILE = 0.9999
chi2_table(REST_CONTINUE_PERCENTILE)  # the shared table, filled at import
# Onset: right after motion, an image whose window still holds the end of the deceleration can
# be at rest over its trailing part; these trailing fractions of the window are tested (longest
# first) so that the ZUPT starts at the first image at rest instead of one image later.
ONSET_TAIL_FRACTIONS = (0.75, 0.5, 0.25)
ONSET_MIN_READINGS = 8


def _rest_threshold(dof):
    return chi2_threshold(dof, REST_CONTINUE_PERCENTILE)


@dataclass
class ZuptDecision:
    """What :meth:`UpdaterZeroVelocity.try_update` found for one image (for logs/benchmarks).

    ``imu_passed``: chi2 test of the synthetic measurement passed (False when the IMU test is
    off, i.e. ``zupt_chi2_multipler == 0``); ``velocity_passed``: ``|v_IinG| <
    zupt_max_velocity`` and (with the velocity test) ``velocity_chi2 < velocity_chi2_limit``;
    ``disparity_passed``: mean disparity below ``zupt_max_disparity`` with enough features (False when the disparity test is off). ``stationary`` =
    ``(imu_passed or disparity_passed) and velocity_passed`` (and not disabled by
    ``zupt_only_at_beginning``).
    """
    timestamp: float = float("nan")
    stationary: bool = False
    imu_passed: bool = False
    velocity_passed: bool = False
    disparity_passed: bool = False
    chi2: float = float("nan")
    chi2_limit: float = float("nan")
    speed: float = float("nan")
    velocity_chi2: float = float("nan")  # v^T (P_vv + velocity_sigma^2 I)^-1 v (3 dof)
    velocity_chi2_limit: float = float("nan")
    disparity: float = float("nan")
    num_disparity_features: int = 0
    skipped: str = ""  # reason the test was not run ("" when it ran)
    onset: bool = False  # at rest over a trailing part of the window only (first rest image)


# Former name of feat.feature_helper.compute_disparity(featdb, timestamp): the disparity of the
# frame at ``timestamp`` against the previous frame kept in the database
# (stationary frames are removed, so slow motion accumulates until it fails the test).
mean_last_disparity = compute_disparity


class UpdaterZeroVelocity:
    """Detects rest from the IMU (and optionally the images) and applies the ZUPT.

    ``UpdaterZeroVelocity(zupt_options, imu_noises, gravity_mag, propagator=None,
    velocity_sigma=DEFAULT_VELOCITY_SIGMA)``.

    IMU readings: with ``propagator`` given, its buffer is used and its ``propagate`` moves the
    state forward (:meth:`feed_imu` then does nothing: the readings reach the buffer through the
    propagator). Without it an own :class:`Propagator` (RK4, FEJ) is made and fed by
    :meth:`feed_imu`. ``velocity_sigma=None`` leaves out the zero-velocity constraint (plain
    seed/OpenVINS measurement).

    ``propagation``: ``"static"`` (default, as OpenVINS: pose and velocity kept, bias covariance
    grows) or ``"imu"`` (full IMU propagation). ``onset``: at the first image after motion, also
    test the trailing part of the window (the stop happened inside it), so the ZUPT starts at
    the first image at rest. ``consider``: ``"auto"`` (default) follows ``zupt_mode``
    (``ekf``: ``None``, ``hold_position``: ``"position"``, ``hold``: ``"poses"``);
    ``"poses"`` makes the IMU position and all clone poses Schmidt consider states of the ZUPT updates, i.e. the pose estimate is held while
    at rest (tilt, biases and velocity are still updated, covariances stay consistent);
    ``"position"`` holds the IMU position only; ``None`` is the plain EKF update.
    ``velocity_test``: also test ``v = 0`` against the velocity covariance (3-dof chi2, times
    ``zupt_chi2_multipler``; skipped when that is 0).
    Figures of both modes on udel_gore_zupt: ``benchmarks/acceptance_zupt.py`` and
    ``docs/zupt_and_init.md``.
    """

    MIN_DISPARITY_FEATURES = 20  # as OpenVINS: fewer tracked features cannot show rest

    def __init__(self, zupt_options=None, imu_noises=None, gravity_mag=9.81, propagator=None,
                 velocity_sigma=DEFAULT_VELOCITY_SIGMA, propagation="static", onset=True,
                 consider="auto", velocity_test=True):
        self.options = zupt_options if zupt_options is not None else ZuptOptions()
        self.noises = imu_noises if imu_noises is not None else ImuNoises()
        o = self.options
        for key in ("zupt_chi2_multipler", "zupt_max_disparity"):
            if not (np.isfinite(getattr(o, key)) and getattr(o, key) >= 0):
                raise ValueError(f"UpdaterZeroVelocity: ZuptOptions.{key} must be >= 0, got "
                                 f"{getattr(o, key)!r}")
        for key in ("zupt_max_velocity", "zupt_noise_multiplier"):
            if not (np.isfinite(getattr(o, key)) and getattr(o, key) > 0):
                raise ValueError(f"UpdaterZeroVelocity: ZuptOptions.{key} must be > 0, got "
                                 f"{getattr(o, key)!r}")
        if o.zupt_chi2_multipler == 0 and o.zupt_max_disparity == 0:
            raise ValueError("UpdaterZeroVelocity: zupt_chi2_multipler and zupt_max_disparity "
                             "are both 0, so no detector is enabled")
        if velocity_sigma is not None and not (np.isfinite(velocity_sigma) and velocity_sigma > 0):
            raise ValueError(f"UpdaterZeroVelocity: velocity_sigma must be > 0 or None, got "
                             f"{velocity_sigma!r}")
        if propagation not in ("imu", "static"):
            raise ValueError(f"UpdaterZeroVelocity: propagation must be 'imu' or 'static', got "
                             f"{propagation!r}")
        mode = getattr(o, "zupt_mode", "hold_position")
        if mode not in ZUPT_MODES:
            raise ValueError(f"UpdaterZeroVelocity: ZuptOptions.zupt_mode must be one of "
                             f"{ZUPT_MODES}, got {mode!r}")
        if consider == "auto":
            consider = {"ekf": None, "hold_position": "position", "hold": "poses",
                        "ekf_deferred": None}[mode]
        if consider not in (None, "position", "poses"):
            raise ValueError(f"UpdaterZeroVelocity: consider must be 'auto', None, 'position' "
                             f"or 'poses', got {consider!r}")
        self.velocity_sigma = velocity_sigma
        self.propagation = propagation
        self.onset = bool(onset)
        self.consider = consider
        # ekf_deferred: the IMU position's correction summed while at rest (see module doc)
        self.defer_position = mode == "ekf_deferred" and consider is None
        self.pending_position = np.zeros(3)
        self.velocity_test = bool(velocity_test)
        self.gravity = np.array([0.0, 0.0, float(gravity_mag)])
        self.own_buffer = propagator is None
        self.propagator = propagator if propagator is not None else Propagator(
            self.noises, gravity_mag, "rk4", True)
        self.has_moved = False      # for zupt_only_at_beginning
        self.was_at_rest = False    # the last tested image was at rest (hysteresis)
        self.last_decision = ZuptDecision()
        self.num_tried = 0
        self.num_accepted = 0

    # ------------------------------------------------------------------ input
    def feed_imu(self, t, w, a, oldest_time=-1.0):
        """Buffer one IMU reading (only when the updater owns its buffer)."""
        if self.own_buffer:
            self.propagator.feed_imu(t, w, a, oldest_time)

    # ------------------------------------------------------------------ measurement
    def _imu_window(self, state, timestamp):
        """IMU readings over [state time, image time] on the IMU clock (as the propagator)."""
        prop = self.propagator
        t_off_old = (prop.last_prop_time_offset if prop.last_prop_time_offset is not None
                     else float(state.calib_dt_CAMtoIMU.value[0]))
        t0 = state.timestamp + t_off_old
        t1 = timestamp + float(state.calib_dt_CAMtoIMU.value[0])
        if not t1 > t0:
            return None
        data = prop.imu_data
        if data.t.shape[0] == 0:
            return None
        return select_imu_readings(data, t0, t1, warn=False)

    def _measurement(self, state, data):
        """Whitened synthetic ``[w, a]`` rows: ``(res (m,), H (m, 9))``, columns
        ``[dtheta, b_g, b_a]``."""
        imu = state.imu
        return kernels.zupt_jacobian_kernel(
            np.ascontiguousarray(imu.Rot()), np.ascontiguousarray(imu.Rot_fej()),
            np.ascontiguousarray(imu.vel()), np.ascontiguousarray(imu.bias_g()),
            np.ascontiguousarray(imu.bias_a()), self.gravity, data.t, data.wm, data.am,
            self.noises.sigma_w, self.noises.sigma_a, False, False)

    def chi2_distance(self, state, data):
        """``res^T (H P H^T + c I)^-1 res`` of the synthetic measurement (``c`` = noise
        multiplier), with the bias random walk over the window added to ``P`` (the biases
        drift while the readings are taken). Returns ``(chi2, dof)``.

        Computed exactly from the Givens-compressed system: with ``H = Q1 R1``,
        ``chi2 = r1^T (R1 P R1^T + c I)^-1 r1 + (|res|^2 - |r1|^2) / c``.
        """
        imu = state.imu
        res, H = self._measurement(state, data)
        P = StateHelper.get_marginal_covariance(state, [imu.q(), imu.bg(), imu.ba()])
        return self._chi2(res, H, P, data)

    def velocity_chi2(self, v, P_vv):
        """``v^T (P_vv + velocity_sigma^2 I)^-1 v``: the zero-velocity hypothesis against the
        filter's velocity estimate (3 dof)."""
        S = np.array(P_vv, dtype=np.float64)
        if self.velocity_sigma is not None:
            S = S + self.velocity_sigma ** 2 * np.eye(3)
        v = np.asarray(v, dtype=np.float64)
        return float(v @ np.linalg.solve(S, v))

    def _velocity_gate(self, dec, v, P_vv):
        """Fill the velocity checks of ``dec`` (speed, and the chi2 test when enabled)."""
        o = self.options
        dec.speed = float(np.linalg.norm(v))
        dec.velocity_passed = dec.speed < o.zupt_max_velocity
        if self.velocity_test and o.zupt_chi2_multipler > 0:
            dec.velocity_chi2 = self.velocity_chi2(v, P_vv)
            dec.velocity_chi2_limit = o.zupt_chi2_multipler * (
                _rest_threshold(3) if self.was_at_rest else chi2_threshold(3))
            dec.velocity_passed &= dec.velocity_chi2 < dec.velocity_chi2_limit
        return dec.velocity_passed

    def _chi2(self, res, H, P, data):
        m = res.shape[0]
        c = float(self.options.zupt_noise_multiplier)
        P = P.copy()
        dt_sum = float(data.t[-1] - data.t[0])
        P[3:6, 3:6] += dt_sum * self.noises.sigma_wb ** 2 * np.eye(3)
        P[6:9, 6:9] += dt_sum * self.noises.sigma_ab ** 2 * np.eye(3)
        res_sq = float(res @ res)
        Hc, rc = kernels.measurement_compress_inplace(H, res)
        k = rc.shape[0]
        S = Hc @ P @ Hc.T + c * np.eye(k)
        chi2 = float(rc @ np.linalg.solve(S, rc)) + max(res_sq - float(rc @ rc), 0.0) / c
        return chi2, m

    def _onset_window(self, state, data):
        """At the first image after motion: the longest trailing part of the window (fractions
        :data:`ONSET_TAIL_FRACTIONS`, at least :data:`ONSET_MIN_READINGS` readings) over which
        the synthetic measurement passes the chi2 test at the state predicted to the image time,
        whose speed must pass the velocity check. Returns ``(tail ImuData, chi2, limit,
        predicted speed)`` or ``None``."""
        prop = self.propagator
        imu = state.imu
        x_new, Phi, Qd = prop_kernels.propagate_imu_interval(
            imu.value, imu.fej, data.t, data.wm, data.am, prop.gravity_mag, prop.method_code,
            prop.do_fej, prop.noise_vector)
        i0 = imu.id
        P15 = Phi @ state.Cov[i0:i0 + 15, i0:i0 + 15] @ Phi.T + Qd
        probe = ZuptDecision()
        if not self._velocity_gate(probe, x_new[7:10], P15[6:9, 6:9]):
            return None
        speed = probe.speed
        sel = np.r_[0:3, 9:15]
        P9 = P15[np.ix_(sel, sel)]
        R = np.ascontiguousarray(quat_2_rot(x_new[0:4]))
        t0, t1 = float(data.t[0]), float(data.t[-1])
        for frac in ONSET_TAIL_FRACTIONS:
            k = int(np.searchsorted(data.t, t1 - frac * (t1 - t0)))
            if data.t.shape[0] - k < ONSET_MIN_READINGS:
                continue
            tail = ImuData(np.ascontiguousarray(data.t[k:]), np.ascontiguousarray(data.wm[k:]),
                           np.ascontiguousarray(data.am[k:]))
            res, H = kernels.zupt_jacobian_kernel(
                R, R, np.ascontiguousarray(x_new[7:10]), np.ascontiguousarray(x_new[10:13]),
                np.ascontiguousarray(x_new[13:16]), self.gravity, tail.t, tail.wm, tail.am,
                self.noises.sigma_w, self.noises.sigma_a, False, False)
            chi2, dof = self._chi2(res, H, P9, tail)
            limit = self.options.zupt_chi2_multipler * chi2_threshold(dof)
            if chi2 < limit:
                return tail, chi2, limit, speed
        return None

    # ------------------------------------------------------------------ main entry
    def try_update(self, state, timestamp, featdb=None):
        """Test for rest over [state time, ``timestamp``] (camera clock); if at rest, propagate
        the state to ``timestamp`` without a clone, apply the ZUPT, drop the image's
        measurements from ``featdb`` and return True. Otherwise leave everything untouched
        (except, with ``ekf_deferred``, the position correction kept from the stationary
        stretch, now added) and return False. The outcome is kept in :attr:`last_decision`."""
        at_rest = self._try_update(state, timestamp, featdb)
        if not at_rest:
            self.release_deferred_position(state)
        return at_rest

    def release_deferred_position(self, state):
        """Add the position correction summed while at rest (``ekf_deferred``) to the state."""
        if not np.any(self.pending_position):
            return
        dx = np.zeros(state.Cov.shape[0])
        i = state.imu.p().id
        dx[i:i + 3] = self.pending_position
        self.pending_position = np.zeros(3)
        StateHelper._apply_correction(state, dx)

    def _try_update(self, state, timestamp, featdb):
        o = self.options
        timestamp = float(timestamp)
        dec = ZuptDecision(timestamp=timestamp)
        self.last_decision = dec
        if o.zupt_only_at_beginning and self.has_moved:
            dec.skipped = "moved since start (zupt_only_at_beginning)"
            return False
        if not timestamp > state.timestamp:
            dec.skipped = "image not newer than the state"
            return False
        data = self._imu_window(state, timestamp)
        if data is None or data.t.shape[0] < 2:
            dec.skipped = "no IMU readings in the window"
            return False
        self.num_tried += 1

        if o.zupt_chi2_multipler > 0:
            dec.chi2, dof = self.chi2_distance(state, data)
            dec.chi2_limit = o.zupt_chi2_multipler * (
                _rest_threshold(dof) if self.was_at_rest else chi2_threshold(dof))
            dec.imu_passed = dec.chi2 < dec.chi2_limit
        if o.zupt_max_disparity > 0 and featdb is not None:
            dec.disparity, dec.num_disparity_features = compute_disparity(featdb, timestamp)
            dec.disparity_passed = (dec.num_disparity_features > self.MIN_DISPARITY_FEATURES
                                    and dec.disparity < o.zupt_max_disparity)
        imu = state.imu
        self._velocity_gate(dec, imu.vel(), state.Cov[imu.v().id:imu.v().id + 3,
                                                      imu.v().id:imu.v().id + 3])
        onset = None
        if (self.onset and not self.was_at_rest and o.zupt_chi2_multipler > 0
                and not dec.imu_passed and not dec.disparity_passed):
            onset = self._onset_window(state, data)
            if onset is not None:
                data, dec.chi2, dec.chi2_limit, dec.speed = onset
                dec.imu_passed = dec.velocity_passed = dec.onset = True
        dec.stationary = (dec.imu_passed or dec.disparity_passed) and dec.velocity_passed
        self.was_at_rest = dec.stationary
        if not dec.stationary:
            self.has_moved = True
            return False

        if self.propagation == "imu" or onset is not None:
            # the onset window holds the end of the motion: always integrate it
            self.propagator.propagate(state, timestamp)
        else:
            self._propagate_at_rest(state, timestamp, float(data.t[-1] - data.t[0]))
        self._update_at_rest(state, data)
        if featdb is not None:
            featdb.cleanup_measurements_exact(timestamp)
        self.num_accepted += 1
        return True

    def _propagate_at_rest(self, state, timestamp, dt):
        """Stationary motion model: q, p, v unchanged, biases random walk over ``dt``."""
        imu = state.imu
        Q = np.zeros((6, 6))
        Q[0:3, 0:3] = dt * self.noises.sigma_wb ** 2 * np.eye(3)
        Q[3:6, 3:6] = dt * self.noises.sigma_ab ** 2 * np.eye(3)
        StateHelper.EKFPropagation(state, [imu.bg(), imu.ba()], [imu.bg(), imu.ba()],
                                   np.eye(6), Q)
        state.timestamp = float(timestamp)
        self.propagator.last_prop_time_offset = float(state.calib_dt_CAMtoIMU.value[0])

    def _update_at_rest(self, state, data):
        """EKF update with the synthetic measurement (re-linearized at the propagated state)
        and, if enabled, ``v_IinG = 0``; all rows whitened to noise ``c I`` and compressed."""
        imu = state.imu
        res_aw, H_aw = self._measurement(state, data)
        c = float(self.options.zupt_noise_multiplier)
        m_aw = res_aw.shape[0]
        with_v = self.velocity_sigma is not None
        m = m_aw + (3 if with_v else 0)
        H = np.zeros((m, 12))
        res = np.zeros(m)
        H[:m_aw, :9] = H_aw
        res[:m_aw] = res_aw
        if with_v:
            # v = 0 with std velocity_sigma, scaled so its noise is c I like the other rows
            w_v = np.sqrt(c) / self.velocity_sigma
            H[m_aw:, 9:12] = w_v * np.eye(3)
            res[m_aw:] = -w_v * imu.vel()
        Hc, rc = kernels.measurement_compress_inplace(H, res)
        Hc, rc = np.array(Hc), np.array(rc)
        order = [imu.q(), imu.bg(), imu.ba(), imu.v()]
        if self.consider is None and not self.defer_position:
            StateHelper.EKFUpdate(state, order, Hc, rc, c * np.eye(rc.shape[0]))
        else:
            self._schmidt_update(state, order, Hc, rc, c)

    def _consider_indices(self, state):
        imu = state.imu
        idx = [np.arange(imu.p().id, imu.p().id + 3)]
        if self.defer_position:
            return idx[0]
        if self.consider == "poses":
            idx += [np.arange(cl.id, cl.id + cl.size) for cl in state.clones_IMU.values()]
        return np.concatenate(idx)

    def _schmidt_update(self, state, H_order, H, res, c):
        """Schmidt ("consider") EKF update: the consider states (:attr:`consider`) keep their
        mean and covariance; their cross-covariances with the updated states are corrected
        (``P_ac -= K_a S K_a^T`` restricted), so the result stays consistent. With
        :attr:`defer_position` the plain EKF update, the IMU position's correction summed into
        :attr:`pending_position` instead of applied."""
        idx = np.concatenate([np.arange(v.id, v.id + v.size) for v in H_order])
        P = state.Cov
        M = P[:, idx] @ H.T
        S = H @ M[idx, :] + c * np.eye(res.shape[0])
        L = np.linalg.cholesky(0.5 * (S + S.T))
        W = scipy.linalg.solve_triangular(L, M.T, lower=True, check_finite=False).T
        z = scipy.linalg.solve_triangular(L, res, lower=True, check_finite=False)
        dx = W @ z
        cidx = self._consider_indices(state)
        Wc = W[cidx]
        P -= W @ W.T
        if self.defer_position:
            self.pending_position += dx[cidx]
        else:
            P[np.ix_(cidx, cidx)] += Wc @ Wc.T
        dx[cidx] = 0.0
        StateHelper.check_covariance(state, "ZUPT Schmidt update")
        StateHelper._apply_correction(state, dx)
