"""JPL quaternions and SO(3)/SE(3) helpers (Numba kernels).

Conventions (Trawny & Roumeliotis, as in the OpenVINS docs):
- a quaternion is stored ``[qx, qy, qz, qw]`` with ``qw >= 0`` after normalization;
- ``quat_2_rot(q_GtoI) = R_GtoI`` maps global-frame vectors into the IMU frame;
- ``quat_multiply(q, p)`` is the JPL product with ``R(q (x) p) = R(q) R(p)``;
- the 3-dof error of a quaternion is left multiplicative: ``q = dq (x) q_hat`` with
  ``dq ~ [0.5 dtheta, 1]``, so ``R = (I - [dtheta]x) R_hat = exp_so3(-dtheta) R_hat``.

Hamilton relation: the JPL quaternion of ``R`` has the same four components as the Hamilton
quaternion of ``R^T``. Hence the TUM row ``qx qy qz qw`` of the body pose in the global frame
(Hamilton, ``R_ItoG``) is exactly the JPL ``q_GtoI``.

All kernels are compiled lazily on first call (no signatures) and cached on disk.
"""
import numpy as np
from numba import njit

# Below this angle the closed forms lose precision; Taylor series are used instead.
_SMALL_ANGLE = 1e-7


@njit(cache=True)
def skew_x(w):
    """Skew-symmetric matrix ``[w]x`` with ``[w]x v = w x v``."""
    S = np.empty((3, 3))
    S[0, 0] = 0.0
    S[0, 1] = -w[2]
    S[0, 2] = w[1]
    S[1, 0] = w[2]
    S[1, 1] = 0.0
    S[1, 2] = -w[0]
    S[2, 0] = -w[1]
    S[2, 1] = w[0]
    S[2, 2] = 0.0
    return S


@njit(cache=True)
def vee(W):
    """Inverse of :func:`skew_x` (takes the antisymmetric part)."""
    out = np.empty(3)
    out[0] = 0.5 * (W[2, 1] - W[1, 2])
    out[1] = 0.5 * (W[0, 2] - W[2, 0])
    out[2] = 0.5 * (W[1, 0] - W[0, 1])
    return out


@njit(cache=True)
def quat_normalize(q):
    """Unit quaternion with non-negative scalar part (same rotation)."""
    n = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    out = q / n
    if out[3] < 0.0:
        out = -out
    return out


@njit(cache=True)
def quat_multiply(q, p):
    """JPL product ``q (x) p`` (normalized, positive scalar part)."""
    qv0, qv1, qv2, qw = q[0], q[1], q[2], q[3]
    pv0, pv1, pv2, pw = p[0], p[1], p[2], p[3]
    out = np.empty(4)
    # qw*pv + pw*qv - qv x pv
    out[0] = qw * pv0 + pw * qv0 - (qv1 * pv2 - qv2 * pv1)
    out[1] = qw * pv1 + pw * qv1 - (qv2 * pv0 - qv0 * pv2)
    out[2] = qw * pv2 + pw * qv2 - (qv0 * pv1 - qv1 * pv0)
    out[3] = qw * pw - (qv0 * pv0 + qv1 * pv1 + qv2 * pv2)
    return quat_normalize(out)


@njit(cache=True)
def quat_inverse(q):
    """Inverse rotation (conjugate of a unit quaternion)."""
    out = np.empty(4)
    out[0] = -q[0]
    out[1] = -q[1]
    out[2] = -q[2]
    out[3] = q[3]
    return out


@njit(cache=True)
def quat_2_rot(q):
    """Rotation matrix of a JPL quaternion: ``(2qw^2-1)I - 2qw[qv]x + 2 qv qv^T``."""
    x, y, z, w = q[0], q[1], q[2], q[3]
    R = np.empty((3, 3))
    R[0, 0] = 2.0 * (w * w + x * x) - 1.0
    R[0, 1] = 2.0 * (x * y + w * z)
    R[0, 2] = 2.0 * (x * z - w * y)
    R[1, 0] = 2.0 * (x * y - w * z)
    R[1, 1] = 2.0 * (w * w + y * y) - 1.0
    R[1, 2] = 2.0 * (y * z + w * x)
    R[2, 0] = 2.0 * (x * z + w * y)
    R[2, 1] = 2.0 * (y * z - w * x)
    R[2, 2] = 2.0 * (w * w + z * z) - 1.0
    return R


