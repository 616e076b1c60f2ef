"""Point-feature representations: ``p_FinG = f(lambda, anchor, extrinsics)`` and its Jacobians.

Six representations (seed: "Point Feature Representations"); the codes are those of the one
enum :class:`openvins_py.types.representation.Representation`:

====================================  ====  ==========================  ===========================
name                                  code  lambda                      point in its frame
====================================  ====  ==========================  ===========================
GLOBAL_3D                             0     p_FinG (3)                  p_FinG = lambda
GLOBAL_FULL_INVERSE_DEPTH             1     [theta, phi, rho]           p_FinG = sph(theta, phi)/rho
ANCHORED_3D                           2     p_FinCa (3)                 p_FinCa = lambda
ANCHORED_FULL_INVERSE_DEPTH           3     [theta, phi, rho]           p_FinCa = sph(theta, phi)/rho
ANCHORED_MSCKF_INVERSE_DEPTH          4     [alpha, beta, rho]          p_FinCa = [alpha, beta, 1]/rho
ANCHORED_INVERSE_DEPTH_SINGLE         5     [rho]                       p_FinCa = b / rho (b fixed)
====================================  ====  ==========================  ===========================

with ``sph(theta, phi) = [cos(theta) sin(phi), sin(theta) sin(phi), cos(phi)]`` (phi measured
from the z axis). Anchored representations live in the frame of the anchor *camera*
``C_a`` (IMU clone ``I_a`` of the anchor time seen through the extrinsics of the anchor camera):

    p_FinG = R_GtoIa^T R_ItoC^T (p_FinCa - p_IinC) + p_IainG

Error conventions of the Jacobians (left errors, as the state uses them):

- anchor clone ``[dtheta, dp]``: ``R_GtoIa = (I - [dtheta]x) R_hat``, ``p_IainG = p_hat + dp``;
- anchor extrinsics ``[dtheta, dp]``: ``R_ItoC = (I - [dtheta]x) R_hat``, ``p_IinC = p_hat + dp``;
- lambda additively.

The single-depth representation uses a fixed bearing ``b`` (a unit 3-vector in the anchor camera
frame, marginalized out of the state) and ``rho`` the inverse distance along it; its inverse map
takes ``rho = 1 / (b . p_FinCa)`` (exact when ``b`` is the point's own bearing, see
:func:`bearing_from_global`). Every kernel takes the ``bearing`` argument; the other
representations ignore it (pass any 3-vector), and global representations ignore the anchor
and extrinsic arguments (their anchor Jacobians are zero).

All kernels compile lazily on first call and are cached on disk.
"""
import math

import numpy as np
from numba import njit

from openvins_py.types.representation import Representation
from openvins_py.utils.kernels import mat3T_vec, mat3_vec, mat_mat
from openvins_py.utils.quat_ops import skew_x

# Integer codes of the one representation enum (the kernels take plain ints).
GLOBAL_3D = int(Representation.GLOBAL_3D)
GLOBAL_FULL_INVERSE_DEPTH = int(Representation.GLOBAL_FULL_INVERSE_DEPTH)
ANCHORED_3D = int(Representation.ANCHORED_3D)
ANCHORED_FULL_INVERSE_DEPTH = int(Representation.ANCHORED_FULL_INVERSE_DEPTH)
ANCHORED_MSCKF_INVERSE_DEPTH = int(Representation.ANCHORED_MSCKF_INVERSE_DEPTH)
ANCHORED_INVERSE_DEPTH_SINGLE = int(Representation.ANCHORED_INVERSE_DEPTH_SINGLE)

REP_CODES = {r.name: int(r) for r in Representation}
REP_NAMES = {int(r): r.name for r in Representation}
REP_SIZES = {int(r): r.size for r in Representation}


def rep_code(name):
    """Integer code of a representation name (case-insensitive, e.g. ``"ANCHORED_3D"``), code
    or :class:`Representation` member.

    Raises ``ValueError`` listing the valid names for an unknown name.
    """
    return int(Representation.parse(name))


def rep_name(code):
    """Name of a representation code (inverse of :func:`rep_code`)."""
    return Representation.parse(code).name


@njit(cache=True)
def rep_size(rep):
    """Error-state size of representation ``rep`` (1 for the single-depth one, else 3)."""
    if rep == ANCHORED_INVERSE_DEPTH_SINGLE:
        return 1
    if rep < 0 or rep > 5:
        raise ValueError("update.representations: unknown representation code (valid 0..5)")
    return 3


