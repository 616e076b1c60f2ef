"""Innovation-consistency monitor: detects a filter drifting away from its measurements and
recovers it by inflating the covariance of the states that explain the drift.

A consistent filter's per-feature gate statistic ``chi2_f / dof_f`` (the Mahalanobis distance
of the feature's nullspace-projected residual, ``r^T (H P H^T + R)^-1 r``) has mean 1 and a
median a little below 1. After an unmodelled change (an accelerometer or gyroscope bias step,
a calibration or time-offset error) the state is wrong by more than its covariance says: the
distances of *most* features grow and the chi2 gate starts to reject good tracks, which cuts
the filter off from the measurements that could correct it (the baseline of issue 15: an
accelerometer step of 0.3 m/s^2 diverged to 4.6 m without a log line).

The monitor keeps the normalized distances of the last ``monitor_window`` updates (MSCKF, and
the SLAM gate when its updater reports them) and the rejection fraction. It judges on the
*median* normalized distance, which outlier tracks (a minority) do not move: an alarm is raised
when the median exceeds ``monitor_nis_threshold`` with at least ``monitor_min_features``
features in the window. On an alarm the caller gives it the stacked system of all the frame's
features (the rejected ones too, the reprojection outliers excluded) and the monitor

1. diagnoses: the correction ``dx = P H^T S^-1 r`` that system asks for, per state group, in
   units of the group's own standard deviation (``z_g = sqrt(dx_g^T P_gg^-1 dx_g / dim_g)``).
   The bias, calibration and time-offset groups in the state compete; the largest ``z`` names
   the likely cause (a calibration or time offset that is not estimated cannot be named; the
   warning then says the cause is unclear);
2. recovers: adds ``k dx_g dx_g^T + floor_g^2 I`` (``k = monitor_inflation``) to the diagonal
   block of the named group and of the IMU orientation and velocity, whose errors the fault
   built up, and ``floor_g^2 I`` to both biases (the diagnosis can be wrong in the first
   updates after a fault); adding PSD blocks keeps ``P`` PSD. An alarm soon after the previous
   one doubles the floors (up to 8x). The caller then re-gates the frame's features against
   the inflated covariance.

It logs one WARNING per alarm (time, median distance, rejection fraction, cause, inflation)
and keeps the counts for the run summary (:meth:`summary`). ``cooldown`` updates must pass
before the next alarm.

A second test (:meth:`observe_update_gain`) sums the corrections the updates apply to the
velocity and the biases over ``monitor_drift_window`` updates and over the last
``monitor_drift_short_window`` (a bias step the NIS does not show makes them one-signed), each
against the run's own level; its alarm recovers the same way. ``CONFIRM_UPDATES`` updates
after any alarm the bias the filter moved most (in units of its inflation floor) confirms or
changes the named cause (:meth:`_confirm`): at the alarm a gyroscope step looks like an
accelerometer one.
"""
import logging
from collections import deque

import numpy as np

from ..utils.sliding import SlidingOrder

log = logging.getLogger("openvins_py")

# Standard-deviation floors [unit of the state] added on recovery, per group.
INFLATION_FLOOR = {"accel bias": 0.2, "gyro bias": 0.01, "velocity": 0.1, "orientation": 0.01,
                   "camera extrinsics": 5e-3, "camera intrinsics": 1.0, "time offset": 2e-3}
# Floors [rad, m] added to the orientation and position of every clone on recovery.
CLONE_FLOOR = (0.01, 0.05)
# An alarm within this many updates of the previous one doubles the floors (up to 8x): the
# first inflation was not enough.
ESCALATION_UPDATES = 20
# The frame alone raises an alarm when its median exceeds this many times the threshold.
CURRENT_FACTOR = 1.25
# A frame whose median exceeds this many times the threshold is a camera fault, not a drift.
IMPLAUSIBLE_FACTOR = 15.0
# Updates whose medians set the run's own consistency level (threshold()).
BASELINE_UPDATES = 200
# The window median must also exceed this many times the run's own high quantile
# (SPREAD_QUANTILE) of its past window medians (threshold()).
SPREAD_FACTOR = 1.4
SPREAD_QUANTILE = 0.99
# Below this z (corrections in standard deviations) no group is named.
MIN_CAUSE_Z = 2.0
# The drift statistic's run level is its DRIFT_LEVEL_QUANTILE quantile over chi2(3)'s
# (6.2514 for 0.9): a consistent filter's level is 1 (drift_level()).
DRIFT_LEVEL_QUANTILE = 0.9
CHI2_3_QUANTILE = 6.251389
# Updates after an alarm during which rejected-but-close features are re-tested
# (InnovationMonitor.recovering(), updater_msckf): the inflated filter re-converges within
# them, and outside them the re-test is not OpenVINS's behaviour and costs accuracy on real
# IMU data (docs/semireal.md).
RECOVERY_UPDATES = 50
# Drift statistics a bias needs in its history before its own level is judged (drift_level()).
DRIFT_BASELINE_MIN = 20
# Updates after an alarm at which the bias moves confirm its cause (_confirm), and the move
# (in units of the bias's inflation floor) below which no bias is named.
CONFIRM_UPDATES = 10
CONFIRM_MIN_Z = 1.0


