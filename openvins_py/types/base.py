"""Base class of every estimator variable (a block of the error state)."""
import numpy as np


def _as_vector(values, expected_len, owner, what):
    """``values`` as a contiguous 1-D float64 array of ``expected_len`` entries (else a
    ValueError naming ``owner.what``)."""
    arr = np.ascontiguousarray(np.asarray(values, dtype=np.float64).reshape(-1))
    if arr.shape[0] != expected_len:
        raise ValueError(f"{owner}.{what}: expected {expected_len} values, got shape "
                         f"{np.shape(values)}")
    return arr


def _frozen(values, expected_len, owner, what):
    """Contiguous float64 read-only copy of ``values`` with a length check."""
    arr = np.array(_as_vector(values, expected_len, owner, what))
    arr.setflags(write=False)
    return arr


class Type:
    """A variable of the filter state.

    ``id`` is the first row of the variable in the state covariance (-1 when the variable is
    not in the covariance), ``size`` the number of error-state dofs, ``value`` the current
    estimate and ``fej`` the first-estimate (FEJ) linearization point. ``value`` and ``fej``
    are read-only float64 arrays: change them through :meth:`set_value`, :meth:`set_fej` or
    :meth:`update` so that sub-variables stay consistent.
    """

    def __init__(self, size, value_len):
        self._id = -1
        self._size = int(size)
        self._value_len = int(value_len)
        self._value = _frozen(np.zeros(value_len), value_len, type(self).__name__, "value")
        self._fej = self._value

    # ------------------------------------------------------------------ accessors
    @property
    def id(self):
        return self._id

    @property
    def size(self):
        return self._size

    @property
    def value(self):
        return self._value

    @property
    def fej(self):
        return self._fej

    # ------------------------------------------------------------------ mutation
    def set_local_id(self, new_id):
        """Set the covariance row of this variable (and of its sub-variables)."""
        self._id = int(new_id)

    def set_value(self, new_value):
        self._value = _frozen(new_value, self._value_len, type(self).__name__, "set_value")

    def set_fej(self, new_value):
        self._fej = _frozen(new_value, self._value_len, type(self).__name__, "set_fej")

    def update(self, dx):
        """Apply an error-state correction ``dx`` (length ``size``)."""
        raise NotImplementedError

    # Stacked EKF correction (``StateHelper`` corrects all variables of the state at once):
    # ``"vec"`` for an additive value, ``"quat"`` for a value ``[unit JPL quaternion (4),
    # additive tail]`` with error ``[dtheta (3), tail]``; None: only ``update`` is known.
    # A subclass that changes ``update`` must declare its own ``STACKED_KIND`` and
    # ``_adopt_targets``.
    STACKED_KIND = None

    def _adopt_targets(self, v0):
        """How this variable takes its corrected value from the stacked values (without copies),
        for a value starting at ``v0`` there: ``(values, rotations)``, ``values`` the
        ``(object, start, stop)`` whose ``_value`` becomes the read-only view
        ``stacked[start:stop]`` (this variable and every sub-variable), ``rotations`` the
        objects whose ``_R`` becomes the rotation ``R_GtoI`` of this variable's quaternion.
        ``StateHelper`` applies the targets of all variables in one loop."""
        raise NotImplementedError

    def update_trusted(self, dx):
        """:meth:`update` for a correction the filter computed itself (a finite float64 slice
        of the right length, e.g. from ``StateHelper.EKFUpdate``); subclasses may skip the
        checks."""
        self.update(dx)

    def _checked(self, new_value, what):
        """``new_value`` as a 1-D float64 array of this variable's value length."""
        return _as_vector(new_value, self._value_len, type(self).__name__, what)

    def _check_dx(self, dx):
        dx = np.asarray(dx, dtype=np.float64).reshape(-1)
        if dx.shape[0] != self._size:
            raise ValueError(f"{type(self).__name__}.update: dx must have {self._size} entries, "
                             f"got {dx.shape[0]}")
        return dx

    def clone(self):
        """Deep copy with the same id, value and fej (sub-variables are copied too)."""
        raise NotImplementedError

    def check_if_subvariable(self, var):
        """Return ``var`` if it is one of this variable's sub-variables, else ``None``."""
        return None

    def __repr__(self):
        return f"{type(self).__name__}(id={self._id}, size={self._size}, value={self._value})"
