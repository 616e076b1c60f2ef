"""Innovation monitor on synthetic gate statistics and corrections (references: chi2 draws of
NumPy, the chi2 distribution of a consistent filter's summed corrections)."""
import logging

import numpy as np

from openvins_py.state import State
from openvins_py.state.options import StateOptions
from openvins_py.update.innovation_monitor import InnovationMonitor
from openvins_py.update.options import RobustOptions


def _feed(mon, rng, scale, updates, n=40, dof=12):
    """``updates`` frames of ``n`` features whose chi2 are ``scale`` times chi2(dof) draws."""
    fired = 0
    for _ in range(updates):
        chi2 = scale * rng.chisquare(dof, n)
        d = np.full(n, dof)
        if mon.should_diagnose(chi2, d):
            fired += 1
            mon._since_alarm = 0
        mon.observe(chi2, d, n, 0)
    return fired


def test_nis_alarm_only_when_inconsistent():
    """Consistent distances (chi2/dof with median ~0.95 for 12 dof) never raise the alarm over
    2000 frames; distances 2.5x too large raise it at once (the frame's median ~2.4 > 1.25 x the
    threshold, which is 1.4x the run's 99 % window median ~1.03, i.e. ~1.8)."""
    rng = np.random.default_rng(3)
    mon = InnovationMonitor(RobustOptions())
    assert _feed(mon, rng, 1.0, 2000) == 0
    assert mon.should_diagnose(2.5 * rng.chisquare(12, 40), np.full(40, 12))
    # outliers: 30 % of features with 20x distances move the mean, not the median
    chi2 = rng.chisquare(12, 40)
    chi2[:12] *= 20
    assert not mon.should_diagnose(chi2, np.full(40, 12))
    # a run whose own level is 1.6 (sigma_px set too small) is judged against that level
    mon2 = InnovationMonitor(RobustOptions())
    assert _feed(mon2, rng, 1.7, 300) <= 10   # alarms only until the level is learned
    assert _feed(mon2, rng, 1.7, 1000) == 0


def _state():
    st = State(StateOptions(), None, 0.0)
    rng = np.random.default_rng(0)
    A = rng.normal(size=(15, 15))
    st.Cov[0:15, 0:15] = 1e-4 * (A @ A.T / 15 + np.eye(15))
    return st


def _correction_run(rng, bias, W=30):
    """One window of ``W`` updates of a fixed linear system ``r = H x_err + noise`` on the IMU
    columns; ``bias`` is a constant error of the accelerometer bias (else x_err ~ N(0, P))."""
    st = _state()
    opts = RobustOptions(monitor_drift_window=W, monitor_drift_threshold=np.inf)
    mon = InnovationMonitor(opts)
    cols = np.arange(15)
    H = np.random.default_rng(1).normal(size=(8, 15))
    P = st.Cov[0:15, 0:15].copy()
    L = np.linalg.cholesky(P)
    T = None
    for _ in range(W):
        x_err = L @ rng.normal(size=15)
        x_err[12:15] += bias
        r = H @ x_err + 0.01 * rng.normal(size=8)
        T = mon.observe_correction(st, cols, H, r, 1e-4)
    return T


def test_correction_drift_statistic_is_chi2_3_when_consistent():
    """For a consistent filter each update's correction is zero-mean with the covariance the
    update removes; the window sum against its covariance is chi2 with 3 dof: over 150
    independent windows the mean of T is 3 (std of the mean 0.2, bound 4 sigma)."""
    rng = np.random.default_rng(7)
    Ts = [_correction_run(rng, 0.0)["accel bias"] for _ in range(150)]
    assert abs(np.mean(Ts) - 3.0) < 0.8
    # a constant accelerometer-bias error makes the corrections one-signed: T far beyond 30
    Tb = _correction_run(rng, np.array([0.05, -0.04, 0.05]))
    assert Tb["accel bias"] > 30.0


def _errors(rng, L, n, rho):
    """``n`` state errors ``~ N(0, L L^T)`` each, AR(1) over the updates with coefficient
    ``rho`` (0: independent)."""
    x = L @ rng.normal(size=L.shape[0])
    for _ in range(n):
        yield x
        x = rho * x + np.sqrt(1.0 - rho ** 2) * (L @ rng.normal(size=L.shape[0]))


