"""QCLS (report Section 3.5) against direct determinants, np.roots and a dense sphere search."""
import numpy as np
import pytest

from openvins_py.init.qcls import (companion_roots, gravity_aligned_rotation, qcls_polynomial,
                                   reduce_linear_system, solve_qcls, solve_qcls_reduced)

G_MAG = 9.81


def _random_problem(rng, cond=10.0):
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    D = Q @ np.diag(np.geomspace(1.0, cond, 3) * rng.uniform(0.5, 2.0)) @ Q.T
    d = rng.normal(0, 20.0, 3)
    return D, d


def _fibonacci_sphere(n):
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = np.pi * (1 + 5 ** 0.5) * i
    return np.column_stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)])


def test_polynomial_equals_the_determinant_of_eq42():
    rng = np.random.default_rng(0)
    for _ in range(5):
        D, d = _random_problem(rng)
        c = qcls_polynomial(D, d, G_MAG)
        assert c[0] == 1.0
        for lam in rng.normal(0, 5, 6):
            M = (D - lam * np.eye(3)) @ (D - lam * np.eye(3)) - np.outer(d, d) / G_MAG ** 2
            ref = np.linalg.det(M)
            assert np.polyval(c, lam) == pytest.approx(ref, rel=1e-9, abs=1e-9)


def test_companion_roots_equal_numpy_roots():
    rng = np.random.default_rng(1)
    c = np.concatenate([[1.0], rng.normal(size=6)])
    np.testing.assert_allclose(np.sort_complex(companion_roots(c)), np.sort_complex(np.roots(c)),
                               atol=1e-10)


def _sphere_search(D, d, g):
    dirs = _fibonacci_sphere(200000)
    gs = g * dirs
    cost = np.einsum('ij,jk,ik->i', gs, D, gs) - 2 * gs @ d
    i = int(np.argmin(cost))
    # local refinement around the best grid point (tangent-plane Newton-free search)
    best = dirs[i]
    step = 0.01
    for _ in range(60):
        u = np.cross(best, [1.0, 0.0, 0.0])
        if np.linalg.norm(u) < 0.1:
            u = np.cross(best, [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        w = np.cross(best, u)
        a, b = np.meshgrid(np.linspace(-step, step, 21), np.linspace(-step, step, 21))
        cand = best + a.reshape(-1, 1) * u + b.reshape(-1, 1) * w
        cand /= np.linalg.norm(cand, axis=1, keepdims=True)
        gc = g * cand
        cc = np.einsum('ij,jk,ik->i', gc, D, gc) - 2 * gc @ d
        best = cand[int(np.argmin(cc))]
        step *= 0.7
    gb = g * best
    return gb, gb @ D @ gb - 2 * gb @ d


@pytest.mark.parametrize("seed", [2, 3, 4, 5])
def test_qcls_satisfies_the_constraint_and_matches_a_dense_sphere_search(seed):
    rng = np.random.default_rng(seed)
    D, d = _random_problem(rng, cond=[3.0, 30.0, 300.0, 3000.0][seed - 2])
    g, lam, info = solve_qcls_reduced(D, d, G_MAG)
    assert abs(np.linalg.norm(g) - G_MAG) < 1e-9
    # stationarity (D - lam I) g = d and lam below the smallest eigenvalue of D
    np.testing.assert_allclose((D - lam * np.eye(3)) @ g, d, atol=1e-8 * np.linalg.norm(d))
    assert lam <= np.linalg.eigvalsh(D)[0] + 1e-9
    # lam is (close to) a root of Eq. (42)
    assert abs(np.polyval(info["coeffs"], lam)) < 1e-6 * np.max(np.abs(info["coeffs"])) * max(
        1.0, abs(lam)) ** 6
    gb, cb = _sphere_search(D, d, G_MAG)
    cost = g @ D @ g - 2 * g @ d
    assert cost <= cb + 1e-9 * abs(cb)
    ang = np.degrees(np.arccos(np.clip(g @ gb / G_MAG ** 2, -1, 1)))
    assert ang < 0.01


def test_qcls_recovers_exact_gravity_from_a_consistent_system():
    rng = np.random.default_rng(6)
    A1 = rng.normal(size=(60, 9))
    A2 = rng.normal(size=(60, 3))
    x1 = rng.normal(size=9)
    g_true = G_MAG * np.array([0.3, -0.4, 0.866]) / np.linalg.norm([0.3, -0.4, 0.866])
    b = A1 @ x1 + A2 @ g_true
    x1_hat, g_hat, lam, _ = solve_qcls(A1, A2, b, G_MAG)
    np.testing.assert_allclose(g_hat, g_true, atol=1e-9)
    np.testing.assert_allclose(x1_hat, x1, atol=1e-9)
    assert abs(lam) < 1e-8
    # D and d of Eqs. (36)-(37) against the explicit projector
    D, d, _, _ = reduce_linear_system(A1, A2, b)
    Pm = np.eye(60) - A1 @ np.linalg.solve(A1.T @ A1, A1.T)
    np.testing.assert_allclose(D, A2.T @ Pm @ A2, atol=1e-9)
    np.testing.assert_allclose(d, A2.T @ Pm @ b, atol=1e-9)


def test_qcls_with_noise_beats_the_unconstrained_direction():
    rng = np.random.default_rng(8)
    A1 = rng.normal(size=(40, 6))
    A2 = rng.normal(size=(40, 3)) * 0.1
    g_true = np.array([0.0, 0.0, G_MAG])
    b = A1 @ rng.normal(size=6) + A2 @ g_true + rng.normal(0, 0.05, 40)
    x1, g, lam, _ = solve_qcls(A1, A2, b, G_MAG)
    assert abs(np.linalg.norm(g) - G_MAG) < 1e-9
    full = np.linalg.lstsq(np.hstack([A1, A2]), b, rcond=None)[0]
    r_c = np.hstack([A1, A2]) @ np.concatenate([x1, g]) - b
    # any other feasible point (unconstrained direction rescaled) has a larger cost
    g_u = G_MAG * full[6:] / np.linalg.norm(full[6:])
    x_u = np.linalg.lstsq(A1, b - A2 @ g_u, rcond=None)[0]
    r_u = A1 @ x_u + A2 @ g_u - b
    assert r_c @ r_c <= r_u @ r_u + 1e-12


def test_gravity_aligned_rotation():
    rng = np.random.default_rng(9)
    for _ in range(5):
        g = rng.normal(size=3)
        R = gravity_aligned_rotation(g)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(R @ np.array([0, 0, 1.0]), g / np.linalg.norm(g), atol=1e-12)
        # yaw zero: the global x axis (in I) lies in the plane of the IMU x axis and gravity
        assert abs(np.cross(g, [1.0, 0, 0]) @ R[:, 0]) < 1e-9
        assert R[0, 0] > 0
