"""Triangulation kernels and FeatureInitializer against independent references."""
import numpy as np
import pytest
from scipy.optimize import least_squares

from openvins_py.feat import (Feature, FeatureInitializerOptions, StackedClones, kernels,
                              triangulate_features)

from _single_feature import SingleFeatureInitializer as FeatureInitializer

PIXEL_SIGMA = 1.0 / 460.0  # 1 px at a 460 px focal length, in normalized coordinates


# ------------------------------------------------------------------ synthetic scenes
def _look_at(center, target, rng, jitter=0.05):
    """R_GtoC of a camera at ``center`` whose optical axis points near ``target``."""
    z = target - center
    z = z / np.linalg.norm(z) + rng.normal(scale=jitter, size=3)
    z /= np.linalg.norm(z)
    tmp = rng.normal(size=3)
    x = np.cross(tmp, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.vstack([x, y, z])  # rows = camera axes in G, i.e. R_GtoC


def _scene(rng, n_poses=8, dist=None, spread=1.0, n_cams=1, same_position=False):
    """A point 1-20 m away from a cluster of camera poses.

    Returns (p_FinG, clonesCAM, times). Camera 1 (if any) is rigidly offset from camera 0.
    """
    if dist is None:
        dist = rng.uniform(1.0, 20.0)
    p_F = rng.uniform(-2, 2, 3)
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    base = p_F - dist * u
    times = 1000.0 + 0.05 * np.arange(n_poses)
    clones = {c: {} for c in range(n_cams)}
    stereo_offset = np.array([0.11, 0.0, 0.0])
    for t in times:
        c0 = base if same_position else base + rng.uniform(-spread, spread, 3)
        R0 = _look_at(c0, p_F, rng)
        clones[0][t] = (R0, c0)
        for c in range(1, n_cams):
            clones[c][t] = (R0, c0 + R0.T @ (c * stereo_offset))
    return p_F, clones, times


def _feature(p_F, clones, rng, sigma=0.0, featid=0):
    feat = Feature(featid)
    for cam, poses in clones.items():
        for t, (R, p) in poses.items():
            pc = R @ (p_F - p)
            uvn = pc[:2] / pc[2] + rng.normal(scale=sigma, size=2) * (sigma > 0)
            feat.add_measurement(cam, t, 400 * uvn[0] + 320, 400 * uvn[1] + 240, uvn[0], uvn[1])
    return feat


def _stacks(feat, clones):
    """Independent NumPy construction of (R_AtoCi, p_AinCi, uv_norm, anchor_index)."""
    R_A, p_A = clones[feat.anchor_cam_id][feat.anchor_clone_timestamp]
    Rs, ps, uvs = [], [], []
    anchor_idx = None
    for cam in feat.timestamps:
        for t, uvn in zip(feat.timestamps[cam], feat.uvs_norm[cam]):
            R, p = clones[cam][t]
            if cam == feat.anchor_cam_id and t == feat.anchor_clone_timestamp:
                anchor_idx = len(Rs)
            Rs.append(R @ R_A.T)
            ps.append(R @ (p_A - p))
            uvs.append(uvn)
    return np.array(Rs), np.array(ps), np.array(uvs), anchor_idx


def _reproj_cost_G(p_FinG, feat, clones):
    cost = 0.0
    for cam in feat.timestamps:
        for t, uvn in zip(feat.timestamps[cam], feat.uvs_norm[cam]):
            R, p = clones[cam][t]
            pc = R @ (p_FinG - p)
            cost += np.sum((uvn - pc[:2] / pc[2]) ** 2)
    return cost


def _normal_equations(R, p, uvn):
    """The linear triangulation's 3x3 system in plain NumPy: ``(solution, A)``."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for Ri, pi, z in zip(R, p, uvn):
        bi = Ri.T @ np.array([z[0], z[1], 1.0])
        bi /= np.linalg.norm(bi)
        S = np.array([[0, -bi[2], bi[1]], [bi[2], 0, -bi[0]], [-bi[1], bi[0], 0]])
        Ai = S.T @ S
        A += Ai
        b += Ai @ (-Ri.T @ pi)
    return np.linalg.solve(A, b), A


def _options(**kw):
    return FeatureInitializerOptions(**kw)


# ------------------------------------------------------------------ kernels vs NumPy
def test_relative_poses_matches_numpy():
    rng = np.random.default_rng(0)
    p_F, clones, times = _scene(rng, n_poses=6, n_cams=2)
    sc = StackedClones(clones)
    idx = np.array([0, 3, 7, 11, 5], dtype=np.int64)
    R_A, p_A = kernels.relative_poses(sc.R_GtoC, sc.p_CinG, idx, 2)
    R_GtoA, p_AinG = sc.R_GtoC[2], sc.p_CinG[2]
    for j, k in enumerate(idx):
        np.testing.assert_allclose(R_A[j], sc.R_GtoC[k] @ R_GtoA.T, atol=1e-14)
        p_CiinA = R_GtoA @ (sc.p_CinG[k] - p_AinG)
        np.testing.assert_allclose(p_A[j], -(sc.R_GtoC[k] @ R_GtoA.T) @ p_CiinA, atol=1e-13)
    # Camera 1 rows follow camera 0 rows in time order.
    assert sc.offsets == {0: 0, 1: 6}
    np.testing.assert_array_equal(sc.times[1], times)


def test_linear_kernel_matches_numpy_normal_equations():
    rng = np.random.default_rng(1)
    p_F, clones, _ = _scene(rng, n_poses=7, dist=6.0)
    feat = _feature(p_F, clones, rng, sigma=PIXEL_SIGMA)
    feat.anchor_cam_id, feat.anchor_clone_timestamp = 0, max(clones[0])
    R, p, uvn, _ = _stacks(feat, clones)
    p_ref, A = _normal_equations(R, p, uvn)
    p_kernel, cond = kernels.linear_triangulation(R, p, uvn)
    # the solutions differ by ~cond(A) * eps (cond(A) < 1e4, see the condition check)
    np.testing.assert_allclose(p_kernel, p_ref, rtol=1e-10)
    assert cond == pytest.approx(np.linalg.cond(A), rel=1e-6)


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(2)
    p_F, clones, _ = _scene(rng, n_poses=5, dist=4.0)
    feat = _feature(p_F, clones, rng, sigma=PIXEL_SIGMA)
    feat.anchor_cam_id, feat.anchor_clone_timestamp = 0, max(clones[0])
    R, p, uvn, _ = _stacks(feat, clones)
    x = np.array([0.1, -0.05, 0.3])
    res, H = kernels.inverse_depth_residual_jacobian(R, p, uvn, x)
    H_fd = np.zeros_like(H)
    for k in range(3):
        d = np.zeros(3)
        d[k] = 1e-6
        r_p, _ = kernels.inverse_depth_residual_jacobian(R, p, uvn, x + d)
        r_m, _ = kernels.inverse_depth_residual_jacobian(R, p, uvn, x - d)
        H_fd[:, k] = -(r_p - r_m) / 2e-6  # residual = z - h
    np.testing.assert_allclose(H, H_fd, rtol=1e-6, atol=1e-8)
    assert kernels.inverse_depth_cost(R, p, uvn, *x) == pytest.approx(res @ res, rel=1e-12)


# ------------------------------------------------------------------ accuracy
@pytest.mark.parametrize("seed", range(12))
def test_noise_free_recovery(seed):
    rng = np.random.default_rng(100 + seed)
    n_cams = 1 + seed % 2
    p_F, clones, _ = _scene(rng, n_cams=n_cams)
    init = FeatureInitializer(_options())
    for method in (init.single_triangulation, init.single_triangulation_1d):
        feat = _feature(p_F, clones, rng)
        assert method(feat, clones)
        np.testing.assert_allclose(feat.p_FinG, p_F, atol=1e-8, rtol=0)
        R_GtoA, p_AinG = clones[feat.anchor_cam_id][feat.anchor_clone_timestamp]
        np.testing.assert_allclose(feat.p_FinA, R_GtoA @ (p_F - p_AinG), atol=1e-8, rtol=0)
        assert init.single_gaussnewton(feat, clones)
        np.testing.assert_allclose(feat.p_FinG, p_F, atol=1e-8, rtol=0)


def test_anchor_is_newest_measurement_of_camera_with_most():
    rng = np.random.default_rng(5)
    p_F, clones, times = _scene(rng, n_poses=6, n_cams=2)
    feat = _feature(p_F, clones, rng)
    feat.clean_invalid_measurements([times[-1]])  # cam 0 and 1 lose their newest
    feat.add_measurement(1, times[-1], 0, 0, *feat.uvs_norm[1][-1])  # cam 1: one more
    clones_used = {c: {t: clones[c][t] for t in clones[c]} for c in clones}
    FeatureInitializer().single_triangulation(feat, clones_used)
    assert feat.anchor_cam_id == 1 and feat.anchor_clone_timestamp == times[-1]


@pytest.mark.parametrize("one_d", [False, True])
def test_refinement_reduces_reprojection_error(one_d):
    init = FeatureInitializer(_options(triangulate_1d=one_d))
    gains = []
    for seed in range(25):
        rng = np.random.default_rng(200 + seed)
        p_F, clones, _ = _scene(rng, n_poses=10, dist=rng.uniform(2.0, 12.0))
        feat = _feature(p_F, clones, rng, sigma=PIXEL_SIGMA)
        tri = init.single_triangulation_1d if one_d else init.single_triangulation
        assert tri(feat, clones)
        cost_lin = _reproj_cost_G(feat.p_FinG, feat, clones)
        assert init.single_gaussnewton(feat, clones)
        cost_gn = _reproj_cost_G(feat.p_FinG, feat, clones)
        assert cost_gn <= cost_lin * (1 + 1e-12)
        gains.append(cost_lin / cost_gn)
        # Error near the noise level: sigma^2 per coordinate, 2M coordinates, 3 dof fitted.
        assert cost_gn < 4.0 * (2 * 10 - 3) * PIXEL_SIGMA ** 2
    gains = np.array(gains)
    # The linear solution is not the least-squares one: refinement strictly improves it.
    assert np.mean(gains > 1.0 + 1e-6) > 0.9
    assert np.median(gains) > (1.05 if one_d else 1.001)


def test_lm_agrees_with_scipy_least_squares():
    opts = _options(max_runs=100, min_dx=1e-15, min_dcost=1e-15)
    for seed in range(6):
        rng = np.random.default_rng(300 + seed)
        p_F, clones, _ = _scene(rng, n_poses=8, dist=rng.uniform(1.0, 20.0))
        feat = _feature(p_F, clones, rng, sigma=PIXEL_SIGMA)
        init = FeatureInitializer(opts)
        assert init.single_triangulation(feat, clones)
        p_lin = feat.p_FinA.copy()
        R, p, uvn, _ = _stacks(feat, clones)

        def residual(x):  # plain NumPy inverse-depth model of the seed
            h = np.einsum("mij,j->mi", R, np.array([x[0], x[1], 1.0])) + x[2] * p
            return (uvn - h[:, :2] / h[:, 2:3]).ravel()

        x0 = np.array([p_lin[0] / p_lin[2], p_lin[1] / p_lin[2], 1.0 / p_lin[2]])
        ref = least_squares(residual, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
        p_lm, cost, _ = kernels.gauss_newton_refine(R, p, uvn, p_lin, 1e-3, 1e10, 10.0,
                                                    1e-15, 1e-15, 100)
        x_lm = np.array([p_lm[0] / p_lm[2], p_lm[1] / p_lm[2], 1.0 / p_lm[2]])
        # Both stop at xtol/ftol 1e-15, but the minimum is only defined to ~sqrt(eps) * cond
        # in x (flat cost along the depth of far points): 1e-6 relative. The costs agree to
        # second order in the difference of x: 1e-9.
        np.testing.assert_allclose(x_lm, ref.x, rtol=1e-6, atol=1e-9)
        assert cost == pytest.approx(2 * ref.cost, rel=1e-9)
        # The estimator's batched path (own relative poses from the clone poses, linear start,
        # same refinement) reaches the same minimum. (It used to be compared with the kernel
        # call above at rtol=1e-12: on an AVX2 CPU the different rounding of the relative poses
        # moved it by 1.8e-10, within the 1e-6 the problem defines.)
        assert triangulate_features([feat], clones, opts) == [True]
        p_b = feat.p_FinA
        np.testing.assert_allclose([p_b[0] / p_b[2], p_b[1] / p_b[2], 1.0 / p_b[2]], ref.x,
                                   rtol=1e-6, atol=1e-9)


# ------------------------------------------------------------------ rejections
def test_rejects_point_behind_cameras():
    rng = np.random.default_rng(7)
    p_F, clones, _ = _scene(rng, dist=5.0)
    # Mirror the point through the cluster: every camera now has it behind (z < 0) but the
    # normalized measurements are those of a valid-looking projection.
    centers = np.array([p for _, p in clones[0].values()])
    p_behind = 2 * centers.mean(axis=0) - p_F
    feat = _feature(p_behind, clones, rng)
    for tri in ("single_triangulation", "single_triangulation_1d"):
        assert not getattr(FeatureInitializer(), tri)(feat, clones)
    assert triangulate_features([feat], clones) == [False]


def test_refined_validity_rejects_point_behind_another_camera():
    rng = np.random.default_rng(8)
    p_F, clones, times = _scene(rng, n_poses=5, dist=5.0)
    feat = _feature(p_F, clones, rng)
    feat.anchor_cam_id, feat.anchor_clone_timestamp = 0, times[-1]
    R, p, uvn, _ = _stacks(feat, clones)
    R_GtoA, p_AinG = clones[0][times[-1]]
    p_FinA = R_GtoA @ (p_F - p_AinG)
    assert kernels.refined_feature_valid(R, p, p_FinA, 0.1, 60.0, 40.0)
    # Turn camera 1 around: the point is now behind it.
    R_flip = R.copy()
    R_flip[1] = np.diag([1.0, -1.0, -1.0]) @ R[1]
    assert not kernels.refined_feature_valid(R_flip, p, p_FinA, 0.1, 60.0, 40.0)
    assert not kernels.refined_feature_valid(R, p, p_FinA, 0.1, 0.9 * p_FinA[2], 40.0)
    assert not kernels.refined_feature_valid(R, p, p_FinA, 1.1 * p_FinA[2], 60.0, 40.0)


def test_rejects_small_baseline_ratio():
    rng = np.random.default_rng(9)
    # Cameras within 1 cm of each other, point at 10 m: ratio ~ 1000.
    p_F, clones, _ = _scene(rng, dist=10.0, spread=0.01)
    feat = _feature(p_F, clones, rng)
    # Isolate the baseline test: accept any condition number.
    loose = FeatureInitializer(_options(max_cond_number=1e30))
    assert loose.single_triangulation(feat, clones)
    assert not loose.single_gaussnewton(feat, clones)
    ratio_ok = FeatureInitializer(_options(max_cond_number=1e30, max_baseline=1e6))
    assert ratio_ok.single_triangulation(feat, clones)
    assert ratio_ok.single_gaussnewton(feat, clones)
    # Default options reject it as well (ill-conditioned or ratio).
    assert triangulate_features([feat], clones) == [False]


def test_rejects_ill_conditioned_same_position():
    rng = np.random.default_rng(10)
    p_F, clones, _ = _scene(rng, dist=5.0, same_position=True)
    feat = _feature(p_F, clones, rng, sigma=PIXEL_SIGMA)
    init = FeatureInitializer()
    assert not init.single_triangulation(feat, clones)
    assert not init.single_triangulation_1d(feat, clones)
    feat.anchor_cam_id, feat.anchor_clone_timestamp = 0, max(clones[0])
    R, p, uvn, _ = _stacks(feat, clones)
    _, cond = kernels.linear_triangulation(R, p, uvn)
    assert cond > 1e4
    # Same scene with a real baseline passes (the test can fail).
    p_F, clones, _ = _scene(np.random.default_rng(10), dist=5.0)
    assert init.single_triangulation(_feature(p_F, clones, rng, sigma=PIXEL_SIGMA), clones)


def test_rejects_distance_limits_and_single_measurement():
    rng = np.random.default_rng(11)
    p_F, clones, times = _scene(rng, dist=8.0)
    feat = _feature(p_F, clones, rng)
    assert not FeatureInitializer(_options(max_dist=3.0)).single_triangulation(feat, clones)
    assert not FeatureInitializer(_options(min_dist=30.0)).single_triangulation(feat, clones)
    one = Feature(1)
    one.add_measurement(0, times[0], 0, 0, 0.01, 0.02)
    assert not FeatureInitializer().single_triangulation(one, clones)
    assert triangulate_features([one], clones) == [False]


# ------------------------------------------------------------------ batched helper
@pytest.mark.parametrize("one_d,refine", [(False, True), (True, True), (False, False)])
def test_batch_matches_single_calls(one_d, refine):
    rng = np.random.default_rng(12)
    opts = _options(triangulate_1d=one_d, refine_features=refine)
    _, clones, times = _scene(rng, n_poses=11, n_cams=2)
    centers = np.array([p for _, p in clones[0].values()])
    feats = []
    for i in range(30):
        p_F = centers.mean(axis=0) + rng.normal(size=3)
        p_F += 6.0 * np.array([R[2] for R, _ in clones[0].values()]).mean(axis=0)
        feat = _feature(p_F, clones, rng, sigma=PIXEL_SIGMA, featid=i)
        keep = times[rng.integers(0, 5):]  # tracks of different lengths
        feat.clean_old_measurements(keep)
        if i % 3 == 0:
            feat.clean_invalid_measurements(times[:9])  # short tracks, some single-camera
        if i == 4:
            feat.set_measurements(1, [], [], [])
            feat.clean_old_measurements(times[-1:])  # one measurement: must fail
        feats.append(feat)
    # A camera 5 whose two clones share one position: its feature must fail.
    clones_same = {0: clones[0], 1: clones[1], 5: {times[0]: clones[0][times[0]],
                                                   times[1]: clones[0][times[0]]}}
    z_axis = clones[0][times[0]][0][2]
    feats.append(_feature(centers[0] + 5.0 * z_axis, {5: clones_same[5]}, rng,
                          sigma=PIXEL_SIGMA, featid=99))

    singles = [f.copy() for f in feats]
    init = FeatureInitializer(opts)
    expected = []
    for f in singles:
        ok = (init.single_triangulation_1d if one_d else init.single_triangulation)(f, clones_same)
        if ok and refine:
            ok = init.single_gaussnewton(f, clones_same)
        expected.append(ok)
    got = init.triangulate_features(feats, StackedClones(clones_same))
    # the same acceptance and anchors as one feature at a time
    assert got == expected
    assert not got[4] and not got[-1] and sum(got) >= 20
    for f, s, ok in zip(feats, singles, got):
        assert (f.anchor_cam_id, f.anchor_clone_timestamp) == (s.anchor_cam_id,
                                                              s.anchor_clone_timestamp)
        if not ok:
            continue
        R_GtoA, p_AinG = clones_same[f.anchor_cam_id][f.anchor_clone_timestamp]
        np.testing.assert_allclose(f.p_FinG, R_GtoA.T @ f.p_FinA + p_AinG, rtol=1e-12, atol=1e-12)
        R, p, uvn, a_idx = _stacks(f, clones_same)
        if refine:
            # a stationary point of the reprojection cost: scipy's LM started there stays put
            # (to the 1e-6 the minimum is defined to, see test_lm_agrees_with_scipy_least_squares)
            def residual(x):
                h = np.einsum("mij,j->mi", R, np.array([x[0], x[1], 1.0])) + x[2] * p
                return (uvn - h[:, :2] / h[:, 2:3]).ravel()
            x = np.array([f.p_FinA[0], f.p_FinA[1], 1.0]) / f.p_FinA[2]
            ref = least_squares(residual, x, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
            np.testing.assert_allclose(x, ref.x, rtol=1e-6, atol=1e-9)
        elif not one_d:
            # the linear solution: NumPy's normal equations (test_linear_kernel_matches_numpy_...)
            p_ref, _ = _normal_equations(R, p, uvn)
            # cond(A) <= max_cond_number = 1e4 (else rejected): relative error <= 1e4 * eps
            np.testing.assert_allclose(f.p_FinA, p_ref, rtol=1e-9, atol=1e-12)


def test_batch_reports_missing_clone():
    rng = np.random.default_rng(13)
    p_F, clones, times = _scene(rng, n_poses=4)
    feat = _feature(p_F, clones, rng, featid=42)
    feat.add_measurement(0, 5000.0, 0, 0, 0, 0)
    with pytest.raises(KeyError, match="feature 42.*5000"):
        triangulate_features([feat], clones)
    with pytest.raises(ValueError, match=r"clonesCAM\[0\]"):
        StackedClones({0: {1.0: (np.eye(2), np.zeros(3))}})
    assert triangulate_features([], clones) == []