def _accel_step_run(st, mon):
    """220 updates of consistent corrections, then 20 with a constant accelerometer-bias
    error: each correction is handed to ``mon``; yields after each one."""
    rng = np.random.default_rng(11)
    H = np.random.default_rng(1).normal(size=(8, 15))
    L = np.linalg.cholesky(st.Cov[0:15, 0:15].copy())
    for k, x_err in enumerate(_errors(rng, L, 240, 0.0)):
        if k >= 220:
            x_err = x_err + np.r_[np.zeros(12), 0.05, -0.04, 0.05]
        mon.observe_correction(st, np.arange(15), H, H @ x_err + 0.01 * rng.normal(size=8), 1e-4)
        yield


def test_drift_alarm_names_the_bias_and_inflates(caplog):
    """After a consistent start (the run's level: 1) a constant accelerometer-bias error
    raises one drift alarm naming it, and the recovery inflates the bias covariance."""
    caplog.set_level(logging.WARNING, logger="openvins_py")
    st = _state()
    mon = InnovationMonitor(RobustOptions(monitor_drift_window=20))
    ba_var = np.trace(st.Cov[12:15, 12:15])
    for _ in _accel_step_run(st, mon):
        pass
    assert len(mon.alarms) == 1 and mon.alarms[0]["cause"] == "accel bias"
    assert mon.drift_level("accel bias") < 2.0   # consistent start: level about 1
    assert np.trace(st.Cov[12:15, 12:15]) > ba_var + 3 * 0.2 ** 2 * 0.99  # the floor at least
    assert np.all(np.linalg.eigvalsh(st.Cov) > 0)
    assert any("likely cause: accel bias step" in r.getMessage() for r in caplog.records)
    assert mon.summary()["alarms"] == 1


def test_drift_from_the_ekf_update_gain_matches_dense_formulas():
    """The MSCKF path hands the EKF update's own factorization to the monitor
    (``EKFUpdate(..., observe_gain=)``): the recorded correction of ``[v, bg, ba]`` and its
    covariance equal ``P_g H^T S^-1 r`` and ``P_g H^T S^-1 H P_g`` (dense NumPy on the prior
    covariance), and the update is the same as without the observer."""
    from openvins_py.state.state_helper import StateHelper
    rng = np.random.default_rng(5)
    st, st_ref = _state(), _state()
    mon = InnovationMonitor(RobustOptions(monitor_drift_window=50))
    order = [st.imu]
    H = rng.normal(size=(8, 15))
    r = 0.01 * rng.normal(size=8)
    R = 1e-4 * np.eye(8)
    P = st.Cov[0:15, 0:15].copy()
    S = H @ P @ H.T + R
    dx_ref = P[6:15] @ H.T @ np.linalg.solve(S, r)
    C_ref = P[6:15] @ H.T @ np.linalg.solve(S, H @ P[:, 6:15])
    StateHelper.EKFUpdate(st, order, H, r, R,
                          observe_gain=lambda W, z: mon.observe_update_gain(st, W, z))
    StateHelper.EKFUpdate(st_ref, [st_ref.imu], H, r, R)
    dx, C = mon._drift[-1]
    tol = 1e-12 * np.linalg.cond(S)
    assert np.allclose(dx, dx_ref, rtol=tol, atol=tol * np.abs(dx_ref).max())
    assert np.allclose(C, C_ref, rtol=tol, atol=tol * np.abs(C_ref).max())
    assert np.array_equal(st.Cov, st_ref.Cov)
    assert np.array_equal(st.imu.value, st_ref.imu.value)


def test_drift_judged_against_the_runs_level_when_errors_are_correlated():
    """Zero-mean errors correlated over the updates (AR(1), rho 0.9: a measurement model that
    wanders about the IMU's for ~10 updates, as the semi-real EuRoC ground truth does) sum
    like a random walk: T is chi2(3) times (1 + rho) / (1 - rho) = 19 about (mean > 20 here,
    the fixed threshold 45 is crossed). The run's own level absorbs that factor: no alarm
    over 600 updates. A constant bias error on top still raises the alarm."""
    rng = np.random.default_rng(5)
    st = _state()
    mon = InnovationMonitor(RobustOptions(monitor_drift_window=30))
    H = np.random.default_rng(1).normal(size=(8, 15))
    L = np.linalg.cholesky(st.Cov[0:15, 0:15].copy())
    Ts = []
    for x_err in _errors(rng, L, 600, 0.9):
        T = mon.observe_correction(st, np.arange(15), H, H @ x_err + 0.01 * rng.normal(size=8), 1e-4)
        if T:
            Ts.append(T["accel bias"])
    assert np.mean(Ts) > 20.0 and max(Ts) > 45.0   # the fixed threshold alone would fire
    assert mon.alarms == []
    assert mon.drift_level("accel bias") > 4.0
    for x_err in _errors(rng, L, 30, 0.9):
        x_err = x_err + np.r_[np.zeros(12), 0.1, -0.08, 0.1]
        mon.observe_correction(st, np.arange(15), H, H @ x_err + 0.01 * rng.normal(size=8), 1e-4)
    assert len(mon.alarms) == 1 and mon.alarms[0]["cause"] == "accel bias"