def _block_chi2(Z, CZ):
    """``z_g^T C_gg^-1 z_g`` of the three 3-blocks (velocity, gyro bias, accel bias) of the
    summed corrections ``Z`` and their summed covariance ``CZ`` (one batched solve)."""
    zs = Z.reshape(3, 3)
    Cs = np.stack([CZ[0:3, 0:3], CZ[3:6, 3:6], CZ[6:9, 6:9]])
    Cs = Cs + (1e-12 * np.trace(Cs, axis1=1, axis2=2))[:, None, None] * np.eye(3)
    try:
        sol = np.linalg.solve(Cs, zs[:, :, None])[:, :, 0]
        return [float(v) for v in np.einsum("ij,ij->i", zs, sol)]
    except np.linalg.LinAlgError:
        out = []
        for z, c in zip(zs, Cs):
            try:
                out.append(float(z @ np.linalg.solve(c, z)))
            except np.linalg.LinAlgError:
                out.append(0.0)
        return out


class InnovationMonitor:
    """Windowed consistency of the visual updates (see the module docstring)."""

    def __init__(self, options):
        self.options = options
        self._nis = deque()      # per update: array of chi2_f / dof_f
        self._medians = SlidingOrder(BASELINE_UPDATES)  # per update: median chi2_f / dof_f
        self._window_medians = SlidingOrder(BASELINE_UPDATES)  # per update: the window's median
        self._counts = deque()   # per update: (used, rejected)
        self.updates = 0
        self.alarms = []         # dicts: t, median, reject, cause, z
        self._since_alarm = 10 ** 9
        self._since_implausible = 10 ** 9
        self.implausible = 0     # frames judged a camera fault (no inflation)
        self._drift = deque()    # per update: (dx of [v, bg, ba] (9,), its covariance (9,9))
        self._drift_T_by_window = {}  # window length: {bias: SlidingOrder of T per update}
        self._drift_sums = {}    # window length: [sum dx, sum C, updates in it]
        self._drift_count = 0
        self.last_drift = {}
        self._last_floors = {}
        self._pending = None     # the last alarm, until its cause is confirmed (_confirm)
        self.history = None  # list of (update, median, reject fraction, n, median now, t) when []
        self._state_t = np.nan

    def recovering(self):
        """True within ``RECOVERY_UPDATES`` updates after an alarm (its covariance inflation):
        the window in which the MSCKF re-tests the features its gate rejected."""
        return self.enabled and self._since_alarm < RECOVERY_UPDATES

    @property
    def enabled(self):
        return bool(self.options.monitor_enabled)

    # ------------------------------------------------------------------ statistics
    def observe(self, chi2, dof, used, rejected):
        """One update's gate figures: ``chi2``/``dof`` of the features whose distance was
        computed (outliers rejected on their reprojection excluded), and the counts."""
        chi2 = np.asarray(chi2, dtype=np.float64)
        dof = np.asarray(dof, dtype=np.float64)
        ok = dof > 0
        self._nis.append(chi2[ok] / dof[ok])
        if self._nis[-1].size and self._since_alarm >= 1:  # not the alarm update itself
            self._medians.append(float(np.median(self._nis[-1])))
        self._counts.append((int(used), int(rejected)))
        W = max(1, int(self.options.monitor_window))
        while len(self._nis) > W:
            self._nis.popleft()
            self._counts.popleft()
        if self._since_alarm >= 1:
            med, _, n = self.window_stats()
            if n >= int(self.options.monitor_min_features) and med <= self.threshold():
                self._window_medians.append(med)
        self.updates += 1
        self._since_alarm += 1
        self._since_implausible += 1
        if self.history is not None:
            cur = self._nis[-1]
            self.history.append((self.updates,) + self.window_stats()
                                + (float(np.median(cur)) if cur.size else np.nan, float(self._state_t),
                                   self.last_drift.get("velocity", np.nan),
                                   self.last_drift.get("gyro bias", np.nan),
                                   self.last_drift.get("accel bias", np.nan)))

    def observe_counts(self, stats):
        """Counts (and, when present, ``chi2``/``dof`` arrays) from an updater's
        ``last_stats`` dict (the SLAM updater)."""
        if not stats:
            return
        if "chi2" in stats and "dof" in stats:
            self.observe(stats["chi2"], stats["dof"], stats.get("used", 0),
                         stats.get("chi2_rejected", 0))
            return
        if stats.get("used", 0) or stats.get("chi2_rejected", 0):
            u, r = self._counts.pop() if self._counts else (0, 0)
            self._counts.append((u + int(stats.get("used", 0)), r + int(stats.get("chi2_rejected", 0))))

    def window_stats(self, current=None):
        """``(median chi2/dof, rejection fraction, features)`` over the window (plus the
        ``current`` array of normalized distances not observed yet)."""
        parts = list(self._nis) + ([np.asarray(current, dtype=np.float64)] if current is not None else [])
        vals = np.concatenate(parts) if parts else np.zeros(0)
        used = sum(c[0] for c in self._counts)
        rej = sum(c[1] for c in self._counts)
        med = float(np.median(vals)) if vals.size else float("nan")
        frac = rej / (used + rej) if used + rej else 0.0
        return med, frac, int(vals.size)

    def should_diagnose(self, chi2, dof):
        """True when the window with this frame's distances is inconsistent and the last alarm
        is ``monitor_cooldown`` updates back."""
        if not self.enabled or self._since_alarm < int(self.options.monitor_cooldown):
            return False
        dof = np.asarray(dof, dtype=np.float64)
        ok = dof > 0
        cur = np.asarray(chi2, dtype=np.float64)[ok] / dof[ok]
        med, _, n = self.window_stats(cur)
        if n < int(self.options.monitor_min_features):
            return False
        thr = self.threshold()
        now = float(np.median(cur)) if cur.size else 0.0
        if cur.size >= int(self.options.monitor_min_features) and now > IMPLAUSIBLE_FACTOR * thr:
            # nearly every feature far off: the camera's measurements, not the state (a frozen
            # or wrong camera); inflating would let them in. The chi2 gate keeps them out.
            if self._since_implausible > 10:
                log.warning("innovation monitor at t=%.3f: the frame's features disagree with the "
                            "state entirely (median NIS/dof %.0f): a camera fault (frozen or wrong "
                            "images?), not a state drift; no inflation", self._state_t, now)
            self._since_implausible = 0
            self.implausible += 1
            return False
        # the window, or this frame alone by CURRENT_FACTOR more (an abrupt fault)
        return med > thr or (cur.size >= int(self.options.monitor_min_features)
                             and now > CURRENT_FACTOR * thr)

    def threshold(self):
        """``monitor_nis_threshold`` times the run's own level: the median of the per-update
        medians of the last ``BASELINE_UPDATES`` updates (the alarm updates excluded), at least
        1 (a real front-end whose ``sigma_px`` is set conservatively sits below 1; one set too
        small sits above, and is then judged against its own level after its first 20
        updates). A fault that persists for about half of ``BASELINE_UPDATES`` becomes the
        level: the monitor recovers from sudden changes and stops repeating itself on a
        permanent one.

        It is also at least ``SPREAD_FACTOR`` times the ``SPREAD_QUANTILE`` quantile of the
        past window medians that did not exceed the threshold (after 20 of them): the run's
        own spread. With ~150 features a window the medians of a consistent filter stay within
        a few percent of the level and this term is 1.4-1.5 (clean simulated runs: quantile
        1.04-1.07). With few features, or measurements
        whose ground truth wanders about the IMU's attitude for a second or two (semi-real
        EuRoC recordings: windows of 20-40 features, medians up to 1.3 in bursts that pass),
        the bursts set the bar and an abrupt fault still stands out of it."""
        base = self._medians.median() if len(self._medians) >= 20 else 1.0
        thr = float(self.options.monitor_nis_threshold) * max(1.0, base)
        if len(self._window_medians) >= 20:
            thr = max(thr, SPREAD_FACTOR * self._window_medians.quantile(SPREAD_QUANTILE))
        return thr

    # ------------------------------------------------------------------ diagnosis, recovery
    @staticmethod
    def candidate_groups(state):
        """``{name: (first column, size)}`` of the state groups that can explain a drift."""
        imu = state.imu
        g = {"orientation": (imu.id, 3), "velocity": (imu.id + 6, 3),
             "gyro bias": (imu.id + 9, 3), "accel bias": (imu.id + 12, 3)}
        opts = state.options
        if opts.do_calib_camera_timeoffset and state.calib_dt_CAMtoIMU.id >= 0:
            g["time offset"] = (state.calib_dt_CAMtoIMU.id, 1)
        if opts.do_calib_camera_pose:
            for c, v in state.calib_IMUtoCAM.items():
                if v.id >= 0:
                    g[f"camera extrinsics cam{c}"] = (v.id, v.size)
        if opts.do_calib_camera_intrinsics:
            for c, v in state.cam_intrinsics.items():
                if v.id >= 0:
                    g[f"camera intrinsics cam{c}"] = (v.id, v.size)
        return g

    @staticmethod
    def requested_correction(Cov, cols, H, res, sigma2):
        """``dx = P[:, cols] H^T (H P[cols, cols] H^T + sigma2 I)^-1 res`` over the whole state."""
        P_xc = Cov[:, cols]
        S = H @ P_xc[cols] @ H.T + sigma2 * np.eye(H.shape[0])
        return P_xc @ (H.T @ np.linalg.solve(S, res))

    def diagnose_and_recover(self, state, H_cols, H, res, sigma2, chi2, dof, rejected):
        """Name the likely cause from the correction that ``(H, res)`` (all the frame's
        features, columns ``H_cols`` of ``state.Cov``) asks for, inflate the covariance
        (module docstring), log one WARNING. Returns the alarm dict."""
        dof_a = np.asarray(dof, dtype=np.float64)
        ok = dof_a > 0
        med, frac, n = self.window_stats(np.asarray(chi2, dtype=np.float64)[ok] / dof_a[ok])
        Cov = state.Cov
        dx = self.requested_correction(Cov, np.asarray(H_cols, dtype=np.int64), H, res, sigma2)
        z = {}
        groups = self.candidate_groups(state)
        for name, (i, m) in groups.items():
            P_gg = Cov[i:i + m, i:i + m]
            d = dx[i:i + m]
            try:
                z[name] = float(np.sqrt(max(d @ np.linalg.solve(P_gg, d), 0.0) / m))
            except np.linalg.LinAlgError:
                z[name] = 0.0
        causes = {k: v for k, v in z.items() if k not in ("orientation", "velocity")}
        cause = max(causes, key=causes.get) if causes else None
        if cause is not None and causes[cause] < MIN_CAUSE_Z:
            cause = None
        inflate = self._recover(state, cause, dx)
        alarm = {"t": float(state.timestamp), "update": self.updates, "kind": "nis",
                 "median_nis": med, "reject_fraction": frac, "features": n,
                 "cause": cause or "unclear", "z": z, "rejected_now": int(rejected)}
        self.alarms.append(alarm)
        self._arm_confirmation(state, alarm)
        self._since_alarm = 0
        self._drift.clear()
        self._drift_sums.clear()
        zs = ", ".join(f"{kk} {vv:.1f}" for kk, vv in sorted(z.items(), key=lambda kv: -kv[1]))
        if cause:
            log.warning("innovation monitor at t=%.3f: the filter drifts from its measurements "
                        "(median NIS/dof %.1f over %d features, %.0f %% rejected); likely cause: "
                        "%s (corrections in std: %s); inflated the covariance of %s",
                        state.timestamp, med, n, 100 * frac, cause, zs, ", ".join(inflate))
        else:
            log.warning("innovation monitor at t=%.3f: the filter drifts from its measurements "
                        "(median NIS/dof %.1f over %d features, %.0f %% rejected); cause unclear "
                        "(no estimated state explains it: an unestimated calibration or time "
                        "offset?; corrections in std: %s); inflated the covariance of %s",
                        state.timestamp, med, n, 100 * frac, zs, ", ".join(inflate))
        return alarm

    def _recover(self, state, cause, dx):
        """Inflate the covariance (module docstring, step 2); ``dx``: the requested correction
        over the whole state (entries of the groups that get ``k dx dx^T``). Returns the names
        of the inflated groups."""
        Cov = state.Cov
        groups = self.candidate_groups(state)
        k = float(self.options.monitor_inflation)
        recent = [a for a in self.alarms if self.updates - a["update"] <= ESCALATION_UPDATES]
        scale = min(2.0 ** len(recent), 8.0)
        # the named cause gets k dx dx^T + floor^2; orientation, velocity and both biases get
        # their floor (the diagnosis can be wrong in the first updates after a fault)
        inflate = ["orientation", "velocity", "accel bias", "gyro bias"]
        self._last_floors = {}
        if cause and cause not in inflate:
            inflate.append(cause)
        for name in inflate:
            i, m = groups[name]
            d = dx[i:i + m]
            floor = scale * next(v for key, v in INFLATION_FLOOR.items() if name.startswith(key))
            self._last_floors[name] = floor
            add = floor ** 2 * np.eye(m)
            if name == cause or name in ("orientation", "velocity"):
                add += k * np.outer(d, d)
            Cov[i:i + m, i:i + m] += add
        # the clones carry the error built up since the fault (their relative poses come from
        # the faulty IMU): their pose blocks get a floor too
        cf = scale * np.concatenate([np.full(3, CLONE_FLOOR[0]), np.full(3, CLONE_FLOOR[1])]) ** 2
        for c in state.clones_IMU.values():
            if c.id >= 0:
                Cov[c.id:c.id + 6, c.id:c.id + 6] += np.diag(cf)
        return inflate

    # ------------------------------------------------------------------ correction drift
    def observe_correction(self, state, H_cols, H, res, sigma2):
        """The correction an update applies to the biases and the velocity, and its
        covariance: for a consistent filter the corrections ``dx_k = K_k r_k`` are zero-mean
        with ``Cov(dx_k) = P_k H^T S^-1 H P_k`` (the covariance the update removes), nearly
        independent from update to update. Their sum over ``monitor_drift_window`` updates,
        ``Z``, gives ``T_g = Z^T (sum Cov)^-1 Z``, chi2 with 3 dof; a fault too small to move
        the NIS (a bias step the filter follows slowly) shows as corrections of one sign, a
        large ``T``. Returns ``{group: T}`` once the window is full."""
        if not self.enabled:
            return {}
        cols = np.asarray(H_cols, dtype=np.int64)
        i0 = state.imu.id
        Cov = state.Cov
        P_gc = Cov[i0 + 6:i0 + 15][:, cols]
        S = H @ Cov[np.ix_(cols, cols)] @ H.T + sigma2 * np.eye(H.shape[0])
        try:
            L = np.linalg.cholesky(S)
        except np.linalg.LinAlgError:
            return {}
        A = np.linalg.solve(L, H @ P_gc.T)          # L^-1 H P_cg
        w = np.linalg.solve(L, res)
        return self._observe_drift(state, A.T @ w, A.T @ A)

    def observe_update_gain(self, state, W, z):
        """:meth:`observe_correction` from the EKF update's own factorization
        (``StateHelper.EKFUpdate(..., observe_gain=)``): ``W = P H^T L^-T`` and ``z = L^-1 r``
        give the correction ``W_g z`` and its covariance ``W_g W_g^T`` of the rows ``g`` of
        ``[v, bg, ba]``, without factorizing ``S`` a second time. Returns True when an alarm
        inflated ``state.Cov`` (the update must form its gain again)."""
        if not self.enabled:
            return False
        i0 = state.imu.id
        W_g = W[i0 + 6:i0 + 15]
        alarms = len(self.alarms)
        self._observe_drift(state, W_g @ z, W_g @ W_g.T)
        return len(self.alarms) != alarms

    def _observe_drift(self, state, dx, C):
        """Adds one update's correction ``dx`` of ``[v, bg, ba]`` and its covariance ``C`` to
        the window; tests the window sums (:meth:`observe_correction`) over the last
        ``monitor_drift_window`` updates and over the last ``monitor_drift_short_window``
        (each against its own level: a large step stands out of the short window's sums
        several updates before the long one's). Returns the long window's ``{group: T}``
        once it is full."""
        self._confirm(state)
        W = max(2, int(self.options.monitor_drift_window))
        w_short = int(self.options.monitor_drift_short_window)
        windows = [W] + ([w_short] if 2 <= w_short < W else [])
        dx = np.asarray(dx, dtype=np.float64)
        C = np.asarray(C, dtype=np.float64)
        self._drift.append((dx, C))
        sums = self._drift_sums
        for w in windows:   # running sums: add the new correction, drop the one leaving
            if w not in sums:
                sums[w] = [np.zeros(9), np.zeros((9, 9)), 0]
            acc = sums[w]
            acc[0] += dx
            acc[1] += C
            acc[2] += 1
            if acc[2] > w:
                old_dx, old_C = self._drift[-(w + 1)]
                acc[0] -= old_dx
                acc[1] -= old_C
                acc[2] = w
        while len(self._drift) > W:
            self._drift.popleft()
        self._drift_count += 1
        if self._drift_count % BASELINE_UPDATES == 0:   # shed the rounding of the running sums
            items = list(self._drift)
            for w, acc in sums.items():
                tail = items[-acc[2]:] if acc[2] else []
                acc[0] = np.sum([d for d, _ in tail], axis=0) if tail else np.zeros(9)
                acc[1] = np.sum([c for _, c in tail], axis=0) if tail else np.zeros((9, 9))
        thr = float(self.options.monitor_drift_threshold)
        best, result = None, {}
        for w in windows:
            Z, CZ, n = sums[w]
            if n < w:
                continue
            out = dict(zip(("velocity", "gyro bias", "accel bias"), _block_chi2(Z, CZ)))
            if w == W:
                self.last_drift = out
                result = out
            # each bias judged against its own level (drift_level), then the level learns this T
            for k, hist in self._drift_hist(w).items():
                r = out[k] / (thr * self._level(hist))
                if np.isfinite(out[k]):   # a non-finite T is not history
                    hist.append(out[k])
                if best is None or r > best[0]:
                    best = (r, k, Z.copy(), out, w)
        if best is not None and best[0] > 1.0 and self._since_alarm >= int(self.options.monitor_cooldown):
            self._drift_alarm(state, best[1], best[2], best[3], best[4])
        return result

    def _drift_hist(self, w):
        """``{bias: deque of T}`` of the window of ``w`` updates."""
        if w not in self._drift_T_by_window:
            self._drift_T_by_window[w] = {"gyro bias": SlidingOrder(BASELINE_UPDATES),
                                          "accel bias": SlidingOrder(BASELINE_UPDATES)}
        return self._drift_T_by_window[w]

    @property
    def _drift_T(self):
        """The long window's T histories (``monitor_drift_window``)."""
        return self._drift_hist(max(2, int(self.options.monitor_drift_window)))

    def drift_level(self, name, window=None):
        """The run's own level of the drift statistic of bias ``name``: the
        ``DRIFT_LEVEL_QUANTILE`` quantile of its last ``BASELINE_UPDATES`` values over
        chi2(3)'s, at least 1 (inf before ``DRIFT_BASELINE_MIN`` values: no drift alarm yet). A
        consistent filter's corrections are independent from update to update and its level
        is 1. When the measurements disagree with the IMU model in a way that is correlated
        over a few updates but zero-mean (a real IMU against a ground truth whose attitude
        wanders ~1e-3 rad/s about the gyro-integrated one, with a correlation time of 1-2 s),
        the summed corrections grow like a random walk, not linearly: T scales by a factor
        (5-20 on the semi-real EuRoC recordings), in bursts, and the factor becomes the level.
        The upper quantile follows the bursts (the median learns too low a level in the first
        seconds of such a run). A bias step makes the corrections one-signed, T grows with the
        window and stands out of the level while its values are fewer than 10 % of the
        history."""
        return self._level(self._drift_T[name] if window is None else self._drift_hist(window)[name])

    @staticmethod
    def _level(hist):
        """:meth:`drift_level` of one history of T values."""
        if len(hist) < DRIFT_BASELINE_MIN:
            return float("inf")
        return max(1.0, hist.quantile(DRIFT_LEVEL_QUANTILE) / CHI2_3_QUANTILE)

    def _drift_alarm(self, state, cause, Z, T, window):
        i0 = state.imu.id
        dx = np.zeros(state.Cov.shape[0])
        dx[i0 + 6:i0 + 15] = Z   # the summed corrections of [v, bg, ba]
        inflate = self._recover(state, cause, dx)
        level = self.drift_level(cause, window)
        self.alarms.append({"t": float(state.timestamp), "update": self.updates, "kind": "drift",
                            "cause": cause, "T": dict(T), "level": level, "window": window})
        self._arm_confirmation(state, self.alarms[-1])
        self._since_alarm = 0
        self._drift.clear()
        self._drift_sums.clear()
        ts = ", ".join(f"{k} {v:.0f}" for k, v in sorted(T.items(), key=lambda kv: -kv[1]))
        log.warning("innovation monitor at t=%.3f: the updates keep correcting the %s the same "
                    "way (corrections over %d updates against their covariance, chi2 3 dof: %s; "
                    "threshold %g x the run's level %.1f); likely cause: %s step; inflated the "
                    "covariance of %s", state.timestamp, cause,
                    window, ts,
                    float(self.options.monitor_drift_threshold), level, cause, ", ".join(inflate))

    def _arm_confirmation(self, state, alarm):
        """Remember the biases at the alarm; :meth:`_confirm` compares them later."""
        if self._pending is not None:   # a new alarm before the last was confirmed
            self._confirm(state, force=True)
        imu = state.imu
        self._pending = {"alarm": alarm, "update": self.updates,
                         "b0": {"gyro bias": np.array(imu.bias_g(), dtype=np.float64),
                                "accel bias": np.array(imu.bias_a(), dtype=np.float64)},
                         "floor": {k: self._last_floors.get(k, INFLATION_FLOOR[k])
                                   for k in ("gyro bias", "accel bias")}}

    def _confirm(self, state, force=False):
        """``CONFIRM_UPDATES`` updates after an alarm: the recovery gave both biases the same
        prior (their floors); the bias the filter then moved by more of its floor is the one
        the measurements say was wrong. A bias step is not told apart at the alarm (a gyro
        step first looks like an accelerometer one: the tilt it builds projects gravity into
        the acceleration), the re-estimation tells it. When that bias is not the alarm's
        cause, one WARNING names it and the alarm's cause is changed."""
        pend = self._pending
        if pend is None or (not force and self.updates - pend["update"] < CONFIRM_UPDATES):
            return
        self._pending = None
        if self.updates - pend["update"] < 2:
            return
        imu = state.imu
        now = {"gyro bias": np.asarray(imu.bias_g(), dtype=np.float64),
               "accel bias": np.asarray(imu.bias_a(), dtype=np.float64)}
        z = {k: float(np.linalg.norm(now[k] - pend["b0"][k]) / pend["floor"][k]) for k in now}
        alarm = pend["alarm"]
        alarm["moved"] = z
        best = max(z, key=z.get)
        if z[best] < CONFIRM_MIN_Z or best == alarm["cause"]:
            return
        old = alarm["cause"]
        alarm["cause"] = best
        alarm["first_guess"] = old
        units = {"gyro bias": "rad/s", "accel bias": "m/s^2"}
        moves = ", ".join(f"{k} by {np.linalg.norm(now[k] - pend['b0'][k]):.3g} {units[k]} "
                          f"({z[k]:.1f} x its floor)" for k in sorted(z, key=lambda kk: -z[kk]))
        log.warning("innovation monitor at t=%.3f: after the recovery of t=%.3f the filter moved "
                    "the %s; likely cause: %s step (first guess: %s)", state.timestamp,
                    alarm["t"], moves, best, old)

    def summary(self):
        """Counts for the run summary."""
        med, frac, n = self.window_stats()
        causes = {}
        for a in self.alarms:
            causes[a["cause"]] = causes.get(a["cause"], 0) + 1
        return {"enabled": self.enabled, "updates": self.updates, "alarms": len(self.alarms),
                "causes": causes, "camera_fault_frames": self.implausible, "first_alarm_t": self.alarms[0]["t"] if self.alarms else None,
                "last_window_median_nis": med, "last_window_reject_fraction": frac}
