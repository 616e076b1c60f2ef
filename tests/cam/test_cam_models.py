"""Camera models vs OpenCV (projectPoints / undistortPoints, fisheye variants) and finite differences."""
import subprocess
import sys

import cv2
import numpy as np
import pytest
from numba import njit

from openvins_py.cam import (
    MODEL_EQUI,
    MODEL_RADTAN,
    CamBase,
    CamEqui,
    CamRadtan,
    make_camera,
)
from openvins_py.cam import kernels as ck

EUROC_INTR = [458.654, 457.296, 367.215, 248.375]
EUROC_DIST = [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
EUROC_RES = [752, 480]
TUMVI_INTR = [190.978, 190.973, 254.932, 256.897]
TUMVI_DIST = [0.0034003, 0.00071, -0.0020463, 0.000202]
TUMVI_RES = [512, 512]

CV_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-15)


@pytest.fixture(scope="module")
def radtan():
    return make_camera("radtan", EUROC_INTR, EUROC_DIST, EUROC_RES)


@pytest.fixture(scope="module")
def equi():
    return make_camera("equidistant", TUMVI_INTR, TUMVI_DIST, TUMVI_RES)


def _pixel_grid(cam, nu, nv):
    """Dense grid spanning the whole image up to the outer pixel borders (-0.5 .. w-0.5)."""
    u, v = np.meshgrid(np.linspace(-0.5, cam.width - 0.5, nu), np.linspace(-0.5, cam.height - 0.5, nv))
    return np.stack([u.ravel(), v.ravel()], axis=1)


def _all_pixels(cam):
    u, v = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
    return np.stack([u.ravel(), v.ravel()], axis=1)


def _random_pixels(cam, n, seed):
    rng = np.random.default_rng(seed)
    uv = rng.uniform([-0.5, -0.5], [cam.width - 0.5, cam.height - 0.5], size=(n, 2))
    corners = np.array(
        [[-0.5, -0.5], [cam.width - 0.5, -0.5], [-0.5, cam.height - 0.5], [cam.width - 0.5, cam.height - 0.5]]
    )
    return np.vstack([uv, corners, [cam.cx, cam.cy]])


def _fov_norm_points(cam, n, seed, max_theta_deg=None):
    """Normalized points whose pixels cover the image (valid ones only for the fisheye)."""
    uvn = cam.undistort(_random_pixels(cam, n, seed))
    uvn = uvn[np.isfinite(uvn[:, 0])]
    if max_theta_deg is not None:
        theta = np.degrees(np.arctan(np.hypot(uvn[:, 0], uvn[:, 1])))
        uvn = uvn[theta < max_theta_deg]
    return uvn


def _homogeneous(uvn):
    return np.concatenate([uvn, np.ones((len(uvn), 1))], axis=1).reshape(-1, 1, 3)


# ------------------------------------------------------------------------------ distort vs OpenCV
def test_radtan_distort_matches_cv2_projectPoints(radtan):
    uvn = _fov_norm_points(radtan, 4000, seed=1)
    assert len(uvn) == 4005  # every pixel, corners included, is invertible for EuRoC
    ref, _ = cv2.projectPoints(_homogeneous(uvn), np.zeros(3), np.zeros(3), radtan.K, radtan.D)
    err = np.abs(radtan.distort(uvn) - ref.reshape(-1, 2))
    assert err.max() < 1e-9


def test_equi_distort_matches_cv2_fisheye_projectPoints(equi):
    uvn = _fov_norm_points(equi, 4000, seed=2)
    # plus directly sampled rays out to 89 degrees in all directions, and the principal point
    rng = np.random.default_rng(3)
    theta = rng.uniform(0.0, np.radians(89.0), 2000)
    phi = rng.uniform(-np.pi, np.pi, 2000)
    rays = np.tan(theta)[:, None] * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    uvn = np.vstack([uvn, rays, [[0.0, 0.0], [1e-9, -1e-9]]])
    assert len(uvn) > 5000
    ref, _ = cv2.fisheye.projectPoints(_homogeneous(uvn), np.zeros(3), np.zeros(3), equi.K, equi.D)
    err = np.abs(equi.distort(uvn) - ref.reshape(-1, 2))
    assert err.max() < 1e-9
    assert np.all(np.isfinite(equi.distort(np.zeros(2))))


