"""Visual-inertial simulator: SE(3) B-spline, IMU and bearing synthesis, default trajectories.

Importing compiles nothing (kernels compile lazily on first use).
"""
from .bspline import BsplineSE3, SplineRangeError
from .options import SimOptions
from .simulator import SimulationError, Simulator
from .trajectory import Trajectory, TrajectoryError, load_tum, write_tum

__all__ = ["BsplineSE3", "SplineRangeError", "SimOptions", "Simulator", "SimulationError",
           "Trajectory", "TrajectoryError", "load_tum", "write_tum"]
