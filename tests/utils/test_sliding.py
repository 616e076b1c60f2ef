"""SlidingOrder against NumPy on the same values (exact equality: same formulas)."""
from collections import deque

import numpy as np

from openvins_py.utils.sliding import SlidingOrder


def test_median_and_quantiles_equal_numpys_on_a_sliding_window():
    rng = np.random.default_rng(3)
    for maxlen in (1, 2, 7, 200):
        s, ref = SlidingOrder(maxlen), deque(maxlen=maxlen)
        # heavy ties and a wide range of magnitudes, as chi2 figures have
        vals = np.r_[rng.chisquare(3, 400), np.round(rng.normal(size=200), 1),
                     10.0 ** rng.uniform(-8, 8, 200)]
        for v in vals:
            s.append(v)
            ref.append(float(v))
            arr = np.array(ref)
            assert len(s) == len(ref) and list(s) == list(ref)
            assert s.median() == float(np.median(arr))
            for q in (0.0, 0.1, 0.5, 0.9, 0.99, 1.0):
                assert s.quantile(q) == float(np.quantile(arr, q))


def test_non_finite_values_fall_back_to_numpy():
    s = SlidingOrder(3)
    for v in (1.0, np.nan, 2.0):
        s.append(v)
    assert np.isnan(s.median()) and np.isnan(s.quantile(0.9))
    s.append(4.0)       # the NaN is still in the window
    assert np.isnan(s.median())
    s.append(5.0)       # and now gone
    assert s.median() == 4.0 and s.quantile(0.5) == 4.0