@njit(cache=True)
def is_anchored(rep):
    """True for the four anchored representations."""
    if rep < 0 or rep > 5:
        raise ValueError("update.representations: unknown representation code (valid 0..5)")
    return rep >= ANCHORED_3D


# ---------------------------------------------------------------------------------------------
# the point in its own frame (global for global reps, anchor camera for anchored reps)
# ---------------------------------------------------------------------------------------------
@njit(cache=True)
def _local_point_and_jac(rep, lam, bearing):
    """Point in the representation's frame and its Jacobian (3, rep_size) w.r.t. lambda."""
    p = np.empty(3)
    if rep == GLOBAL_3D or rep == ANCHORED_3D:
        J = np.eye(3)
        p[0] = lam[0]
        p[1] = lam[1]
        p[2] = lam[2]
    elif rep == GLOBAL_FULL_INVERSE_DEPTH or rep == ANCHORED_FULL_INVERSE_DEPTH:
        theta = lam[0]
        phi = lam[1]
        rho = lam[2]
        ct = math.cos(theta)
        st = math.sin(theta)
        cp = math.cos(phi)
        sp = math.sin(phi)
        p[0] = ct * sp / rho
        p[1] = st * sp / rho
        p[2] = cp / rho
        J = np.empty((3, 3))
        J[0, 0] = -st * sp / rho
        J[0, 1] = ct * cp / rho
        J[0, 2] = -ct * sp / (rho * rho)
        J[1, 0] = ct * sp / rho
        J[1, 1] = st * cp / rho
        J[1, 2] = -st * sp / (rho * rho)
        J[2, 0] = 0.0
        J[2, 1] = -sp / rho
        J[2, 2] = -cp / (rho * rho)
    elif rep == ANCHORED_MSCKF_INVERSE_DEPTH:
        alpha = lam[0]
        beta = lam[1]
        rho = lam[2]
        p[0] = alpha / rho
        p[1] = beta / rho
        p[2] = 1.0 / rho
        J = np.zeros((3, 3))
        J[0, 0] = 1.0 / rho
        J[0, 2] = -alpha / (rho * rho)
        J[1, 1] = 1.0 / rho
        J[1, 2] = -beta / (rho * rho)
        J[2, 2] = -1.0 / (rho * rho)
    elif rep == ANCHORED_INVERSE_DEPTH_SINGLE:
        rho = lam[0]
        J = np.empty((3, 1))
        for i in range(3):
            p[i] = bearing[i] / rho
            J[i, 0] = -bearing[i] / (rho * rho)
    else:
        raise ValueError("update.representations: unknown representation code (valid 0..5)")
    return p, J


def local_point_and_jacobian(rep, lam, bearing):
    """Public :func:`_local_point_and_jac`: the point in the representation's frame (the
    global frame for the global representations) and ``d p / d lambda``."""
    return _local_point_and_jac(rep, np.asarray(lam, dtype=np.float64),
                                np.asarray(bearing, dtype=np.float64))


@njit(cache=True)
def _local_point_to_lambda(rep, p, bearing):
    """Inverse of :func:`_local_point_and_jac` (value only)."""
    if rep == GLOBAL_3D or rep == ANCHORED_3D:
        lam = np.empty(3)
        lam[0] = p[0]
        lam[1] = p[1]
        lam[2] = p[2]
    elif rep == GLOBAL_FULL_INVERSE_DEPTH or rep == ANCHORED_FULL_INVERSE_DEPTH:
        lam = np.empty(3)
        rxy = math.sqrt(p[0] * p[0] + p[1] * p[1])
        lam[0] = math.atan2(p[1], p[0])
        lam[1] = math.atan2(rxy, p[2])
        lam[2] = 1.0 / math.sqrt(rxy * rxy + p[2] * p[2])
    elif rep == ANCHORED_MSCKF_INVERSE_DEPTH:
        lam = np.empty(3)
        lam[0] = p[0] / p[2]
        lam[1] = p[1] / p[2]
        lam[2] = 1.0 / p[2]
    elif rep == ANCHORED_INVERSE_DEPTH_SINGLE:
        lam = np.empty(1)
        bb = bearing[0] * bearing[0] + bearing[1] * bearing[1] + bearing[2] * bearing[2]
        bp = bearing[0] * p[0] + bearing[1] * p[1] + bearing[2] * p[2]
        lam[0] = bb / bp  # least-squares inverse depth along the fixed bearing
    else:
        raise ValueError("update.representations: unknown representation code (valid 0..5)")
    return lam


