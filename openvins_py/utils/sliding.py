"""Order statistics of the last N values of a stream, kept sorted as values arrive.

The innovation monitor asks for the median and upper quantiles of its last 200 per-update
figures several times per update. Converting the deque to an array and partitioning it each
time cost more than the statistics themselves; a sorted copy updated by bisection (one insert,
one removal per value) answers them by index arithmetic. The results are exactly NumPy's
(``np.median``, ``np.quantile`` with the default linear method): the same interpolation
formulas on the same two neighbours.
"""
from bisect import bisect_left, insort
from collections import deque
import math

import numpy as np


class SlidingOrder:
    """The last ``maxlen`` values (arrival order, like ``deque(maxlen=)``) with their sorted
    copy. Non-finite values are kept but make the statistics fall back to NumPy's (a sorted
    list cannot hold NaN)."""

    def __init__(self, maxlen):
        self.maxlen = int(maxlen)
        self._values = deque()
        self._sorted = []
        self._nonfinite = 0

    def __len__(self):
        return len(self._values)

    def __iter__(self):
        return iter(self._values)

    def append(self, value):
        value = float(value)
        if len(self._values) == self.maxlen:
            old = self._values.popleft()
            if math.isfinite(old):
                del self._sorted[bisect_left(self._sorted, old)]
            else:
                self._nonfinite -= 1
        self._values.append(value)
        if math.isfinite(value):
            insort(self._sorted, value)
        else:
            self._nonfinite += 1

    def median(self):
        """``np.median`` of the values."""
        if self._nonfinite or not self._sorted:
            return float(np.median(np.fromiter(self._values, float, len(self._values))))
        s = self._sorted
        n = len(s)
        if n % 2:
            return s[n // 2]
        # np.median: the mean of the two middle values
        return float(np.mean([s[n // 2 - 1], s[n // 2]]))

    def quantile(self, q):
        """``np.quantile(values, q)`` (linear method)."""
        if self._nonfinite or not self._sorted:
            return float(np.quantile(np.fromiter(self._values, float, len(self._values)), q))
        s = self._sorted
        n = len(s)
        virtual = (n - 1) * q
        if virtual >= n - 1:
            return s[-1]
        if virtual < 0:
            return s[0]
        lo = math.floor(virtual)
        a, b = s[lo], s[lo + 1]
        t = virtual - lo
        diff = b - a
        # NumPy's _lerp: from the nearer end
        return b - diff * (1 - t) if t >= 0.5 else a + diff * t