# ------------------------------------------------------------------------------ undistort
def test_radtan_undistort_matches_cv2_undistortPoints(radtan):
    uv = np.vstack([_pixel_grid(radtan, 120, 80), _random_pixels(radtan, 1000, seed=4)])
    ours = radtan.undistort(uv)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), radtan.K, radtan.D, criteria=CV_CRITERIA).reshape(-1, 2)
    assert np.all(np.isfinite(ours))
    assert np.abs(ours - ref).max() < 1e-6
    # OpenCV's default 5 fixed-point iterations are far off in the corners; ours are not.
    ref5 = cv2.undistortPoints(uv.reshape(-1, 1, 2), radtan.K, radtan.D).reshape(-1, 2)
    assert np.abs(ours - ref5).max() > 1e-4


def test_equi_undistort_matches_cv2_fisheye_undistortPoints(equi):
    uv = np.vstack([_pixel_grid(equi, 100, 100), _random_pixels(equi, 1000, seed=5)])
    ours = equi.undistort(uv)
    ok = np.isfinite(ours[:, 0])
    theta = np.arctan(np.hypot(ours[ok, 0], ours[ok, 1]))
    ref = cv2.fisheye.undistortPoints(uv[ok].reshape(-1, 1, 2), equi.K, equi.D, criteria=CV_CRITERIA)
    ref = ref.reshape(-1, 2)
    r = np.hypot(ours[ok, 0], ours[ok, 1])
    # error relative to the ray's size (r grows like tan(theta) towards 90 degrees)
    assert (np.abs(ours[ok] - ref).max(axis=1) / (1.0 + r)).max() < 1e-6
    assert theta.max() > np.radians(89.0)


def test_radtan_roundtrip_every_pixel(radtan):
    uv = np.vstack([_all_pixels(radtan), _pixel_grid(radtan, 300, 200)])
    uvn = radtan.undistort(uv)
    assert np.all(np.isfinite(uvn))
    assert np.abs(radtan.distort(uvn) - uv).max() < 1e-6
    # convergence to 1e-12 in normalized coordinates (pixel residual / focal length)
    assert (np.abs(radtan.distort(uvn) - uv).max(axis=0) / [radtan.fx, radtan.fy]).max() < 1e-12


def test_equi_roundtrip_every_pixel_and_invalid_corners(equi):
    uv = np.vstack([_all_pixels(equi), _pixel_grid(equi, 300, 300)])
    uvn = equi.undistort(uv)
    ok = np.isfinite(uvn[:, 0])
    assert np.abs(equi.distort(uvn[ok]) - uv[ok]).max() < 1e-6
    assert (np.abs(equi.distort(uvn[ok]) - uv[ok]).max(axis=0) / [equi.fx, equi.fy]).max() < 1e-12
    # valid exactly where the distorted radius is below theta_d(90 deg)
    k1, k2, k3, k4 = equi.D
    t = np.pi / 2
    theta_d_max = t * (1 + k1 * t**2 + k2 * t**4 + k3 * t**6 + k4 * t**8)
    rd = np.hypot((uv[:, 0] - equi.cx) / equi.fx, (uv[:, 1] - equi.cy) / equi.fy)
    assert np.all(ok[rd < theta_d_max * 0.9999])
    assert not np.any(ok[rd > theta_d_max])
    assert np.all(np.isnan(equi.undistort([0.0, 0.0])))  # image corner is beyond 90 degrees
    np.testing.assert_array_equal(equi.undistort([equi.cx, equi.cy]), [0.0, 0.0])


