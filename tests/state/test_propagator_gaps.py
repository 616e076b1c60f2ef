"""IMU gaps in the propagator: up to imu_max_gap propagated through with a WARNING and an
inflated covariance that covers the unmeasured motion; longer gaps refused with the times; an
IMU that stops early is reported as such (not as a gap)."""
import logging

import numpy as np
import pytest

from openvins_py.state import Propagator, State
from openvins_py.state.options import StateOptions
from openvins_py.state.propagator import ImuEndedError, ImuGapError
from openvins_py.utils.quat_ops import exp_so3, log_so3, quat_2_rot, rot_2_quat
from openvins_py.utils.sensor_calib import ImuNoises

G = 9.81
RATE = 400.0
NOISES = ImuNoises(sigma_w=1.6968e-04, sigma_wb=1.9393e-05, sigma_a=2.0e-3, sigma_ab=3.0e-3,
                   update_rate=RATE)
W_TRUE = np.array([0.3, -0.2, 0.5])
AMP, OM = np.array([1.0, 0.5, 0.3]), np.array([2.0, 2.5, 3.0])  # a walking-like 1-4 m/s^2
R0 = exp_so3(np.array([0.2, -0.1, 0.4]))


def truth(t):
    """Closed-form motion: ``(R_GtoI, p, v, a)`` (constant body rate, sinusoidal position)."""
    return (exp_so3(-W_TRUE * t) @ R0, AMP * np.sin(OM * t), AMP * OM * np.cos(OM * t),
            -AMP * OM ** 2 * np.sin(OM * t))


def _readings(T):
    ts = np.arange(int(T * RATE) + 1) / RATE
    am = np.array([truth(t)[0] @ (truth(t)[3] + np.array([0.0, 0.0, G])) for t in ts])
    wm = np.tile(W_TRUE, (ts.size, 1))
    return ts, wm, am


def _state_at(t):
    R, p, v, _ = truth(t)
    st = State(StateOptions(integration="rk4"), None, 0.0)
    x = np.concatenate([rot_2_quat(R), p, v, np.zeros(6)])
    st.imu.set_value(x)
    st.imu.set_fej(x)
    st.Cov[:] = np.diag(np.r_[[1e-3] * 3, [1e-3] * 3, [1e-3] * 3, [1e-4] * 3, [1e-3] * 3]) ** 2
    st.timestamp = t
    return st


def _error(st, t):
    R, p, v, _ = truth(t)
    x = st.imu.value
    return np.concatenate([-log_so3(R @ quat_2_rot(x[0:4]).T), p - x[4:7], v - x[7:10]])


def _run(gap, max_gap=0.5, T=1.5, t_gap=0.6):
    ts, wm, am = _readings(T)
    keep = ~((ts > t_gap) & (ts < t_gap + gap))
    prop = Propagator(NOISES, G, "rk4", True, imu_max_gap=max_gap)
    prop.feed_imu_batch(ts[keep], wm[keep], am[keep])
    st = _state_at(0.0)
    for k in range(1, int(T * 10) + 1):
        prop.propagate(st, 0.1 * k)
    return st, prop


def test_gap_propagated_with_a_covariance_that_covers_the_motion(caplog):
    """A 0.3 s gap in a motion of 1-4 m/s^2: the interpolation across it is wrong by far more
    than the white-noise covariance says; the inflated covariance covers it. The bound is the
    99.9 % quantile of chi2 with 9 dof (orientation, position, velocity): a consistent
    covariance passes with that probability, one that ignores the gap fails by orders of
    magnitude (checked on the same data below)."""
    caplog.set_level(logging.WARNING, logger="openvins_py")
    st, prop = _run(0.3)
    e = _error(st, 1.5)
    P = st.Cov[0:9, 0:9]
    nees = float(e @ np.linalg.solve(P, e))
    assert nees < 27.88
    assert any("IMU gap of 0.30" in r.getMessage() and "inflated noise" in r.getMessage()
               for r in caplog.records)
    assert sum("IMU gap" in r.getMessage() for r in caplog.records) == 1  # once per gap
    assert prop.gap_summary()["imu_gaps"] == 1
    # the covariance of the same propagation without the gap (white noise only) does not
    # cover this error: the bound above can fail
    ref, _ = _run(0.0)
    assert float(e @ np.linalg.solve(ref.Cov[0:9, 0:9], e)) > 27.88


def test_gap_longer_than_imu_max_gap_is_refused_with_the_times():
    with pytest.raises(ImuGapError, match=r"IMU gap of 0\.30\d\d s between t=0\.6\d+ and "
                                          r"t=0\.9\d+ \(longer than imu_max_gap 0\.2 s"):
        _run(0.3, max_gap=0.2)


def test_imu_that_ends_early_is_not_a_gap():
    ts, wm, am = _readings(0.5)
    prop = Propagator(NOISES, G, "rk4", True)
    prop.feed_imu_batch(ts, wm, am)
    st = _state_at(0.0)
    prop.propagate(st, 0.4)
    with pytest.raises(ImuEndedError, match=r"the IMU data ends at t=0\.500000, 0\.3000 s "
                                            r"before .* the IMU stopped early"):
        prop.propagate(st, 0.8)
