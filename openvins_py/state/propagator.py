"""IMU propagation of the state mean and covariance (discrete / RK4 / analytical, FEJ)."""
import logging
import math
import warnings
from collections import namedtuple

import numpy as np

from ..utils.sensor_calib import ImuNoises
from . import kernels
from .options import INTEGRATION_METHODS
from .state_helper import StateHelper

log = logging.getLogger("openvins_py")

ImuData = namedtuple("ImuData", ["t", "wm", "am"])
ImuData.__doc__ = "IMU readings: times (N,), gyroscope (N,3) and accelerometer (N,3)."


def _interp(t_a, t_b, x_a, x_b, t):
    lam = (t - t_a) / (t_b - t_a)
    return (1.0 - lam) * x_a + lam * x_b


def select_imu_readings(imu_data, t0, t1, warn=True):
    """Readings to integrate over ``[t0, t1]``: those strictly inside, plus the readings
    linearly interpolated at ``t0`` and ``t1`` (zero-order hold with a warning where the
    buffer does not cover the interval). Returns :class:`ImuData` with ``t[0] = t0`` and
    ``t[-1] = t1`` and strictly increasing times (steps below 1e-12 s are dropped)."""
    ts, wm, am = (np.asarray(a, dtype=np.float64) for a in imu_data)
    if ts.shape[0] == 0:
        raise ValueError(f"select_imu_readings: no IMU data to propagate from {t0} to {t1}")
    if not t1 > t0:
        raise ValueError(f"select_imu_readings: need t1 > t0, got t0={t0}, t1={t1}")

    def value_at(t):
        j = int(np.searchsorted(ts, t, side="left"))
        if j < ts.shape[0] and ts[j] == t:
            return wm[j], am[j]
        if j == 0 or j == ts.shape[0]:
            k = 0 if j == 0 else ts.shape[0] - 1
            if warn:
                warnings.warn(f"select_imu_readings: IMU buffer [{ts[0]:.6f}, {ts[-1]:.6f}] does "
                              f"not cover t={t:.6f} (interval [{t0:.6f}, {t1:.6f}]); holding "
                              "the nearest reading", RuntimeWarning, stacklevel=3)
            return wm[k], am[k]
        return (_interp(ts[j - 1], ts[j], wm[j - 1], wm[j], t),
                _interp(ts[j - 1], ts[j], am[j - 1], am[j], t))

    lo = int(np.searchsorted(ts, t0, side="right"))
    hi = int(np.searchsorted(ts, t1, side="left"))
    w0, a0 = value_at(t0)
    w1, a1 = value_at(t1)
    t_sel = np.concatenate([[t0], ts[lo:hi], [t1]])
    w_sel = np.vstack([w0[None], wm[lo:hi], w1[None]])
    a_sel = np.vstack([a0[None], am[lo:hi], a1[None]])
    if np.all(np.diff(t_sel) >= 1e-12):  # the usual case: nothing to drop
        return ImuData(t_sel, np.ascontiguousarray(w_sel), np.ascontiguousarray(a_sel))
    keep = [0]
    for i in range(1, t_sel.shape[0]):
        if t_sel[i] - t_sel[keep[-1]] >= 1e-12:
            keep.append(i)
        elif i == t_sel.shape[0] - 1 and len(keep) > 1:
            keep[-1] = i  # keep the exact end time
    if len(keep) < 2:
        raise ValueError(f"select_imu_readings: interval [{t0}, {t1}] is too short")
    return ImuData(np.ascontiguousarray(t_sel[keep]), np.ascontiguousarray(w_sel[keep]),
                   np.ascontiguousarray(a_sel[keep]))


# Readings further apart than this many periods of the IMU update_rate are a gap: propagated
# through with inflated noise up to imu_max_gap seconds, an error beyond.
IMU_GAP_PERIODS = 5.0
IMU_MAX_GAP = 0.5
# Readings on each side of a gap whose spread sets the inflated noise [s].
GAP_NOISE_SPAN = 0.5


