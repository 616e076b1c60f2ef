"""Estimator variables: Vec, JPLQuat, PoseJPL, IMU, Landmark (+ representations)."""
from .base import Type
from .imu import IMU
from .jplquat import JPLQuat
from .landmark import Landmark, is_relative_representation, representation_size
from .pose_jpl import PoseJPL
from .representation import REPRESENTATION_NAMES, Representation
from .vec import Vec

__all__ = ["Type", "Vec", "JPLQuat", "PoseJPL", "IMU", "Landmark", "representation_size",
           "is_relative_representation", "Representation", "REPRESENTATION_NAMES"]
