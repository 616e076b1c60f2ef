"""Inertial state: ``[q_GtoI, p_IinG, v_IinG, b_g, b_a]`` (16 values, 15 error dofs)."""
import numpy as np

from .base import Type
from .pose_jpl import PoseJPL
from .vec import Vec


class IMU(Type):
    """IMU state; sub-variables ``pose()`` (id), ``q()`` (id), ``p()`` (id+3), ``v()`` (id+6),
    ``bg()`` (id+9), ``ba()`` (id+12), kept consistent on every change."""

    def __init__(self):
        super().__init__(15, 16)
        self._pose = PoseJPL()
        self._v = Vec(3)
        self._bg = Vec(3)
        self._ba = Vec(3)
        self._sync_value()
        self._sync_fej()

    def _sync_value(self):
        Type.set_value(self, np.concatenate([self._pose.value, self._v.value,
                                             self._bg.value, self._ba.value]))

    def _sync_fej(self):
        Type.set_fej(self, np.concatenate([self._pose.fej, self._v.fej,
                                           self._bg.fej, self._ba.fej]))

    def set_local_id(self, new_id):
        super().set_local_id(new_id)
        ok = new_id >= 0
        self._pose.set_local_id(new_id)
        self._v.set_local_id(new_id + 6 if ok else -1)
        self._bg.set_local_id(new_id + 9 if ok else -1)
        self._ba.set_local_id(new_id + 12 if ok else -1)

    def set_value(self, new_value):
        v = self._checked(new_value, "set_value")
        self._pose.set_value(v[0:7])
        self._v.set_value(v[7:10])
        self._bg.set_value(v[10:13])
        self._ba.set_value(v[13:16])
        self._sync_value()

    def set_fej(self, new_value):
        v = self._checked(new_value, "set_fej")
        self._pose.set_fej(v[0:7])
        self._v.set_fej(v[7:10])
        self._bg.set_fej(v[10:13])
        self._ba.set_fej(v[13:16])
        self._sync_fej()

    STACKED_KIND = "quat"

    def _adopt_targets(self, v0):
        values, rots = self._pose._adopt_targets(v0)
        values = [(self, v0, v0 + 16)] + values
        for sub, o in ((self._v, 7), (self._bg, 10), (self._ba, 13)):
            values += sub._adopt_targets(v0 + o)[0]
        return values, rots

    def update(self, dx):
        dx = self._check_dx(dx)
        self._pose.update(dx[0:6])
        self._v.update(dx[6:9])
        self._bg.update(dx[9:12])
        self._ba.update(dx[12:15])
        self._sync_value()

    def clone(self):
        out = IMU()
        out.set_value(self._value)
        out.set_fej(self._fej)
        out.set_local_id(self._id)
        return out

    def check_if_subvariable(self, var):
        for sub in (self._pose, self._pose.q(), self._pose.p(), self._v, self._bg, self._ba):
            if var is sub:
                return sub
        return None

    # ------------------------------------------------------------------ accessors
    def pose(self):
        return self._pose

    def q(self):
        return self._pose.q()

    def p(self):
        return self._pose.p()

    def v(self):
        return self._v

    def bg(self):
        return self._bg

    def ba(self):
        return self._ba

    def Rot(self):
        return self._pose.Rot()

    def Rot_fej(self):
        return self._pose.Rot_fej()

    def quat(self):
        return self._pose.quat()

    def quat_fej(self):
        return self._pose.quat_fej()

    def pos(self):
        return self._pose.pos()

    def pos_fej(self):
        return self._pose.pos_fej()

    def vel(self):
        return self._v.value

    def vel_fej(self):
        return self._v.fej

    def bias_g(self):
        return self._bg.value

    def bias_g_fej(self):
        return self._bg.fej

    def bias_a(self):
        return self._ba.value

    def bias_a_fej(self):
        return self._ba.fej
