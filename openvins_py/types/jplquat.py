"""JPL quaternion variable with a left-multiplicative 3-dof error."""
import numpy as np

from ..utils.quat_ops import quat_2_rot, quat_from_small_angle, quat_multiply, quat_normalize
from .base import Type


class JPLQuat(Type):
    """Unit JPL quaternion ``[qx, qy, qz, qw]``; ``q = dq(dtheta) (x) q_hat``."""

    def __init__(self):
        super().__init__(3, 4)
        self.set_value(np.array([0.0, 0.0, 0.0, 1.0]))
        self.set_fej(np.array([0.0, 0.0, 0.0, 1.0]))

    def set_value(self, new_value):
        super().set_value(quat_normalize(self._checked(new_value, "set_value")))
        self._R = quat_2_rot(self._value)
        self._R.setflags(write=False)

    def set_fej(self, new_value):
        super().set_fej(quat_normalize(self._checked(new_value, "set_fej")))
        self._R_fej = quat_2_rot(self._fej)
        self._R_fej.setflags(write=False)

    STACKED_KIND = "quat"

    def _adopt_targets(self, v0):
        return [(self, v0, v0 + 4)], [self]

    def update(self, dx):
        dx = self._check_dx(dx)
        self.set_value(quat_multiply(quat_from_small_angle(np.ascontiguousarray(dx)), self._value))

    def Rot(self):
        """``R_GtoI`` of the current value."""
        return self._R

    def Rot_fej(self):
        """``R_GtoI`` of the first estimate."""
        return self._R_fej

    def clone(self):
        out = JPLQuat()
        out.set_value(self._value)
        out.set_fej(self._fej)
        out.set_local_id(self._id)
        return out