def test_undistort_inverts_distort(radtan, equi):
    for cam, seed in ((radtan, 6), (equi, 7)):
        uvn = _fov_norm_points(cam, 2000, seed, max_theta_deg=85.0)
        back = cam.undistort(cam.distort(uvn))
        r = np.hypot(uvn[:, 0], uvn[:, 1])
        assert (np.abs(back - uvn).max(axis=1) / (1.0 + r)).max() < 1e-11


# ------------------------------------------------------------------------------ Jacobians vs FD
def _fd_dzn(cam, uvn, h=1e-6):
    J = np.empty((len(uvn), 2, 2))
    for j in range(2):
        d = np.zeros(2)
        d[j] = h
        J[:, :, j] = (cam.distort(uvn + d) - cam.distort(uvn - d)) / (2 * h)
    return J


def _fd_dzeta(cam, uvn):
    base = cam.calib
    J = np.empty((len(uvn), 2, 8))
    for j in range(8):
        h = 1e-6 * max(1.0, abs(base[j]))
        plus = base.copy()
        minus = base.copy()
        plus[j] += h
        minus[j] -= h
        cam_p = type(cam)(plus[:4], plus[4:], [cam.width, cam.height])
        cam_m = type(cam)(minus[:4], minus[4:], [cam.width, cam.height])
        J[:, :, j] = (cam_p.distort(uvn) - cam_m.distort(uvn)) / (2 * h)
    return J


def _assert_jac_close(J, J_fd, rtol=1e-6):
    # relative per entry, with a floor of 1e-6 of each column's largest value (FD rounding noise)
    floor = np.abs(J).max(axis=(0, 1), keepdims=True)
    err = np.abs(J - J_fd)
    bad = err > rtol * (np.abs(J) + floor) + 1e-12
    assert not bad.any(), f"max err {err.max():.3e} at {np.argwhere(bad)[:5]}"


def _jacobian_points(cam, seed):
    uvn = _fov_norm_points(cam, 300, seed, max_theta_deg=80.0)
    tiny = np.array([[0.0, 0.0], [1e-9, 2e-9], [-3e-7, 1e-7], [2e-6, -1e-6], [1e-4, 3e-4], [-1e-3, 2e-3]])
    return np.ascontiguousarray(np.vstack([uvn, tiny]))


@pytest.mark.parametrize("which", ["radtan", "equi"])
def test_jacobians_match_finite_differences(which, radtan, equi):
    cam = radtan if which == "radtan" else equi
    uvn = _jacobian_points(cam, seed=8)
    H_dzn, H_dzeta = cam.jacobians(uvn)
    assert H_dzn.shape == (len(uvn), 2, 2) and H_dzeta.shape == (len(uvn), 2, 8)
    assert np.all(np.isfinite(H_dzn)) and np.all(np.isfinite(H_dzeta))
    _assert_jac_close(H_dzn, _fd_dzn(cam, uvn))
    _assert_jac_close(H_dzeta, _fd_dzeta(cam, uvn))


def test_equi_jacobian_at_principal_point_is_focal_diagonal(equi):
    H_dzn, H_dzeta = equi.jacobians(np.zeros(2))
    np.testing.assert_allclose(H_dzn, np.diag([equi.fx, equi.fy]), rtol=1e-15)
    np.testing.assert_allclose(H_dzeta[:, 2:4], np.eye(2))
    assert np.all(H_dzeta[:, [0, 1, 4, 5, 6, 7]] == 0.0)
    # continuity across the series branch (r = 1e-6)
    a, _ = equi.jacobians([0.999e-6, 0.0])
    b, _ = equi.jacobians([1.001e-6, 0.0])
    np.testing.assert_allclose(a, b, rtol=1e-12)


