"""ATE / RPE against the evo package, NEES statistics, RMSE over runs, full-state errors.

evo settings that match our (and the seed's) RPE definition: ``RPE(delta=d,
delta_unit=Unit.meters, rel_delta_tol=0.1, all_pairs=True)`` -- for every start pose the end pose
whose travelled ground-truth path length is closest to d (within 10 %), pairs taken on the
reference trajectory (``pairs_from_reference=True``; evo's default would take them on the
estimate), errors ``(Q_i^-1 Q_j)^-1 (P_i^-1 P_j)``
on the aligned estimate.
"""
import copy
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from openvins_py.eval import alignment as A
from openvins_py.eval import loaders as L
from openvins_py.eval import metrics as M
from openvins_py.eval import synthetic as S

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"
EUROC = DATA / "euroc_groundtruth"

evo_traj = pytest.importorskip("evo.core.trajectory")
from evo.core import filters as evo_filters  # noqa: E402
from evo.core import metrics as evo_metrics  # noqa: E402
from evo.core import sync as evo_sync  # noqa: E402


def _to_evo(tr):
    return evo_traj.PoseTrajectory3D(positions_xyz=tr.positions,
                                     orientations_quat_wxyz=tr.quats[:, [3, 0, 1, 2]],
                                     timestamps=tr.timestamps)


def _perturbed_copy(gt, seed, sim3):
    rng = np.random.default_rng(seed)
    est = S.perturb_trajectory(gt, seed=seed, pos_walk=0.004, ori_walk_deg=0.04)
    keep = np.sort(rng.choice(len(est), size=int(0.9 * len(est)), replace=False))
    est = est.subset(keep)
    est.timestamps = est.timestamps + rng.uniform(-0.003, 0.003, len(est))
    R = S.random_rotation(rng)
    s = rng.uniform(0.5, 2.0) if sim3 else 1.0
    return S.transform_trajectory(est, R, rng.normal(0, 3, 3), s)


def _gt_files():
    if not EUROC.exists():
        pytest.skip("shared data absent (../shared/data/euroc_groundtruth)")
    return [(EUROC / "V1_01_easy.txt", 1), (EUROC / "V2_01_easy.txt", 8)]


@pytest.mark.parametrize("mode", ["se3", "sim3"])
def test_ate_rpe_match_evo_on_euroc(mode):
    for k, (path, step) in enumerate(_gt_files()):
        gt_full = L.load_tum(path)
        gt_full = gt_full.subset(np.arange(0, len(gt_full), step))
        est_full = _perturbed_copy(gt_full, seed=100 + k, sim3=(mode == "sim3"))
        # ours
        est_m, gt_m = L.associate(est_full, gt_full, max_diff=0.02)
        est_a, _ = A.align_trajectory(est_m, gt_m, mode)
        ate = M.ate(est_a, gt_m)
        # evo
        ref_e, est_e = evo_sync.associate_trajectories(_to_evo(gt_full), _to_evo(est_full),
                                                       max_diff=0.02)
        np.testing.assert_array_equal(ref_e.timestamps, gt_m.timestamps)
        est_e = copy.deepcopy(est_e)
        est_e.align(ref_e, correct_scale=(mode == "sim3"))
        for rel, suffix in ((evo_metrics.PoseRelation.translation_part, "pos"),
                            (evo_metrics.PoseRelation.rotation_angle_deg, "ori")):
            ape = evo_metrics.APE(rel)
            ape.process_data((ref_e, est_e))
            st = ape.get_all_statistics()
            for key in ("rmse", "mean", "median", "std", "min", "max"):
                assert abs(ate[f"{key}_{suffix}"] - st[key]) < 1e-6, (path.name, key, suffix)
        assert ate["rmse_pos"] > 1e-3  # a real error was compared
        for delta in (8.0, 16.0, 40.0):
            ori, pos, i, j = M.rpe_errors(est_a, gt_m, delta, rel_tol=0.1)
            for rel, ours in ((evo_metrics.PoseRelation.translation_part, pos),
                              (evo_metrics.PoseRelation.rotation_angle_deg, ori)):
                r = evo_metrics.RPE(rel, delta=delta, delta_unit=evo_metrics.Unit.meters,
                                    rel_delta_tol=0.1, all_pairs=True,
                                    pairs_from_reference=True)
                r.process_data((ref_e, est_e))
                assert len(r.error) == len(ours) > 10
                np.testing.assert_allclose(ours, r.error, atol=1e-6, rtol=0)
                assert abs(np.median(ours) - r.get_statistic(evo_metrics.StatisticsType.median)) \
                    < 1e-6


def test_rpe_pairs_match_evo_with_stationary_plateaus():
    gt = S.synthetic_trajectory(n=500, seed=3)
    p = gt.positions.copy()
    p[100:160] = p[100]  # exactly stationary stretches -> ties in travelled distance
    p[300:330] = p[300]
    poses = []
    for k in range(len(p)):
        T = np.eye(4)
        T[:3, 3] = p[k]
        poses.append(T)
    for delta in (0.5, 3.0, 8.0, 20.0):
        i, j = M.rpe_pairs(p, delta, 0.1)
        ref = evo_filters.filter_pairs_by_path(poses, delta, 0.1 * delta, all_pairs=True)
        assert list(zip(i.tolist(), j.tolist())) == [tuple(x) for x in ref]


