"""Per-reading IMU feeding (scalar fast path) gives the buffer of the batch path."""
import numpy as np
import pytest

from openvins_py.state.propagator import Propagator


def _readings(rng, n=3000):
    t = 100.0 + np.cumsum(rng.uniform(0.002, 0.003, n))
    return t, rng.normal(0, 0.3, (n, 3)), rng.normal(0, 1.0, (n, 3)) + [0, 0, 9.81]


def test_feed_imu_equals_feed_imu_batch_with_pruning():
    rng = np.random.default_rng(5)
    t, w, a = _readings(rng)
    one, many = Propagator(), Propagator()
    oldest = np.where(np.arange(t.size) > 500, t - 1.0, -1.0)  # pruning starts part-way
    for k in range(t.size):
        inputs = (w[k], a[k]) if k % 3 else (w[k].tolist(), tuple(a[k]))  # arrays, lists, tuples
        one.feed_imu(t[k], *inputs, oldest_time=oldest[k])
    for s in range(0, t.size, 40):  # batches, each pruned with its last limit
        e = min(s + 40, t.size)
        many.feed_imu_batch(t[s:e], w[s:e], a[s:e], oldest[e - 1])
    d1, d2 = one.imu_data, many.imu_data
    assert d1.t.size < t.size  # pruning happened (and the buffer grew past its capacity)
    for x, y in zip(d1, d2):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(d1.t, t[t >= oldest[-1] - 0.1])


def test_feed_imu_errors():
    prop = Propagator()
    prop.feed_imu(1.0, np.zeros(3), [0, 0, 9.81])
    with pytest.raises(ValueError, match="non-increasing IMU time"):
        prop.feed_imu(1.0, np.zeros(3), [0, 0, 9.81])
    with pytest.raises(ValueError, match="non-finite IMU reading"):
        prop.feed_imu(2.0, [0, np.inf, 0], [0, 0, 9.81])
    with pytest.raises(ValueError):
        prop.feed_imu(2.0, [0, 0], [0, 0, 9.81])  # not three values
    prop.feed_imu(2.0, np.zeros((1, 3)), np.zeros((1, 3)))  # a (1,3) row goes the batch way
    assert prop.imu_data.t.tolist() == [1.0, 2.0]


def test_gap_in_imu_data_over_imu_max_gap_is_an_error():
    import pytest as _pytest
    from openvins_py.state.propagator import ImuGapError, Propagator
    from openvins_py.state.state import State
    from openvins_py.utils.sensor_calib import ImuNoises
    # gaps up to imu_max_gap are propagated through (tests/state/test_propagator_gaps.py)
    prop = Propagator(ImuNoises(update_rate=200.0), imu_max_gap=0.05)
    st = State()
    st.timestamp = 0.0
    ts = np.concatenate([np.arange(0.0, 0.5, 0.005), np.arange(0.6, 1.0, 0.005)])  # 0.1 s missing
    for t in ts:
        prop.feed_imu(t, [0.0, 0.0, 0.0], [0.0, 0.0, 9.81])
    prop.propagate(st, 0.45)  # before the gap: fine
    with _pytest.raises(ImuGapError, match=r"IMU gap of 0\.1\d* s between t=0\.495\d* and t=0\.6"):
        prop.propagate(st, 0.8)
