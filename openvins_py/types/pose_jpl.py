"""6-dof pose: JPL quaternion and position, error ``[dtheta, dp]``."""
import numpy as np

from .base import Type
from .jplquat import JPLQuat
from .vec import Vec


class PoseJPL(Type):
    """Pose with value ``[q (4), p (3)]``; sub-variables ``q()`` (at id) and ``p()`` (id+3)."""

    def __init__(self):
        super().__init__(6, 7)
        self._q = JPLQuat()
        self._p = Vec(3)
        self._sync_value()
        self._sync_fej()

    def _sync_value(self):
        Type.set_value(self, np.concatenate([self._q.value, self._p.value]))

    def _sync_fej(self):
        Type.set_fej(self, np.concatenate([self._q.fej, self._p.fej]))

    def set_local_id(self, new_id):
        super().set_local_id(new_id)
        self._q.set_local_id(new_id)
        self._p.set_local_id(new_id + 3 if new_id >= 0 else -1)

    def set_value(self, new_value):
        v = self._checked(new_value, "set_value")
        self._q.set_value(v[0:4])
        self._p.set_value(v[4:7])
        self._sync_value()

    def set_fej(self, new_value):
        v = self._checked(new_value, "set_fej")
        self._q.set_fej(v[0:4])
        self._p.set_fej(v[4:7])
        self._sync_fej()

    STACKED_KIND = "quat"

    def _adopt_targets(self, v0):
        vq, rq = self._q._adopt_targets(v0)
        vp, _ = self._p._adopt_targets(v0 + 4)
        return [(self, v0, v0 + 7)] + vq + vp, rq

    def update(self, dx):
        dx = self._check_dx(dx)
        self._q.update(dx[0:3])
        self._p.update(dx[3:6])
        self._sync_value()

    def clone(self):
        out = PoseJPL()
        out.set_value(self._value)
        out.set_fej(self._fej)
        out.set_local_id(self._id)
        return out

    def check_if_subvariable(self, var):
        if var is self._q:
            return self._q
        if var is self._p:
            return self._p
        return None

    # ------------------------------------------------------------------ accessors
    def q(self):
        return self._q

    def p(self):
        return self._p

    def Rot(self):
        return self._q.Rot()

    def Rot_fej(self):
        return self._q.Rot_fej()

    def quat(self):
        return self._q.value

    def quat_fej(self):
        return self._q.fej

    def pos(self):
        return self._p.value

    def pos_fej(self):
        return self._p.fej