# ---------------------------------------------------------------------------------------------
# public kernels
# ---------------------------------------------------------------------------------------------
@njit(cache=True)
def representation_jacobians(rep, lam, R_GtoIa, p_IainG, R_ItoC, p_IinC, bearing):
    """``(p_FinG (3,), dpf_dlambda (3, rep_size), dpf_danchor (3,6), dpf_dextrinsic (3,6))``.

    ``dpf_danchor`` is w.r.t. the anchor clone ``[dtheta, dp]`` and ``dpf_dextrinsic`` w.r.t. the
    anchor camera's extrinsics ``[dtheta, dp]`` (left errors, see module docstring). Both are zero
    for global representations.
    """
    p_local, J_local = _local_point_and_jac(rep, lam, bearing)
    dpf_danchor = np.zeros((3, 6))
    dpf_dext = np.zeros((3, 6))
    if rep == GLOBAL_3D or rep == GLOBAL_FULL_INVERSE_DEPTH:
        return p_local, J_local, dpf_danchor, dpf_dext
    # R_CtoG = R_GtoIa^T R_ItoC^T
    R_CtoG = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R_CtoG[i, j] = (R_GtoIa[0, i] * R_ItoC[j, 0] + R_GtoIa[1, i] * R_ItoC[j, 1]
                            + R_GtoIa[2, i] * R_ItoC[j, 2])
    u = p_local - p_IinC             # p_FinCa - p_IinC
    v = mat3T_vec(R_ItoC, u)        # p_FinIa
    p_FinG = mat3_vec(R_CtoG, u) + p_IainG
    dpf_dlam = mat_mat(R_CtoG, J_local)
    # d/dtheta_anchor = -R_GtoIa^T [v]x ; d/dp_anchor = I
    A = -mat_mat(R_GtoIa.T.copy(), skew_x(v))
    # d/dtheta_ext = -R_CtoG [u]x ; d/dp_IinC = -R_CtoG
    B = -mat_mat(R_CtoG, skew_x(u))
    for i in range(3):
        for j in range(3):
            dpf_danchor[i, j] = A[i, j]
            dpf_dext[i, j] = B[i, j]
            dpf_dext[i, 3 + j] = -R_CtoG[i, j]
        dpf_danchor[i, 3 + i] = 1.0
    return p_FinG, dpf_dlam, dpf_danchor, dpf_dext


@njit(cache=True)
def global_from_lambda(rep, lam, R_GtoIa, p_IainG, R_ItoC, p_IinC, bearing):
    """Global feature position ``p_FinG (3,)`` of ``lam`` (see :func:`representation_jacobians`)."""
    p_local, _ = _local_point_and_jac(rep, lam, bearing)
    if rep == GLOBAL_3D or rep == GLOBAL_FULL_INVERSE_DEPTH:
        return p_local
    p_FinIa = mat3T_vec(R_ItoC, p_local - p_IinC)
    return mat3T_vec(R_GtoIa, p_FinIa) + p_IainG


@njit(cache=True)
def anchor_point_from_global(p_FinG, R_GtoIa, p_IainG, R_ItoC, p_IinC):
    """``p_FinCa = R_ItoC R_GtoIa (p_FinG - p_IainG) + p_IinC`` (point in the anchor camera)."""
    return mat3_vec(R_ItoC, mat3_vec(R_GtoIa, p_FinG - p_IainG)) + p_IinC


@njit(cache=True)
def lambda_from_global(rep, p_FinG, R_GtoIa, p_IainG, R_ItoC, p_IinC, bearing):
    """Representation parameters ``lambda (rep_size,)`` of the global point ``p_FinG``.

    For the single-depth representation ``rho = 1 / (b . p_FinCa)`` along the given unit bearing.
    """
    if rep == GLOBAL_3D or rep == GLOBAL_FULL_INVERSE_DEPTH:
        return _local_point_to_lambda(rep, p_FinG, bearing)
    p_FinCa = anchor_point_from_global(p_FinG, R_GtoIa, p_IainG, R_ItoC, p_IinC)
    return _local_point_to_lambda(rep, p_FinCa, bearing)


@njit(cache=True)
def bearing_from_global(p_FinG, R_GtoIa, p_IainG, R_ItoC, p_IinC):
    """Unit bearing ``b = p_FinCa / |p_FinCa|`` of ``p_FinG`` in the anchor camera frame."""
    p = anchor_point_from_global(p_FinG, R_GtoIa, p_IainG, R_ItoC, p_IinC)
    return p / math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