def test_left_orientation_error_is_minus_log():
    rng = np.random.default_rng(5)
    q_est = Rotation.random(50, random_state=5).as_quat()  # TUM components == JPL q_GtoI
    dth = rng.normal(0, 1e-3, (50, 3))
    # JPL q_GtoI -> R_GtoI = (Hamilton R_ItoG)^T; truth R_GtoI = exp(-dth) R_GtoI_est
    R_GtoI_est = np.transpose(Rotation.from_quat(q_est).as_matrix(), (0, 2, 1))
    R_GtoI_gt = np.einsum("nij,njk->nik", Rotation.from_rotvec(-dth).as_matrix(), R_GtoI_est)
    q_gt = Rotation.from_matrix(np.transpose(R_GtoI_gt, (0, 2, 1))).as_quat()
    e = M.left_orientation_errors(q_gt, q_est)
    np.testing.assert_allclose(e, dth, atol=1e-9)


def test_nees_of_gaussian_errors_averages_to_dimension():
    rng = np.random.default_rng(42)
    n = 10_000
    for d in (3, 6):
        A_ = rng.normal(size=(n, d, d))
        P = A_ @ np.transpose(A_, (0, 2, 1)) + 0.1 * np.eye(d)
        e = np.einsum("nij,nj->ni", np.linalg.cholesky(P), rng.normal(size=(n, d)))
        val = M.nees(e, P).mean()
        assert abs(val - d) < 0.05 * d, val
        assert abs(M.nees(e, 2.0 * P).mean() - d) > 0.05 * d  # wrong covariance is caught
    sig = rng.uniform(0.01, 2.0, (n, 3))
    e = sig * rng.normal(size=(n, 3))
    assert abs(M.nees(e, sig).mean() - 3) < 0.15
    assert abs(M.nees(e, 1.2 * sig).mean() - 3) > 0.15


def test_nees_from_state_files(tmp_path):
    e, s, g = S.write_state_files(tmp_path, n=4000, num_cams=1, seed=9)
    est, std, gt = L.load_state(e), L.load_state_std(s), L.load_state(g)
    comps = {c.name: c for c in M.state_errors(est, gt, std)}
    n_ori = M.nees(comps["ori"].errors, comps["ori"].sigmas)
    n_pos = M.nees(comps["pos"].errors, comps["pos"].sigmas)
    assert abs(n_ori.mean() - 3) < 0.15 and abs(n_pos.mean() - 3) < 0.15
    for c in comps.values():
        assert np.all(c.within_3sigma() > 0.98), c.name
    # averaging over runs per timestep
    t = est.timestamps
    tt, mo, mp, cnt = M.nees_over_runs([(t, n_ori, n_pos), (t[::2], n_ori[::2], n_pos[::2])])
    assert cnt[0] == 2 and cnt[1] == 1
    np.testing.assert_allclose(mo[1], n_ori[1])
    np.testing.assert_allclose(mo[0], n_ori[0])


def test_rmse_over_runs_formula():
    rng = np.random.default_rng(1)
    t = np.arange(10) * 0.1 + 5.0
    runs = []
    for r in range(3):
        keep = np.sort(rng.choice(10, size=8, replace=False))
        runs.append((t[keep], rng.uniform(0, 1, 8), rng.uniform(0, 1, 8)))
    tt, ro, rp, cnt = M.rmse_over_runs(runs)
    for k, tk in enumerate(tt):
        o = [r[1][np.isclose(r[0], tk)] for r in runs]
        o = np.concatenate(o)
        assert cnt[k] == o.size
        assert abs(ro[k] - np.sqrt(np.mean(o ** 2))) < 1e-12


def test_ate_2d_ignores_tilt_and_height():
    gt = S.synthetic_trajectory(n=200, seed=2)
    # a tilt about a horizontal global axis: no heading error, no xy error
    Rr = np.einsum("ij,njk->nik", Rotation.from_euler("x", 0.2).as_matrix(), gt.rotations())
    est = L.Trajectory(gt.timestamps, gt.positions + [0, 0, 0.5], L.rotations_to_quats(Rr))
    s2 = M.ate_2d(est, gt)
    assert s2["max_pos"] < 1e-12 and s2["max_ori"] < 1e-9
    s3 = M.ate(est, gt)
    assert abs(s3["mean_pos"] - 0.5) < 1e-12 and abs(s3["mean_ori"] - np.degrees(0.2)) < 1e-9
    Ry = np.einsum("ij,njk->nik", Rotation.from_euler("z", 0.1).as_matrix(), gt.rotations())
    est = L.Trajectory(gt.timestamps, gt.positions, L.rotations_to_quats(Ry))
    np.testing.assert_allclose(M.pose_errors_2d(est, gt)[0], np.degrees(0.1), atol=1e-9)
