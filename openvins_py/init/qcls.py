"""Gravity-magnitude-constrained least squares (initialization report, Section 3.5).

Problem (Eqs. 31-32): ``min ||A1 x1 + A2 g - b||^2`` subject to ``||g|| = g_mag``. Eliminating
``x1`` gives ``min g^T D g - 2 d^T g`` (Eqs. 34-37) with
``D = A2^T P A2``, ``d = A2^T P b``, ``P = I - A1 (A1^T A1)^-1 A1^T``. The stationarity
condition ``(D - lambda I) g = d`` together with the constraint yields the sixth-order
polynomial of Eq. (42), ``p(lambda) = det((D - lambda I)^2 - d d^T / g_mag^2)``.

Symbolic derivation of Eq. (42), done once by hand (no runtime algebra). With
``A(lambda) = D - lambda I`` and ``u = d / g_mag``, the matrix determinant lemma gives
``det(A^2 - u u^T) = det(A)^2 - u^T adj(A)^2 u``, a polynomial identity valid for every
``lambda``. For a symmetric 3x3 ``D`` with invariants ``c2 = tr D``,
``c1 = (tr(D)^2 - tr(D^2)) / 2`` and ``c0 = det D``, Cayley-Hamilton gives

    det(D - lambda I)  = -(lambda^3 - c2 lambda^2 + c1 lambda - c0)
    adj(D - lambda I)  = lambda^2 I + lambda (D - c2 I) + adj(D),
    adj(D)             = D^2 - c2 D + c1 I.

With ``a = d``, ``e = (D - c2 I) d``, ``f = adj(D) d``:
``||adj(A) d||^2 = |a|^2 l^4 + 2 a.e l^3 + (|e|^2 + 2 a.f) l^2 + 2 e.f l + |f|^2``, and the
coefficients of ``p`` (highest degree first) are written out in :func:`qcls_polynomial`.
The roots are the eigenvalues of the companion matrix; the optimum is the smallest real root
(Gander, Golub, von Matt 1989): it is the only root below the smallest eigenvalue of ``D``,
where the secular function ``||(D - lambda I)^-1 d|| - g_mag`` is monotone.
"""
import numpy as np

# Imaginary part (relative to the root scale) below which a companion eigenvalue is real.
_REAL_ROOT_TOL = 1e-6


def qcls_polynomial(D, d, g_mag):
    """Coefficients ``[p6, ..., p0]`` (highest degree first, ``p6 = 1``) of Eq. (42)."""
    D = np.asarray(D, dtype=np.float64)
    d = np.asarray(d, dtype=np.float64)
    c2 = np.trace(D)
    c1 = 0.5 * (c2 * c2 - np.trace(D @ D))
    c0 = np.linalg.det(D)
    adjD = D @ D - c2 * D + c1 * np.eye(3)
    a = d
    e = (D - c2 * np.eye(3)) @ d
    f = adjD @ d
    s = 1.0 / (g_mag * g_mag)
    aa, ae, ee, af, ef, ff = a @ a, a @ e, e @ e, a @ f, e @ f, f @ f
    return np.array([
        1.0,
        -2.0 * c2,
        c2 * c2 + 2.0 * c1 - s * aa,
        -2.0 * c0 - 2.0 * c2 * c1 - 2.0 * s * ae,
        c1 * c1 + 2.0 * c2 * c0 - s * (ee + 2.0 * af),
        -2.0 * c1 * c0 - 2.0 * s * ef,
        c0 * c0 - s * ff,
    ])


def companion_roots(coeffs):
    """Roots of a polynomial (highest degree first) as eigenvalues of its companion matrix."""
    c = np.asarray(coeffs, dtype=np.float64)
    c = c / c[0]
    n = c.size - 1
    C = np.zeros((n, n))
    C[0, :] = -c[1:]
    C[1:, :-1] = np.eye(n - 1)
    return np.linalg.eigvals(C)


def _secular_solution(mu, dt, lam):
    # (D - lam I)^-1 d in the eigenbasis of D
    return dt / (mu - lam)


