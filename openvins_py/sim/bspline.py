"""Cumulative cubic B-spline on SE(3) (seed page "Visual-Inertial Simulator").

The trajectory is resampled at a uniform period ``dt`` to give the control poses; the spline
is then ``C^2`` in position and rotation, so it yields pose, body angular velocity, global
velocity, body angular acceleration and global acceleration at any time inside it.

A cubic B-spline *approximates* its control poses: at a control time it equals
``C_{i-1} exp(5/6 Omega_{i-1}) exp(1/6 Omega_i)``, not ``C_i`` (mm-level off for real motion,
exact only for a constant twist). By default (``interpolate=True``) the control poses are
therefore *solved for* so that the spline passes through the resampled trajectory pose at every
control time inside its valid interval ``[t_1, t_{N-2}]`` (residual ~1e-13 rad / m); the two end
control poses stay equal to the resampled poses ``T_0``, ``T_{N-1}``. ``interpolate=False`` uses
the resampled poses directly as control points (plain OpenVINS behaviour). Either way the
spline, not the file, is the ground truth of the simulator.
"""
import numpy as np

from . import kernels as _k
from .trajectory import Trajectory, load_tum

__all__ = ["BsplineSE3", "SplineRangeError", "SplineFitError"]

# OpenVINS floor on the control period (finer control points only follow file noise).
MIN_CONTROL_DT = 0.05


# Interpolating fit: iteration cap and convergence tolerances (rad; m, scaled by the trajectory
# extent because float64 positions far from the origin cannot be fitted more finely).
FIT_MAX_ITER = 30
FIT_TOL_ROT = 1e-11
FIT_TOL_POS = 1e-11


class SplineRangeError(ValueError):
    """Asked for a time outside the interval the spline can evaluate."""


class SplineFitError(ValueError):
    """The interpolating control poses could not be solved for (too jerky for the period)."""