def _trend_spread(t, x):
    """Largest per-axis std of ``x (N,3)`` about its least-squares line in ``t`` (0 if N < 3)."""
    if t.shape[0] < 3:
        return 0.0
    A = np.column_stack([np.ones_like(t), t - t.mean()])
    coef, *_ = np.linalg.lstsq(A, x, rcond=None)
    return float(np.max(np.std(x - A @ coef, axis=0)))


class ImuGapError(ValueError):
    """Missing IMU data inside a propagation interval (longer than ``imu_max_gap``)."""


class ImuEndedError(ValueError):
    """The IMU data ends before the time to propagate to (not a gap: the IMU stopped)."""


class Propagator:
    """Propagates the IMU state and covariance with buffered IMU readings.

    ``integration`` is one of ``discrete``, ``rk4``, ``analytical``. With ``do_fej`` the
    transition is linearized at the first estimates (the previous propagated q, p, v).
    ``state.timestamp`` is on the camera clock; the IMU clock time of the state is
    ``state.timestamp + last_prop_time_offset``.
    """

    def __init__(self, noises=None, gravity_mag=9.81, integration="rk4", do_fej=True,
                 imu_max_gap=IMU_MAX_GAP):
        if not (np.isfinite(imu_max_gap) and imu_max_gap >= 0):
            raise ValueError(f"Propagator: imu_max_gap must be >= 0, got {imu_max_gap}")
        self.imu_max_gap = float(imu_max_gap)
        self.gaps = []  # (t_start, length) of the gaps propagated through
        self.noises = noises if noises is not None else ImuNoises()
        if integration not in INTEGRATION_METHODS:
            raise ValueError(f"Propagator: integration {integration!r} not in {INTEGRATION_METHODS}")
        if not (np.isfinite(gravity_mag) and gravity_mag > 0):
            raise ValueError(f"Propagator: gravity_mag must be positive, got {gravity_mag}")
        self.gravity_mag = float(gravity_mag)
        self.integration = integration
        self.method_code = kernels.METHOD_CODES[integration]
        self.do_fej = bool(do_fej)
        self.last_prop_time_offset = None
        self._cap = 1024
        self._t = np.empty(self._cap)
        self._w = np.empty((self._cap, 3))
        self._a = np.empty((self._cap, 3))
        self._start = 0
        self._end = 0

    # ------------------------------------------------------------------ buffer
    @property
    def noise_vector(self):
        n = self.noises
        return np.array([n.sigma_w, n.sigma_a, n.sigma_wb, n.sigma_ab], dtype=np.float64)

    @property
    def imu_data(self):
        """Buffered readings as :class:`ImuData` (views, do not modify)."""
        s, e = self._start, self._end
        return ImuData(self._t[s:e], self._w[s:e], self._a[s:e])

    def _reserve(self, extra):
        count = self._end - self._start
        if self._end + extra <= self._cap:
            return
        cap = max(self._cap, 2 * (count + extra))
        t, w, a = np.empty(cap), np.empty((cap, 3)), np.empty((cap, 3))
        t[:count] = self._t[self._start:self._end]
        w[:count] = self._w[self._start:self._end]
        a[:count] = self._a[self._start:self._end]
        self._t, self._w, self._a, self._cap = t, w, a, cap
        self._start, self._end = 0, count

    def feed_imu(self, t, wm, am, oldest_time=-1.0):
        """Append one reading; drop readings older than ``oldest_time - 0.1`` s."""
        try:
            t = float(t)
            w0, w1, w2 = wm
            a0, a1, a2 = am
            w0, w1, w2, a0, a1, a2 = float(w0), float(w1), float(w2), float(a0), float(a1), float(a2)
        except (TypeError, ValueError):  # not 3 + 3 scalars: the batch path reports it
            self.feed_imu_batch(np.array([t], dtype=np.float64), np.reshape(wm, (1, 3)),
                                np.reshape(am, (1, 3)), oldest_time)
            return
        # Same checks and result as feed_imu_batch, without building arrays per reading.
        isfinite = math.isfinite
        if not (isfinite(t) and isfinite(w0) and isfinite(w1) and isfinite(w2)
                and isfinite(a0) and isfinite(a1) and isfinite(a2)):
            raise ValueError(f"feed_imu: non-finite IMU reading at t={t!r}")
        e = self._end
        if e > self._start and t <= self._t[e - 1]:
            raise ValueError(f"feed_imu: non-increasing IMU time t={t!r} (previous "
                             f"{float(self._t[e - 1])!r})")
        if e + 1 > self._cap:
            self._reserve(1)
            e = self._end
        self._t[e] = t
        w = self._w[e]
        w[0] = w0
        w[1] = w1
        w[2] = w2
        a = self._a[e]
        a[0] = a0
        a[1] = a1
        a[2] = a2
        self._end = e + 1
        if oldest_time is not None and oldest_time > 0 and self._t[self._start] < oldest_time - 0.1:
            s = self._start + int(np.searchsorted(self._t[self._start:self._end],
                                                  oldest_time - 0.1, side="left"))
            self._start = min(s, self._end)

    def feed_imu_batch(self, ts, wms, ams, oldest_time=-1.0):
        """Append readings (times strictly increasing and after the buffered ones)."""
        ts = np.asarray(ts, dtype=np.float64).reshape(-1)
        wms = np.asarray(wms, dtype=np.float64).reshape(-1, 3)
        ams = np.asarray(ams, dtype=np.float64).reshape(-1, 3)
        if wms.shape[0] != ts.shape[0] or ams.shape[0] != ts.shape[0]:
            raise ValueError(f"feed_imu: {ts.shape[0]} times but {wms.shape[0]} gyro and "
                             f"{ams.shape[0]} accel readings")
        bad = ~(np.isfinite(ts) & np.all(np.isfinite(wms), axis=1) & np.all(np.isfinite(ams), axis=1))
        if np.any(bad):
            raise ValueError(f"feed_imu: non-finite IMU reading at t={float(ts[np.argmax(bad)])!r}")
        prev = np.concatenate([[self._t[self._end - 1]] if self._end > self._start else [-np.inf],
                               ts[:-1]])
        nonincr = ts <= prev
        if np.any(nonincr):
            k = int(np.argmax(nonincr))
            raise ValueError(f"feed_imu: non-increasing IMU time t={float(ts[k])!r} (previous "
                             f"{float(prev[k])!r})")
        self._reserve(ts.shape[0])
        e = self._end
        self._t[e:e + ts.shape[0]] = ts
        self._w[e:e + ts.shape[0]] = wms
        self._a[e:e + ts.shape[0]] = ams
        self._end += ts.shape[0]
        if oldest_time is not None and oldest_time > 0:
            s = self._start + int(np.searchsorted(self._t[self._start:self._end],
                                                  oldest_time - 0.1, side="left"))
            self._start = min(s, self._end)

    select_imu_readings = staticmethod(select_imu_readings)

    # ------------------------------------------------------------------ propagation
    def _interval(self, state, timestamp):
        t_off_old = (self.last_prop_time_offset if self.last_prop_time_offset is not None
                     else float(state.calib_dt_CAMtoIMU.value[0]))
        t_off_new = float(state.calib_dt_CAMtoIMU.value[0])
        if timestamp == state.timestamp:
            raise ValueError(f"propagate: state is already at time {timestamp}")
        if timestamp < state.timestamp:
            raise ValueError(f"propagate: cannot propagate backwards from {state.timestamp} "
                             f"to {timestamp}")
        return state.timestamp + t_off_old, timestamp + t_off_new, t_off_new

    def _gap_limit(self, ts):
        rate = float(self.noises.update_rate)
        if rate > 0:
            return IMU_GAP_PERIODS / rate
        return IMU_GAP_PERIODS * float(np.median(np.diff(ts))) if ts.shape[0] > 2 else np.inf

    def _check_ended(self, t_end):
        """Raise :class:`ImuEndedError` when the buffer ends before ``t_end`` by more than
        ``IMU_GAP_PERIODS`` periods (the IMU stopped: not a gap)."""
        buf = self._t[self._start:self._end]
        if buf.shape[0] and t_end - buf[-1] > self._gap_limit(buf):
            raise ImuEndedError(f"propagate: the IMU data ends at t={buf[-1]:.6f}, "
                                f"{t_end - buf[-1]:.4f} s before the time to propagate to "
                                f"(t={t_end:.6f}): the IMU stopped early")

    def _check_gaps(self, ts):
        """The steps of ``ts`` longer than ``IMU_GAP_PERIODS`` periods of the Kalibr
        ``update_rate``, as a list of indices ``k`` (gap between ``ts[k]`` and ``ts[k+1]``).
        Raises :class:`ImuGapError` for a gap longer than ``imu_max_gap``."""
        if ts.shape[0] < 2:
            return []
        limit = self._gap_limit(ts)
        d = np.diff(ts)
        gaps = np.flatnonzero(d > limit)
        if gaps.size == 0:
            return []
        for k in gaps.tolist():
            a, b = self._buffer_gap(ts, k)
            if b - a > self.imu_max_gap:
                raise ImuGapError(f"propagate: IMU gap of {b - a:.4f} s between t={a:.6f} and "
                                  f"t={b:.6f} (longer than imu_max_gap {self.imu_max_gap:g} s; "
                                  f"IMU update_rate {float(self.noises.update_rate):g} Hz)")
        return gaps.tolist()

    def _buffer_gap(self, ts, k):
        """``(a, b)``: the buffered readings around the step ``ts[k] .. ts[k+1]`` (the whole
        gap, of which a propagation interval may cover a part)."""
        buf_t = self._t[self._start:self._end]
        j = int(np.searchsorted(buf_t, ts[k + 1] - 1e-9))
        j = min(max(j, 1), buf_t.shape[0] - 1)
        return float(buf_t[j - 1]), float(buf_t[j])

    def _gap_noise(self, state, ts, gaps):
        """Inflate the IMU covariance for the gaps ``gaps`` of ``ts`` (one WARNING per gap).

        A gap seen for the first time (the buffer holds the reading after it: frames wait for
        it) gets its whole noise at once, whatever part of it this interval covers, so the
        updates between the intervals across it see the inflated covariance already. Over a
        gap of length ``T`` the unmeasured angular rate and acceleration are modelled as
        white noise of intensity ``s^2 T`` (``s``: the spread about a straight line, largest
        std per axis, of the readings within ``GAP_NOISE_SPAN`` s around the gap: what the
        linear interpolation across the gap misses), so that the velocity std grows
        to ``s_a T``: ``sigma_th = s_w T`` and ``[p, v]`` per axis with covariance
        ``s_a^2 [[T^4/3, T^3/2], [T^3/2, T^2]]`` (full rank: the interpolation error inside the
        gap is not a constant offset; PSD blocks are added, ``P`` stays PSD)."""
        buf_t = self._t[self._start:self._end]
        i0 = state.imu.id
        for k in gaps:
            a, b = self._buffer_gap(ts, k)
            if any(abs(g[0] - a) < 1e-9 for g in self.gaps):
                continue
            T = b - a
            lo = int(np.searchsorted(buf_t, a - GAP_NOISE_SPAN))
            hi = int(np.searchsorted(buf_t, b + GAP_NOISE_SPAN, side="right"))
            t_near = buf_t[lo:hi]
            s_w = max(_trend_spread(t_near, self._w[self._start + lo:self._start + hi]),
                      10 * self.noises.sigma_w)
            s_a = max(_trend_spread(t_near, self._a[self._start + lo:self._start + hi]),
                      10 * self.noises.sigma_a)
            C = state.Cov
            C[i0:i0 + 3, i0:i0 + 3] += (s_w * T) ** 2 * np.eye(3)
            pv = s_a ** 2 * np.array([[T ** 4 / 3, T ** 3 / 2], [T ** 3 / 2, T ** 2]])
            for r, rr in ((0, 3), (1, 6)):
                for c, cc in ((0, 3), (1, 6)):
                    C[i0 + rr:i0 + rr + 3, i0 + cc:i0 + cc + 3] += pv[r, c] * np.eye(3)
            log.warning("IMU gap of %.4f s from t=%.6f (IMU clock): propagated through with "
                        "inflated noise (orientation +%.4f rad, velocity +%.3f m/s, position "
                        "+%.3f m std; imu_max_gap %g s)", T, a, s_w * T, s_a * T,
                        s_a * T * T / np.sqrt(3.0), self.imu_max_gap)
            self.gaps.append((a, T))

    def gap_summary(self):
        """``{"imu_gaps": count, "imu_gap_max_s": longest}`` of the gaps propagated through."""
        return {"imu_gaps": len(self.gaps),
                "imu_gap_max_s": max((T for _, T in self.gaps), default=0.0)}

    def propagate(self, state, timestamp):
        """Propagate the state (mean and covariance) to camera-clock time ``timestamp``
        without cloning. Returns the bias-corrected angular velocity at the end."""
        t0, t1, t_off_new = self._interval(state, timestamp)
        if not t1 > t0:
            raise ValueError(f"propagate: IMU-clock interval [{t0}, {t1}] is empty (time "
                             "offset change larger than the frame interval)")
        self._check_ended(t1)
        data = select_imu_readings(self.imu_data, t0, t1)
        gaps = self._check_gaps(data.t)
        imu = state.imu
        if state.use_imu_intrinsics:
            x_new, Phi, Qd = self._propagate_intrinsics(state, data)
            kernels.apply_block_propagation(state.Cov, imu.id, Phi, Qd)
        else:
            x_new, Phi, Qd = kernels.propagate_imu_interval(
                imu.value, imu.fej, data.t, data.wm, data.am, self.gravity_mag, self.method_code,
                self.do_fej, self.noise_vector)
            kernels.apply_imu_propagation(state.Cov, imu.id, Phi, Qd)
        if gaps:
            self._gap_noise(state, data.t, gaps)
        imu.set_value(x_new)
        imu.set_fej(x_new)
        state.timestamp = float(timestamp)
        self.last_prop_time_offset = t_off_new
        StateHelper.check_covariance(state, f"IMU propagation to t={timestamp:.6f}")
        return self.corrected_gyro(state, data.wm[-1], data.am[-1])

    @staticmethod
    def corrected_gyro(state, wm, am):
        """The angular velocity of the IMU frame for the readings ``wm``, ``am`` with the current
        biases (and IMU intrinsics: ``R_GYROtoIMU D_w (w_m - T_g a_I - b_g)``)."""
        imu = state.imu
        if not state.use_imu_intrinsics:
            return wm - imu.bias_g()
        intr = state.imu_intrinsics()
        a_I = intr.R_ACCtoIMU() @ intr.Da() @ (am - imu.bias_a())
        return intr.R_GYROtoIMU() @ intr.Dw() @ (wm - intr.Tg() @ a_I - imu.bias_g())

    def _propagate_intrinsics(self, state, data, check_layout=True):
        """``(x_new, Phi (15 x 15+n), Qd)`` of the interval with the readings through the IMU
        intrinsics (n intrinsic error dofs right after the IMU in the covariance)."""
        imu = state.imu
        opt = state.options
        calib = bool(opt.do_calib_imu_intrinsics)
        g_sens = calib and bool(opt.do_calib_imu_g_sensitivity)
        if check_layout and calib:
            cur = imu.id + 15
            for var in state.imu_intrinsic_variables():
                if var.id != cur:
                    raise ValueError(f"propagate: the IMU intrinsics must follow the IMU in the "
                                     f"covariance ({state.variable_name(var)} at {var.id}, expected {cur})")
                cur += var.size
        return kernels.propagate_imu_interval_intrinsics(
            imu.value, imu.fej, data.t, data.wm, data.am, self.gravity_mag, self.method_code,
            self.do_fej, self.noise_vector, kernels.IMU_MODEL_KALIBR if state.imu_model == "kalibr"
            else kernels.IMU_MODEL_RPNG, state.calib_imu_dw.value, state.calib_imu_da.value,
            state.calib_imu_tg.value, state.calib_imu_GYROtoIMU.value, state.calib_imu_ACCtoIMU.value,
            calib, g_sens)

    def propagate_and_clone(self, state, timestamp):
        """Propagate to camera time ``timestamp`` (IMU time ``timestamp + t_d``) and add the
        stochastic clone ``clones_IMU[timestamp]``."""
        last_w = self.propagate(state, timestamp)
        StateHelper.augment_clone(state, last_w)
        return last_w

    def fast_state_propagate(self, state, timestamp):
        """Predict the IMU at camera-clock ``timestamp`` without changing the state.

        Returns ``(state_plus, cov)``: ``state_plus = [q_GtoI (4), p_IinG (3), v_IinG (3),
        w (3)]`` with ``w`` the bias-corrected angular velocity, and the 12x12 covariance of
        ``[dtheta, dp, dv, dw]`` (``dw = -dbg`` plus the gyro white noise of the last step).
        With IMU intrinsics the readings go through them (``dw = -R_w D_w dbg``, the white noise
        mapped the same way; the intrinsics' own uncertainty is propagated into ``dtheta, dp,
        dv`` but not added to ``dw``).
        """
        t0, t1, _ = self._interval(state, timestamp)
        imu = state.imu
        i0 = imu.id
        data = select_imu_readings(self.imu_data, t0, t1)
        if state.use_imu_intrinsics:
            x_new, Phi, Qd = self._propagate_intrinsics(state, data)
            m = Phi.shape[1]
            P = np.ascontiguousarray(state.Cov[i0:i0 + m, i0:i0 + m])
            kernels.apply_block_propagation(P, 0, Phi, Qd)
            P = np.ascontiguousarray(P[0:15, 0:15])
            intr = state.imu_intrinsics()
            a_I = intr.R_ACCtoIMU() @ intr.Da() @ (data.am[-1] - x_new[13:16])
            w = intr.R_GYROtoIMU() @ intr.Dw() @ (data.wm[-1] - intr.Tg() @ a_I - x_new[10:13])
            RwDw = intr.R_GYROtoIMU() @ intr.Dw()
        else:
            P = np.ascontiguousarray(state.Cov[i0:i0 + 15, i0:i0 + 15])
            x_new, Phi, Qd = kernels.propagate_imu_interval(
                imu.value, imu.fej, data.t, data.wm, data.am, self.gravity_mag, self.method_code,
                self.do_fej, self.noise_vector)
            kernels.apply_imu_propagation(P, 0, Phi, Qd)
            w = data.wm[-1] - x_new[10:13]
            RwDw = None
        state_plus = np.concatenate([x_new[0:10], w])
        J = np.zeros((12, 15))
        J[0:9, 0:9] = np.eye(9)
        J[9:12, 9:12] = -np.eye(3) if RwDw is None else -RwDw
        cov = J @ P @ J.T
        dt_last = data.t[-1] - data.t[-2] if data.t.shape[0] > 1 else 1.0 / max(self.noises.update_rate, 1.0)
        Qw = self.noises.sigma_w ** 2 / dt_last * (np.eye(3) if RwDw is None else RwDw @ RwDw.T)
        cov[9:12, 9:12] += Qw
        return state_plus, 0.5 * (cov + cov.T)