@njit(cache=True)
def rot_2_quat(R):
    """JPL quaternion of a rotation matrix (Shepperd's method, stable for all angles)."""
    # The JPL quaternion of R is the Hamilton quaternion of R^T: work on M = R^T.
    m00, m01, m02 = R[0, 0], R[1, 0], R[2, 0]
    m10, m11, m12 = R[0, 1], R[1, 1], R[2, 1]
    m20, m21, m22 = R[0, 2], R[1, 2], R[2, 2]
    tr = m00 + m11 + m22
    q = np.empty(4)
    if tr > m00 and tr > m11 and tr > m22:
        s = 2.0 * np.sqrt(1.0 + tr)
        q[3] = 0.25 * s
        q[0] = (m21 - m12) / s
        q[1] = (m02 - m20) / s
        q[2] = (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * np.sqrt(1.0 + m00 - m11 - m22)
        q[3] = (m21 - m12) / s
        q[0] = 0.25 * s
        q[1] = (m01 + m10) / s
        q[2] = (m02 + m20) / s
    elif m11 > m22:
        s = 2.0 * np.sqrt(1.0 + m11 - m00 - m22)
        q[3] = (m02 - m20) / s
        q[0] = (m01 + m10) / s
        q[1] = 0.25 * s
        q[2] = (m12 + m21) / s
    else:
        s = 2.0 * np.sqrt(1.0 + m22 - m00 - m11)
        q[3] = (m10 - m01) / s
        q[0] = (m02 + m20) / s
        q[1] = (m12 + m21) / s
        q[2] = 0.25 * s
    return quat_normalize(q)


@njit(cache=True)
def quat_from_small_angle(dtheta):
    """Error quaternion ``[0.5 dtheta, 1]`` (normalized), the left error of the docs."""
    q = np.empty(4)
    q[0] = 0.5 * dtheta[0]
    q[1] = 0.5 * dtheta[1]
    q[2] = 0.5 * dtheta[2]
    n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2]
    if n2 < 1.0:
        q[3] = np.sqrt(1.0 - n2)
    else:
        # Out of the small-angle regime: keep it a unit quaternion.
        s = 1.0 / np.sqrt(1.0 + n2)
        q[0] *= s
        q[1] *= s
        q[2] *= s
        q[3] = s
    return quat_normalize(q)


@njit(cache=True)
def rotvec_2_quat(theta):
    """Exact JPL quaternion of ``exp_so3(-theta)`` (to first order equal to
    :func:`quat_from_small_angle`)."""
    angle = np.sqrt(theta[0] * theta[0] + theta[1] * theta[1] + theta[2] * theta[2])
    q = np.empty(4)
    if angle < _SMALL_ANGLE:
        half = 0.5 - angle * angle / 48.0  # sin(a/2)/a
        q[0] = half * theta[0]
        q[1] = half * theta[1]
        q[2] = half * theta[2]
        q[3] = 1.0 - angle * angle / 8.0
    else:
        s = np.sin(0.5 * angle) / angle
        q[0] = s * theta[0]
        q[1] = s * theta[1]
        q[2] = s * theta[2]
        q[3] = np.cos(0.5 * angle)
    return quat_normalize(q)


@njit(cache=True)
def omega_mat(w):
    """JPL quaternion rate matrix: ``q_dot = 0.5 * Omega(w) q`` for ``q_GtoI``."""
    O = np.zeros((4, 4))
    O[0:3, 0:3] = -skew_x(w)
    O[0:3, 3] = w
    O[3, 0:3] = -w
    return O


@njit(cache=True)
def exp_so3(w):
    """Rodrigues: ``exp([w]x)``."""
    theta = np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    W = skew_x(w)
    if theta < _SMALL_ANGLE:
        A = 1.0 - theta * theta / 6.0
        B = 0.5 - theta * theta / 24.0
    else:
        A = np.sin(theta) / theta
        # 2 sin^2(t/2) / t^2 == (1 - cos t) / t^2 without the cancellation at small t.
        h = np.sin(0.5 * theta) / theta
        B = 2.0 * h * h
    return np.eye(3) + A * W + B * (W @ W)