class BsplineSE3:
    """SE(3) cubic B-spline over uniformly spaced control poses.

    Build with :meth:`from_file`, :meth:`from_trajectory` (which interpolate the trajectory by
    default), :meth:`interpolating` (spline through given poses) or directly from control poses
    ``ctrl_T (N,4,4)`` (body-in-global ``[R_ItoG | p_IinG]``) at ``t0 + k dt``.
    Valid times: ``[start_time, end_time] = [t0 + dt, t0 + (N-2) dt]``.

    Attributes: ``ctrl_T`` (control poses), ``sample_T`` (the poses the spline was built from:
    the resampled trajectory, or ``ctrl_T`` itself when built directly), ``interpolated``
    (whether ``ctrl_T`` was solved so that the spline passes through ``sample_T[1:-1]``),
    ``fit_iterations`` and ``fit_residual = (rot [rad], pos [m])`` of that solve.
    """

    def __init__(self, ctrl_T, t0, dt, source=""):
        ctrl_T = np.ascontiguousarray(ctrl_T, dtype=np.float64)
        if ctrl_T.ndim != 3 or ctrl_T.shape[1:] != (4, 4):
            raise ValueError(f"BsplineSE3: control poses must be (N,4,4), got {ctrl_T.shape}")
        if ctrl_T.shape[0] < 4:
            where = f" from {source}" if source else ""
            raise ValueError(f"BsplineSE3: need at least 4 control poses{where}, got "
                             f"{ctrl_T.shape[0]} (trajectory shorter than 3 control periods "
                             f"of {dt:.4g} s)")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"BsplineSE3: control period must be positive, got {dt!r}")
        if not np.all(np.isfinite(ctrl_T)):
            raise ValueError("BsplineSE3: control poses contain NaN/inf")
        self.ctrl_T = ctrl_T
        self.t0 = float(t0)
        self.dt = float(dt)
        self.source = str(source)
        self.twists = _k.bspline_segment_twists(ctrl_T)
        self.sample_T = ctrl_T
        self.interpolated = False
        self.fit_iterations = 0
        self.fit_residual = (0.0, 0.0)

    # ------------------------------------------------------------------ construction
    @classmethod
    def interpolating(cls, sample_T, t0, dt, source="", max_iter=FIT_MAX_ITER):
        """Spline through the poses ``sample_T (N,4,4)`` given at ``t0 + k dt``.

        Solves the control poses so that the spline equals ``sample_T[k]`` at every control
        time of its valid interval (``k = 1..N-2``); ``C_0 = sample_T[0]`` and
        ``C_{N-1} = sample_T[N-1]`` close the system. Quasi-Newton iteration (see
        :func:`kernels.bspline_fit_interpolating`), typically 4-7 iterations for smooth motion.
        Raises :class:`SplineFitError` (naming ``source``) if the residual is not below
        ``1e-11`` rad / ``1e-11 max(1, max|p|)`` m after ``max_iter`` iterations.
        """
        sample_T = np.ascontiguousarray(sample_T, dtype=np.float64)
        probe = cls(sample_T, t0, dt, source=source)  # validates shapes, dt and finiteness
        tol_pos = FIT_TOL_POS * max(1.0, float(np.abs(sample_T[:, 0:3, 3]).max()))
        ctrl_T, iters, err_rot, err_pos = _k.bspline_fit_interpolating(
            sample_T, int(max_iter), FIT_TOL_ROT, tol_pos)
        if not (err_rot <= FIT_TOL_ROT and err_pos <= tol_pos):
            where = probe.source or "<poses>"
            raise SplineFitError(
                f"BsplineSE3 ({where}): interpolating control poses did not converge in "
                f"{iters} iteration(s) (max residual {err_rot:.3g} rad, {err_pos:.3g} m; "
                f"tolerance {FIT_TOL_ROT:.0e} rad, {tol_pos:.1e} m). The trajectory is too "
                f"jerky for the control period dt={probe.dt:.4g} s: use a larger dt or "
                f"interpolate=False")
        sp = cls(ctrl_T, t0, dt, source=source)
        sp.sample_T = sample_T
        sp.interpolated = True
        sp.fit_iterations = int(iters)
        sp.fit_residual = (float(err_rot), float(err_pos))
        return sp

    @classmethod
    def from_trajectory(cls, traj: Trajectory, dt=None, interpolate=True):
        """Resample ``traj`` uniformly (period ``dt``; default: the mean sample period, at least
        0.05 s as in OpenVINS) starting at its first timestamp.

        ``interpolate=True`` (default): the spline passes through the resampled poses at the
        control times ``t_1 .. t_{N-2}`` (see :meth:`interpolating`; may raise
        :class:`SplineFitError`). ``interpolate=False``: the resampled poses are the control
        poses (OpenVINS; the spline then only approximates them).
        """
        times = traj.times
        if dt is None:
            dt = max(float(times[-1] - times[0]) / (len(times) - 1), MIN_CONTROL_DT)
        span = float(times[-1] - times[0])
        # Tolerance so that a uniform file keeps its last sample despite rounding.
        n_ctrl = int(np.floor(span / dt + 1e-9)) + 1
        ctrl_t = times[0] + dt * np.arange(n_ctrl)
        ctrl_t = np.minimum(ctrl_t, times[-1])
        sample_T = _k.resample_poses(times, traj.rotations_ItoG(), traj.p_IinG, ctrl_t)
        if interpolate:
            return cls.interpolating(sample_T, times[0], dt, source=traj.path)
        return cls(sample_T, times[0], dt, source=traj.path)

    @classmethod
    def from_file(cls, path, dt=None, interpolate=True):
        """Read a TUM trajectory (validated by :func:`load_tum`) and build the spline
        (arguments as in :meth:`from_trajectory`)."""
        return cls.from_trajectory(load_tum(path), dt=dt, interpolate=interpolate)

    # ------------------------------------------------------------------ range
    @property
    def num_control(self):
        return int(self.ctrl_T.shape[0])

    @property
    def control_times(self):
        return self.t0 + self.dt * np.arange(self.num_control)

    @property
    def start_time(self):
        """First time the spline can evaluate (second control time)."""
        return self.t0 + self.dt

    @property
    def end_time(self):
        """Last time the spline can evaluate (second-to-last control time)."""
        return self.t0 + self.dt * (self.num_control - 2)

    @property
    def time_tolerance(self):
        """Slack at both ends of the interval: rounding of ``t0 + k dt`` at large (Unix) times."""
        return 1e-9 * self.dt + 4.0 * float(np.spacing(max(abs(self.t0), abs(self.end_time))))

    def _check_times(self, times):
        t = np.ascontiguousarray(np.atleast_1d(np.asarray(times, dtype=np.float64)))
        tol = self.time_tolerance
        bad = ~np.isfinite(t) | (t < self.start_time - tol) | (t > self.end_time + tol)
        if np.any(bad):
            first = t[np.argmax(bad)]
            src = f" ({self.source})" if self.source else ""
            raise SplineRangeError(
                f"BsplineSE3{src}: time {first!r} is outside the spline interval "
                f"[{self.start_time!r}, {self.end_time!r}]")
        return t

    def contains(self, t):
        """True if ``t`` (scalar) can be evaluated."""
        tol = self.time_tolerance
        return bool(np.isfinite(t) and self.start_time - tol <= t <= self.end_time + tol)

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, times):
        """All kinematics at ``times`` (scalar or array): dict of arrays with a leading axis.

        Keys: ``R_ItoG (M,3,3)``, ``p_IinG``, ``w_IinI`` (body angular velocity), ``v_IinG``,
        ``alpha_IinI`` (body angular acceleration), ``a_IinG``, all ``(M,3)``.
        Raises :class:`SplineRangeError` for a time outside ``[start_time, end_time]``.
        """
        t = self._check_times(times)
        m = t.shape[0]
        R = np.empty((m, 3, 3))
        p = np.empty((m, 3))
        w = np.empty((m, 3))
        v = np.empty((m, 3))
        alpha = np.empty((m, 3))
        a = np.empty((m, 3))
        _k.bspline_eval(self.ctrl_T, self.twists, self.t0, self.dt, t, R, p, w, v, alpha, a)
        return {"R_ItoG": R, "p_IinG": p, "w_IinI": w, "v_IinG": v,
                "alpha_IinI": alpha, "a_IinG": a}

    def get_pose(self, t):
        """``(R_GtoI (3,3), p_IinG (3,))`` at scalar ``t``."""
        k = self.evaluate(t)
        return k["R_ItoG"][0].T.copy(), k["p_IinG"][0].copy()

    def get_velocity(self, t):
        """``(R_GtoI, p_IinG, w_IinI, v_IinG)`` at scalar ``t``."""
        k = self.evaluate(t)
        return k["R_ItoG"][0].T.copy(), k["p_IinG"][0].copy(), k["w_IinI"][0].copy(), k["v_IinG"][0].copy()

    def get_acceleration(self, t):
        """``(R_GtoI, p_IinG, w_IinI, v_IinG, alpha_IinI, a_IinG)`` at scalar ``t``."""
        k = self.evaluate(t)
        return (k["R_ItoG"][0].T.copy(), k["p_IinG"][0].copy(), k["w_IinI"][0].copy(),
                k["v_IinG"][0].copy(), k["alpha_IinI"][0].copy(), k["a_IinG"][0].copy())