def test_jacobian_fd_detects_wrong_formula(radtan):
    # The test's tolerance must catch a typical slip, e.g. the p1/p2 term swapped on dv/dyn.
    uvn = _jacobian_points(radtan, seed=9)
    H_dzn, _ = radtan.jacobians(uvn)
    k1, k2, p1, p2 = radtan.D
    wrong = H_dzn.copy()
    wrong[:, 1, 1] += radtan.fy * (2 * p2 * uvn[:, 0] + 4 * p2 * uvn[:, 0] - 6 * p1 * uvn[:, 1] + 2 * p1 * uvn[:, 1])
    with pytest.raises(AssertionError):
        _assert_jac_close(wrong, _fd_dzn(radtan, uvn))


# ------------------------------------------------------------------------------ point kernels
@njit(cache=True)
def _dispatch_in_numba(model_code, uvn, calib):
    out = np.empty((uvn.shape[0], 14))
    for i in range(uvn.shape[0]):
        z = ck.distort_point(model_code, uvn[i], calib)
        back = ck.undistort_point(model_code, z, calib)
        H1, H2 = ck.jacobians_point(model_code, uvn[i], calib)
        out[i, 0:2] = z
        out[i, 2:4] = back
        out[i, 4:6] = H1[0]
        out[i, 6:8] = H1[1]
        out[i, 8:14] = H2[0, 2:8]
    return out


@pytest.mark.parametrize("which", ["radtan", "equi"])
def test_point_and_batched_kernels_agree(which, radtan, equi):
    cam = radtan if which == "radtan" else equi
    uvn = _jacobian_points(cam, seed=10)[::10].copy()
    calib = cam.calib
    if which == "radtan":
        dp, up, jp = ck.radtan_distort_point, ck.radtan_undistort_point, ck.radtan_jacobians_point
        db, ub, jb = ck.radtan_distort, ck.radtan_undistort, ck.radtan_jacobians
        code = MODEL_RADTAN
    else:
        dp, up, jp = ck.equi_distort_point, ck.equi_undistort_point, ck.equi_jacobians_point
        db, ub, jb = ck.equi_distort, ck.equi_undistort, ck.equi_jacobians
        code = MODEL_EQUI
    assert cam.model_code == code
    z_b = db(uvn, calib)
    n_b = ub(z_b, calib)
    H1_b, H2_b = jb(uvn, calib)
    # The same formulas per point: equal up to rounding. Vectorized loops may call vector
    # math routines (SVML, where Numba finds it) that round atan/sqrt differently from the
    # scalar ones by an ulp or two; the undistortion iterates to a fixed point at ~1e-12
    # relative. Pixels ~1e2-1e3, normalized coordinates ~1.
    def same(a, b):
        b = np.asarray(b)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(b).max()))

    for i in range(len(uvn)):
        same(dp(uvn[i], calib), z_b[i])
        same(up(z_b[i], calib), n_b[i])
        H1, H2 = jp(uvn[i], calib)
        same(H1, H1_b[i])
        same(H2, H2_b[i])
        same(ck.distort_point(code, uvn[i], calib), z_b[i])
        # single-point class API returns the single-point shape
        same(cam.distort(uvn[i]), z_b[i])
        assert cam.distort(uvn[i]).shape == (2,)
        assert cam.jacobians(uvn[i])[1].shape == (2, 8)
    out = _dispatch_in_numba(code, uvn, calib)
    same(out[:, 0:2], z_b)
    same(out[:, 2:4], n_b)
    same(out[:, 4:8], H1_b.reshape(-1, 4))
    same(out[:, 8:14], H2_b[:, 0, 2:8])


def test_dispatch_rejects_unknown_model_code():
    with pytest.raises(ValueError, match="model_code"):
        ck.distort_point(7, np.zeros(2), np.array(EUROC_INTR + EUROC_DIST))