def solve_qcls_reduced(D, d, g_mag, newton_iters=50):
    """Solve ``min g^T D g - 2 d^T g`` s.t. ``||g|| = g_mag`` (Eqs. 34-35).

    Returns ``(g, lam, info)``: ``g = (D - lam I)^-1 d`` for the smallest admissible real root
    ``lam`` of Eq. (42), refined by Newton on the secular equation
    ``1/||g(lam)|| = 1/g_mag``, which is nearly linear in ``lam`` for ``lam < min eig(D)``.
    ``info`` holds the roots, the polynomial and the chosen raw root.
    """
    D = 0.5 * (np.asarray(D, dtype=np.float64) + np.asarray(D, dtype=np.float64).T)
    d = np.asarray(d, dtype=np.float64)
    # Scale to unit-size coefficients: g is invariant under (D, d, lam) -> (D, d, lam) / s.
    s = max(np.trace(D) / 3.0, np.linalg.norm(d) / g_mag, 1e-300)
    Ds, ds = D / s, d / s
    coeffs = qcls_polynomial(Ds, ds, g_mag)
    roots = companion_roots(coeffs)
    scale = max(1.0, np.max(np.abs(roots)))
    real = np.sort(roots[np.abs(roots.imag) <= _REAL_ROOT_TOL * scale].real)
    mu, V = np.linalg.eigh(Ds)
    dt = V.T @ ds
    # Coefficients in the unscaled lambda: p(lam) = s^6 p_s(lam / s).
    info = {"coeffs": coeffs * s ** np.arange(7), "roots": roots * s, "scale": s}
    # Region of the global optimum: lam < mu_min (the secular function is monotone there).
    upper = mu[0]
    lam0 = None
    for r in real:
        if r < upper + 1e-9 * scale:
            lam0 = r
            break
    if lam0 is None:
        # No real root reported below mu_min (round-off): start from the unconstrained side.
        lam0 = upper - np.linalg.norm(ds) / g_mag
    hard_case = abs(dt[0]) <= 1e-12 * max(1.0, np.linalg.norm(dt))
    lam = min(lam0, upper - 1e-15 * scale)
    if not hard_case:
        for _ in range(newton_iters):
            x = _secular_solution(mu, dt, lam)
            nx = np.linalg.norm(x)
            # phi(lam) = 1/||x|| - 1/g_mag ; dphi/dlam = -(x^T x')/||x||^3, x' = x / (mu - lam)
            dnx = (x @ (x / (mu - lam))) / nx
            phi = 1.0 / nx - 1.0 / g_mag
            step = phi / (-dnx / (nx * nx))
            lam_new = lam - step
            if lam_new >= upper:
                lam_new = 0.5 * (lam + upper)
            if abs(lam_new - lam) <= 1e-15 * max(1.0, abs(lam)):
                lam = lam_new
                break
            lam = lam_new
        g = V @ _secular_solution(mu, dt, lam)
    else:
        # Hard case: d has no component on the smallest eigenvector; lam = mu_min and the
        # missing length lies along that eigenvector.
        lam = upper
        x = np.zeros(3)
        x[1:] = dt[1:] / (mu[1:] - lam)
        rest = g_mag * g_mag - x @ x
        x[0] = np.sqrt(max(rest, 0.0))
        g = V @ x
    info["lambda_raw"] = lam0 * s
    info["hard_case"] = bool(hard_case)
    return g, lam * s, info


def reduce_linear_system(A1, A2, b):
    """``(D, d, Q1, R1)`` of Eqs. (36)-(37) via a QR factorization of ``A1``."""
    Q1, R1 = np.linalg.qr(A1, mode='reduced')
    A2p = A2 - Q1 @ (Q1.T @ A2)
    bp = b - Q1 @ (Q1.T @ b)
    D = A2p.T @ A2p
    d = A2p.T @ bp
    return 0.5 * (D + D.T), d, Q1, R1


def solve_qcls(A1, A2, b, g_mag):
    """Constrained least squares of Eqs. (31)-(32); returns ``(x1, g, lam, info)`` with
    ``x1 = (A1^T A1)^-1 A1^T (b - A2 g)`` (Eq. 43)."""
    D, d, Q1, R1 = reduce_linear_system(A1, A2, b)
    g, lam, info = solve_qcls_reduced(D, d, g_mag)
    x1 = np.linalg.solve(R1, Q1.T @ (b - A2 @ g))
    info["D"] = D
    info["d"] = d
    return x1, g, lam, info


def gravity_aligned_rotation(g_inI):
    """``R_GtoI`` whose global z axis is along ``g_inI`` (Eqs. 46-49).

    The global x axis is the IMU x axis projected onto the horizontal plane (Gram-Schmidt);
    when the IMU x axis is within ~6 deg of vertical the IMU y axis is used instead.
    """
    g_inI = np.asarray(g_inI, dtype=np.float64)
    z = g_inI / np.linalg.norm(g_inI)
    e = np.array([1.0, 0.0, 0.0])
    x = e - z * (z @ e)
    if np.linalg.norm(x) < 0.1:
        e = np.array([0.0, 1.0, 0.0])
        x = e - z * (z @ e)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, z])
