"""Physical-range checks of input numbers shared by every loader (config, Kalibr, datasets).

Each check returns a problem description (``None`` when the value is fine); the caller adds
the file, line and key and raises its own error type, so every loader words its refusals
the same way. Ranges (also documented in ``core/config/schema.py`` and docs/configuration.md):

- IMU readings: every axis finite, ``|w| <= imu_max_gyro`` (default 35 rad/s = 2000 deg/s),
  ``|a| <= imu_max_accel`` (default 160 m/s^2 = 16 g): the full scale of consumer and tactical
  MEMS IMUs; a reading beyond it is a corrupt sample, not motion.
- Camera intrinsics: ``fx, fy`` in ``[0.05, 100] x max(width, height)`` (0.05: a > 170 deg
  fisheye on an equidistant model; 100: a 0.6 deg telescope), principal point inside the image.
- Camera-IMU translation ``<= 10 m``; time shift ``|timeshift_cam_imu| <= 1 s``;
  distortion coefficients finite with ``|k| <= 10``.
"""
import numpy as np

DEFAULT_MAX_GYRO = 35.0      # rad/s
DEFAULT_MAX_ACCEL = 160.0    # m/s^2
FOCAL_MIN_REL, FOCAL_MAX_REL = 0.05, 100.0
MAX_EXTRINSIC_TRANSLATION = 10.0  # m
MAX_TIMESHIFT = 1.0               # s
MAX_DISTORTION = 10.0


def imu_reading_problem(w, a, max_gyro=DEFAULT_MAX_GYRO, max_accel=DEFAULT_MAX_ACCEL):
    """``(row index, message)`` of the first bad IMU reading in ``w (N,3)``, ``a (N,3)``, or None."""
    w = np.asarray(w, dtype=np.float64).reshape(-1, 3)
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    bad_w = ~np.isfinite(w) | (np.abs(w) > max_gyro)
    bad_a = ~np.isfinite(a) | (np.abs(a) > max_accel)
    bad = bad_w.any(axis=1) | bad_a.any(axis=1)
    if not bad.any():
        return None
    k = int(np.argmax(bad))
    n = int(bad.sum())
    more = f" ({n} such readings)" if n > 1 else ""
    if bad_w[k].any():
        j = int(np.argmax(bad_w[k]))
        v = w[k, j]
        what = "not finite" if not np.isfinite(v) else f"beyond imu_max_gyro = {max_gyro:g} rad/s"
        return k, f"angular rate w_{'xyz'[j]} = {v:g} rad/s is {what}{more}"
    j = int(np.argmax(bad_a[k]))
    v = a[k, j]
    what = "not finite" if not np.isfinite(v) else f"beyond imu_max_accel = {max_accel:g} m/s^2"
    return k, f"acceleration a_{'xyz'[j]} = {v:g} m/s^2 is {what}{more}"


def intrinsics_problem(intrinsics, resolution):
    """Message when ``[fx, fy, cx, cy]`` is not a physical camera for ``resolution (w, h)``."""
    vals = np.asarray(intrinsics, dtype=np.float64).ravel()
    if vals.size != 4 or not np.all(np.isfinite(vals)):
        return f"intrinsics {vals.tolist()} must be 4 finite numbers"
    width, height = int(resolution[0]), int(resolution[1])
    size = max(width, height)
    lo, hi = FOCAL_MIN_REL * size, FOCAL_MAX_REL * size
    fx, fy, cx, cy = vals.tolist()
    for name, f in (("fx", fx), ("fy", fy)):
        if not lo <= f <= hi:
            return (f"focal length {name} = {f:g} px is out of range for a {width}x{height} image "
                    f"(must be in [{lo:g}, {hi:g}] px, {FOCAL_MIN_REL:g} to {FOCAL_MAX_REL:g} x {size})")
    for name, c, n in (("cx", cx, width), ("cy", cy, height)):
        if not 0.0 <= c <= n:
            return f"principal point {name} = {c:g} px is outside the {width}x{height} image (must be in [0, {n}])"
    return None


def camera_problem(cam):
    """Problem of a :class:`~openvins_py.utils.sensor_calib.CameraCalib` that is not physical:
    ``"key '<name>': <problem>"`` for the first unphysical value, else None."""
    msg = intrinsics_problem(cam.intrinsics, cam.resolution)
    if msg:
        return f"key 'intrinsics': {msg}"
    d = np.asarray(cam.distortion, dtype=np.float64)
    if not np.all(np.isfinite(d)) or np.any(np.abs(d) > MAX_DISTORTION):
        return f"key 'distortion_coeffs': {d.tolist()} must be finite with |k| <= {MAX_DISTORTION:g}"
    p = np.asarray(cam.p_IinC, dtype=np.float64)
    if not np.all(np.isfinite(p)) or np.linalg.norm(p) > MAX_EXTRINSIC_TRANSLATION:
        return (f"key 'T_imu_cam': the camera-IMU translation {p.tolist()} must be finite and at most "
                f"{MAX_EXTRINSIC_TRANSLATION:g} m long")
    dt = float(cam.timeshift_cam_imu)
    if not np.isfinite(dt) or abs(dt) > MAX_TIMESHIFT:
        return f"key 'timeshift_cam_imu': {dt:g} s must be finite with |dt| <= {MAX_TIMESHIFT:g} s"
    return None