@njit(cache=True)
def log_so3(R):
    """Rotation vector ``w`` with ``exp_so3(w) = R``, ``|w| <= pi``; exact near 0 and near pi."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    c = 0.5 * (tr - 1.0)
    if c > 1.0:
        c = 1.0
    elif c < -1.0:
        c = -1.0
    ax = np.empty(3)
    ax[0] = R[2, 1] - R[1, 2]
    ax[1] = R[0, 2] - R[2, 0]
    ax[2] = R[1, 0] - R[0, 1]
    s = 0.5 * np.sqrt(ax[0] * ax[0] + ax[1] * ax[1] + ax[2] * ax[2])  # sin(theta)
    theta = np.arctan2(s, c)
    if theta < 1e-4:
        # theta/(2 sin theta) = 1/2 + theta^2/12 + ...
        return (0.5 + theta * theta / 12.0) * ax
    if theta < np.pi - 1e-3:
        return (0.5 * theta / s) * ax
    # Near pi the antisymmetric part vanishes: use the symmetric part R = 2aa^T - I + O(eps).
    B = 0.5 * (R + R.T) - c * np.eye(3)  # = (1 - c) a a^T
    i = 0
    if B[1, 1] > B[i, i]:
        i = 1
    if B[2, 2] > B[i, i]:
        i = 2
    a = B[:, i] / np.sqrt(B[i, i])
    a = a / np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    # Choose the sign from the small antisymmetric part (2 sin(theta) a).
    if a[0] * ax[0] + a[1] * ax[1] + a[2] * ax[2] < 0.0:
        a = -a
    return theta * a


@njit(cache=True)
def Jl_so3(w):
    """Left Jacobian of SO(3): ``exp(w + dw) ~ exp(Jl(w) dw) exp(w)``."""
    theta = np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    W = skew_x(w)
    t2 = theta * theta
    h = np.sin(0.5 * theta) / theta if theta > 0.0 else 0.5
    A = 2.0 * h * h  # (1 - cos t) / t^2 without cancellation
    if theta < 1e-2:
        # (t - sin t) / t^3 by its series: the closed form cancels catastrophically here.
        B = 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0 - t2 * t2 * t2 / 362880.0
    else:
        B = (theta - np.sin(theta)) / (t2 * theta)
    return np.eye(3) + A * W + B * (W @ W)


@njit(cache=True)
def Jr_so3(w):
    """Right Jacobian of SO(3): ``exp(w + dw) ~ exp(w) exp(Jr(w) dw)``; ``Jr(w) = Jl(-w)``."""
    return Jl_so3(-w)


@njit(cache=True)
def exp_se3(vec):
    """SE(3) exponential of ``[w (3), u (3)]`` -> 4x4 ``[[exp(w), Jl(w) u], [0, 1]]``."""
    T = np.eye(4)
    w = vec[0:3].copy()
    u = vec[3:6].copy()
    T[0:3, 0:3] = exp_so3(w)
    T[0:3, 3] = Jl_so3(w) @ u
    return T


@njit(cache=True)
def log_se3(T):
    """Inverse of :func:`exp_se3`: returns ``[w, u]``."""
    R = np.ascontiguousarray(T[0:3, 0:3])
    w = log_so3(R)
    t = np.ascontiguousarray(T[0:3, 3])
    u = np.linalg.solve(Jl_so3(w), t)
    out = np.empty(6)
    out[0:3] = w
    out[3:6] = u
    return out


@njit(cache=True)
def rot_x(t):
    """Rotation matrix ``exp([t e_x]x)``."""
    c, s = np.cos(t), np.sin(t)
    R = np.eye(3)
    R[1, 1] = c
    R[1, 2] = -s
    R[2, 1] = s
    R[2, 2] = c
    return R


@njit(cache=True)
def rot_y(t):
    """Rotation matrix ``exp([t e_y]x)``."""
    c, s = np.cos(t), np.sin(t)
    R = np.eye(3)
    R[0, 0] = c
    R[0, 2] = s
    R[2, 0] = -s
    R[2, 2] = c
    return R


@njit(cache=True)
def rot_z(t):
    """Rotation matrix ``exp([t e_z]x)``."""
    c, s = np.cos(t), np.sin(t)
    R = np.eye(3)
    R[0, 0] = c
    R[0, 1] = -s
    R[1, 0] = s
    R[1, 1] = c
    return R


def jpl_to_hamilton(q_jpl):
    """Hamilton ``[x, y, z, w]`` quaternion of the same rotation matrix as ``q_jpl``."""
    q = np.asarray(q_jpl, dtype=np.float64)
    return np.array([-q[0], -q[1], -q[2], q[3]])


def hamilton_to_jpl(q_ham):
    """JPL ``[x, y, z, w]`` quaternion of the same rotation matrix as the Hamilton ``q_ham``."""
    q = np.asarray(q_ham, dtype=np.float64)
    return np.array([-q[0], -q[1], -q[2], q[3]])
