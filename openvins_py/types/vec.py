"""Additive vector variable."""
from .base import Type


class Vec(Type):
    """Euclidean vector of dimension ``dim``; the error is additive."""

    def __init__(self, dim):
        super().__init__(dim, dim)

    STACKED_KIND = "vec"

    def _adopt_targets(self, v0):
        return [(self, v0, v0 + self._value_len)], []

    def update(self, dx):
        dx = self._check_dx(dx)
        self.set_value(self._value + dx)

    def update_trusted(self, dx):
        # the checked path costs ~10 us per call; an EKF update touches every landmark
        value = self._value + dx
        value.setflags(write=False)
        self._value = value

    def clone(self):
        out = Vec(self._size)
        out.set_value(self._value)
        out.set_fej(self._fej)
        out.set_local_id(self._id)
        return out