def _alarm_then_move(caplog, move_gyro):
    """A drift alarm on a constant accelerometer-bias error (as above), then the filter's
    estimate of one bias moves by twice its inflation floor over the next updates."""
    from openvins_py.update import innovation_monitor as im
    caplog.set_level(logging.WARNING, logger="openvins_py")
    rng = np.random.default_rng(11)
    st = _state()
    mon = InnovationMonitor(RobustOptions(monitor_drift_window=20))
    H = np.random.default_rng(1).normal(size=(8, 15))
    L = np.linalg.cholesky(st.Cov[0:15, 0:15].copy())
    step = np.r_[np.zeros(12), 0.05, -0.04, 0.05]
    for k, x_err in enumerate(_errors(rng, L, 260, 0.0)):
        if 220 <= k < 260 and not mon.alarms:
            x_err = x_err + step
        if mon.alarms and mon.updates - mon.alarms[0]["update"] == 2:
            v = st.imu.value.copy()
            if move_gyro:
                v[10:13] += 2 * im.INFLATION_FLOOR["gyro bias"] * np.array([0.6, 0.0, 0.8])
            else:
                v[13:16] += 2 * im.INFLATION_FLOOR["accel bias"] * np.array([0.0, 0.6, 0.8])
            st.imu.set_value(v)
        mon.observe_correction(st, np.arange(15), H, H @ x_err + 0.01 * rng.normal(size=8), 1e-4)
        mon.updates += 1   # observe() (the NIS part) is not fed here: count the updates
    return mon


def test_alarm_cause_confirmed_by_the_bias_the_recovery_moves(caplog):
    """After the recovery both biases have the same prior (their floors); the one the filter
    then moves names the cause: a gyro-bias move turns the first guess (accel bias) into
    'gyro bias' with one WARNING; an accelerometer-bias move keeps the guess, no WARNING."""
    mon = _alarm_then_move(caplog, move_gyro=True)
    a = mon.alarms[0]
    assert a["cause"] == "gyro bias" and a["first_guess"] == "accel bias", a
    assert a["moved"]["gyro bias"] > 1.9 and a["moved"]["accel bias"] < 0.5, a["moved"]
    assert mon.summary()["causes"].get("gyro bias", 0) >= 1
    assert any("likely cause: gyro bias step (first guess: accel bias)" in r.getMessage()
               for r in caplog.records)
    caplog.clear()
    mon = _alarm_then_move(caplog, move_gyro=False)
    a = mon.alarms[0]
    assert a["cause"] == "accel bias" and "first_guess" not in a
    assert a["moved"]["accel bias"] > 1.9, a["moved"]
    assert not any("first guess" in r.getMessage() for r in caplog.records)


def test_recovering_only_in_the_updates_after_an_alarm():
    """The MSCKF re-tests rejected-but-close features only while ``recovering()``: from the
    alarm for RECOVERY_UPDATES updates; never without an alarm nor with the monitor off."""
    from openvins_py.update.innovation_monitor import RECOVERY_UPDATES
    st = _state()
    mon = InnovationMonitor(RobustOptions(monitor_drift_window=20))
    off = InnovationMonitor(RobustOptions(monitor_enabled=False))
    chi2, dof = np.random.default_rng(12).chisquare(4, 40), np.full(40, 4.0)
    for _ in _accel_step_run(st, mon):
        if not mon.alarms:
            assert not mon.recovering()
        mon.observe(chi2, dof, 40, 0)
        off.observe(chi2, dof, 40, 0)
        assert not off.recovering()
    assert len(mon.alarms) == 1 and mon.recovering()
    for _ in range(RECOVERY_UPDATES):
        mon.observe(chi2, dof, 40, 0)
    assert not mon.recovering()