# ------------------------------------------------------------------------------ class API
def test_properties_and_set_value(radtan):
    cam = CamRadtan(EUROC_INTR, EUROC_DIST, EUROC_RES)
    assert cam.model_name == "radtan" and CamEqui.model_name == "equidistant"
    assert (cam.width, cam.height) == (752, 480)
    np.testing.assert_array_equal(cam.K, [[458.654, 0, 367.215], [0, 457.296, 248.375], [0, 0, 1]])
    np.testing.assert_array_equal(cam.D, EUROC_DIST)
    c = cam.calib
    c[0] = 1.0  # a copy: the camera must not change
    assert cam.fx == 458.654
    new = np.array(EUROC_INTR + EUROC_DIST) * 1.01
    cam.set_value(new)
    np.testing.assert_array_equal(cam.calib, new)
    assert cam.cy == new[3]
    np.testing.assert_allclose(cam.distort(cam.undistort([100.0, 50.0])), [100.0, 50.0], atol=1e-9)
    assert isinstance(make_camera("fisheye", TUMVI_INTR, TUMVI_DIST, TUMVI_RES), CamEqui)
    assert isinstance(make_camera(" RadTan ", EUROC_INTR, EUROC_DIST, EUROC_RES), CamRadtan)


def test_in_image(radtan):
    uv = np.array([[0.0, 0.0], [751.9, 479.9], [752.0, 10.0], [-0.1, 10.0], [10.0, 480.0], [np.nan, 5.0]])
    np.testing.assert_array_equal(radtan.in_image(uv), [True, True, False, False, False, False])
    np.testing.assert_array_equal(radtan.in_image(uv, border=5), [False] * 6)
    assert radtan.in_image([5.0, 5.0], border=5) is True
    assert radtan.in_image([4.9, 5.0], border=5) is False


@pytest.mark.parametrize(
    "args, match",
    [
        (("pinhole", EUROC_INTR, EUROC_DIST, EUROC_RES), "equidistant.*fisheye.*radtan"),
        (("radtan", EUROC_INTR[:3], EUROC_DIST, EUROC_RES), "intrinsics"),
        (("radtan", EUROC_INTR, EUROC_DIST + [0.1], EUROC_RES), "distortion"),
        (("radtan", EUROC_INTR, [np.nan, 0, 0, 0], EUROC_RES), "finite"),
        (("radtan", [-1.0, 400, 300, 200], EUROC_DIST, EUROC_RES), "focal"),
        (("radtan", EUROC_INTR, EUROC_DIST, [752, -480]), "resolution"),
        (("equidistant", TUMVI_INTR, TUMVI_DIST, [512.5, 512]), "resolution"),
        (("radtan", "abcd", EUROC_DIST, EUROC_RES), "intrinsics"),
    ],
)
def test_invalid_construction(args, match):
    with pytest.raises(ValueError, match=match):
        make_camera(*args)


def test_invalid_points_and_values(radtan):
    for bad in (np.zeros(3), np.zeros((4, 3)), np.zeros((2, 2, 2))):
        with pytest.raises(ValueError, match="shape"):
            radtan.distort(bad)
        with pytest.raises(ValueError, match="shape"):
            radtan.undistort(bad)
        with pytest.raises(ValueError, match="shape"):
            radtan.jacobians(bad)
    with pytest.raises(ValueError, match="calib"):
        radtan.set_value(np.zeros(7))
    with pytest.raises(ValueError, match="focal"):
        CamRadtan(EUROC_INTR, EUROC_DIST, EUROC_RES).set_value([0.0, 1, 1, 1, 0, 0, 0, 0])
    with pytest.raises(TypeError, match="abstract"):
        CamBase(EUROC_INTR, EUROC_DIST, EUROC_RES)


def test_import_compiles_nothing():
    code = (
        "import openvins_py.cam as c\n"
        "from openvins_py.cam import kernels as k\n"
        "c.make_camera('radtan', [1, 1, 0, 0], [0, 0, 0, 0], [2, 2])\n"
        "fs = [getattr(k, n) for n in dir(k) if hasattr(getattr(k, n), 'signatures')]\n"
        "assert len(fs) > 10 and all(len(f.signatures) == 0 for f in fs), 'compiled at import'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=600)  # hang guard only
