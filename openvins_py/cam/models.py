"""Camera models: radtan (OpenCV plumb_bob) and equidistant (OpenCV fisheye).

A camera holds ``calib = [fx, fy, cx, cy, d0, d1, d2, d3]`` and the image resolution; the
numeric work is done by the Numba kernels in :mod:`openvins_py.cam.kernels` (compiled lazily
on first use, so importing this module compiles nothing).
"""
import math

import numpy as np

from . import kernels as _k

__all__ = ["CamBase", "CamRadtan", "CamEqui", "make_camera", "MODEL_NAMES"]


def _as_vector(values, size, what, owner):
    try:
        arr = np.array(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{owner}: {what} must be {size} numbers, got {values!r}") from exc
    if arr.shape != (size,):
        raise ValueError(f"{owner}: {what} must have {size} values, got {arr.size}: {values!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{owner}: {what} must be finite, got {values!r}")
    return arr


def _as_points(points, owner, what):
    """Return ``(contiguous (N,2) float64 array, was_single_point)``."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.shape == (2,):
        return np.ascontiguousarray(arr.reshape(1, 2)), True
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{owner}: {what} must have shape (2,) or (N,2), got {arr.shape}")
    return np.ascontiguousarray(arr), False


class CamBase:
    """Base camera: intrinsics ``[fx, fy, cx, cy]``, distortion (4 values), resolution ``[w, h]``.

    Subclasses set ``model_name``, ``model_code`` and the kernels. Point arguments may be one
    point of shape ``(2,)`` or an ``(N,2)`` array; outputs keep that shape.
    """

    model_name = "base"
    model_code = -1
    _distort_kernel = None
    _undistort_kernel = None
    _jacobians_kernel = None

    def __init__(self, intrinsics, distortion, resolution):
        owner = type(self).__name__
        if type(self)._distort_kernel is None:
            raise TypeError("CamBase is abstract: use CamRadtan, CamEqui or make_camera()")
        intr = _as_vector(intrinsics, 4, "intrinsics [fx, fy, cx, cy]", owner)
        dist = _as_vector(distortion, 4, "distortion", owner)
        res = _as_vector(resolution, 2, "resolution [width, height]", owner)
        if np.any(res <= 0) or np.any(res != np.round(res)):
            raise ValueError(f"{owner}: resolution must be two positive integers, got {resolution!r}")
        self._width = int(res[0])
        self._height = int(res[1])
        self._calib = np.empty(8)
        self.set_value(np.concatenate([intr, dist]))

    # ---------------------------------------------------------------- parameters
    def set_value(self, calib):
        """Replace all 8 parameters ``[fx, fy, cx, cy, d0..d3]`` (e.g. after an EKF update)."""
        owner = type(self).__name__
        c = _as_vector(calib, 8, "calib [fx, fy, cx, cy, d0, d1, d2, d3]", owner)
        if c[0] <= 0.0 or c[1] <= 0.0:
            raise ValueError(f"{owner}: focal lengths must be positive, got fx={c[0]}, fy={c[1]}")
        self._calib = np.ascontiguousarray(c)

    @property
    def calib(self):
        """Copy of ``[fx, fy, cx, cy, d0, d1, d2, d3]``."""
        return self._calib.copy()

    @property
    def fx(self):
        return float(self._calib[0])

    @property
    def fy(self):
        return float(self._calib[1])

    @property
    def cx(self):
        return float(self._calib[2])

    @property
    def cy(self):
        return float(self._calib[3])

    @property
    def K(self):
        """3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def D(self):
        """Copy of the 4 distortion coefficients."""
        return self._calib[4:].copy()

    @property
    def width(self):
        return self._width

    @property
    def height(self):
        return self._height

    # ---------------------------------------------------------------- mapping
    def distort(self, uv_norm):
        """Normalized undistorted coordinates -> raw pixels."""
        pts, single = _as_points(uv_norm, type(self).__name__ + ".distort", "uv_norm")
        out = type(self)._distort_kernel(pts, self._calib)
        return out[0] if single else out

    def undistort(self, uv):
        """Raw pixels -> normalized undistorted coordinates (NaN rows where not invertible)."""
        pts, single = _as_points(uv, type(self).__name__ + ".undistort", "uv")
        out = type(self)._undistort_kernel(pts, self._calib)
        return out[0] if single else out

    def jacobians(self, uv_norm):
        """``(dz/dz_n, dz/dzeta)`` at normalized points: ``(2,2),(2,8)`` or ``(N,2,2),(N,2,8)``."""
        pts, single = _as_points(uv_norm, type(self).__name__ + ".jacobians", "uv_norm")
        H_dzn, H_dzeta = type(self)._jacobians_kernel(pts, self._calib)
        return (H_dzn[0], H_dzeta[0]) if single else (H_dzn, H_dzeta)

    def in_image(self, uv, border=0):
        """Bool mask: pixel inside ``[border, w - border) x [border, h - border)`` (NaN -> False)."""
        pts, single = _as_points(uv, type(self).__name__ + ".in_image", "uv")
        if not math.isfinite(border):
            raise ValueError(f"{type(self).__name__}.in_image: border must be finite, got {border!r}")
        u = pts[:, 0]
        v = pts[:, 1]
        mask = (u >= border) & (u < self._width - border) & (v >= border) & (v < self._height - border)
        return bool(mask[0]) if single else mask

    def __repr__(self):
        c = ", ".join(f"{x:.6g}" for x in self._calib)
        return f"{type(self).__name__}(calib=[{c}], resolution=[{self._width}, {self._height}])"


def _static(fn):
    # Kernels are stored as class attributes; staticmethod keeps them from binding `self`.
    return staticmethod(fn)


class CamRadtan(CamBase):
    """OpenCV plumb_bob camera, distortion ``[k1, k2, p1, p2]``."""

    model_name = "radtan"
    model_code = _k.MODEL_RADTAN
    _distort_kernel = _static(_k.radtan_distort)
    _undistort_kernel = _static(_k.radtan_undistort)
    _jacobians_kernel = _static(_k.radtan_jacobians)


class CamEqui(CamBase):
    """OpenCV fisheye (equidistant) camera, distortion ``[k1, k2, k3, k4]``."""

    model_name = "equidistant"
    model_code = _k.MODEL_EQUI
    _distort_kernel = _static(_k.equi_distort)
    _undistort_kernel = _static(_k.equi_undistort)
    _jacobians_kernel = _static(_k.equi_jacobians)


# Accepted model names (Kalibr / OpenVINS spelling) -> class.
MODEL_NAMES = {"radtan": CamRadtan, "equidistant": CamEqui, "fisheye": CamEqui}


def make_camera(model_name, intrinsics, distortion, resolution):
    """Build a camera from its model name ("radtan", "equidistant" or its alias "fisheye")."""
    key = str(model_name).strip().lower()
    if key not in MODEL_NAMES:
        raise ValueError(
            f"make_camera: unknown camera model {model_name!r}; valid: {sorted(MODEL_NAMES)}"
        )
    return MODEL_NAMES[key](intrinsics, distortion, resolution)
