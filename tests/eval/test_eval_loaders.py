"""Loaders, converters and association of openvins_py.eval (with bad-input messages)."""
from pathlib import Path

import numpy as np
import pytest

from openvins_py.eval import loaders as L
from openvins_py.eval import synthetic as S
from openvins_py.utils import quat_ops

# tests/eval/<file> -> repo root is parents[2]; the workspace data sits beside the repo.
DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"


def test_tum_roundtrip_comments_and_extra_columns(tmp_path):
    tr = S.synthetic_trajectory(n=50)
    f = tmp_path / "a.txt"
    L.write_tum(f, tr)
    back = L.load_tum(f)
    np.testing.assert_allclose(back.timestamps, tr.timestamps, atol=1e-9)
    np.testing.assert_allclose(back.positions, tr.positions, atol=1e-9)
    np.testing.assert_allclose(back.quats, tr.quats, atol=1e-8)
    # comments in between and 2 extra trailing columns are tolerated
    lines = f.read_text().splitlines()
    g = tmp_path / "b.txt"
    g.write_text("\n".join([lines[0], "# another comment"] + [ln + " 7 8" for ln in lines[1:]]
                           + [""]))
    b2 = L.load_tum(g)
    assert len(b2) == 50 and not b2.has_covariance()
    np.testing.assert_allclose(b2.positions, tr.positions, atol=1e-9)


def test_tum_with_ov_eval_covariance_columns(tmp_path):
    f = tmp_path / "cov.txt"
    f.write_text("# timestamp(s) tx ty tz qx qy qz qw Pr11 Pr12 Pr13 Pr22 Pr23 Pr33 "
                 "Pt11 Pt12 Pt13 Pt22 Pt23 Pt33\n"
                 "1.0 0 0 0 0 0 0 1 1 2 3 4 5 6 10 0 0 20 0 30\n")
    t = L.load_tum(f)
    assert t.has_covariance()
    np.testing.assert_array_equal(t.cov_ori[0], [[1, 2, 3], [2, 4, 5], [3, 5, 6]])
    np.testing.assert_array_equal(np.diag(t.cov_pos[0]), [10, 20, 30])


def test_quats_to_rotations_matches_quat_ops():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    R = L.quats_to_rotations(q)
    for k in range(20):
        # TUM (Hamilton body->global) components == JPL q_GtoI, R_ItoG = quat_2_rot(q)^T
        np.testing.assert_allclose(R[k], quat_ops.quat_2_rot(q[k]).T, atol=1e-12)
    q2 = L.rotations_to_quats(R)
    qs = np.where(q[:, 3:4] < 0, -q, q)
    np.testing.assert_allclose(q2, qs, atol=1e-12)


def _write_euroc_csv(path, tr):
    with open(path, "w") as fh:
        fh.write("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], "
                 "q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y, v_RS_R_z, b_w_RS_S_x, "
                 "b_w_RS_S_y, b_w_RS_S_z, b_a_RS_S_x, b_a_RS_S_y, b_a_RS_S_z\n")
        for t, p, q in zip(tr.timestamps, tr.positions, tr.quats):
            ns = int(round(t * 1e9))
            fh.write(f"{ns},{p[0]},{p[1]},{p[2]},{q[3]},{q[0]},{q[1]},{q[2]}"
                     + ",0" * 9 + "\n")


def test_format_convert_file_and_folder(tmp_path):
    tr = S.synthetic_trajectory(n=30, t0=1403715273.262142976)
    sub = tmp_path / "seqs" / "inner"
    sub.mkdir(parents=True)
    _write_euroc_csv(sub / "V1.csv", tr)
    _write_euroc_csv(tmp_path / "seqs" / "V2.csv", tr)
    out = L.format_convert(sub / "V1.csv")
    assert out == [sub / "V1.txt"]
    back = L.load_tum(out[0])
    np.testing.assert_allclose(back.timestamps, tr.timestamps, atol=1e-6)
    np.testing.assert_allclose(back.positions, tr.positions, atol=1e-9)
    np.testing.assert_allclose(back.quats, tr.quats, atol=1e-8)
    # nanoseconds written exactly (no float rounding)
    first = out[0].read_text().splitlines()[1].split()[0]
    ns0 = int(round(tr.timestamps[0] * 1e9))
    assert first == f"{ns0 // 10**9}.{ns0 % 10**9:09d}"
    outs = L.format_convert(tmp_path / "seqs")
    assert sorted(outs) == sorted([sub / "V1.txt", tmp_path / "seqs" / "V2.txt"])


def test_euroc_micro_groundtruth_matches_shared_tum():
    csv = DATA / "euroc_micro" / "mav0" / "state_groundtruth_estimate0" / "data.csv"
    tum = DATA / "euroc_groundtruth" / "V1_01_easy.txt"
    if not csv.exists() or not tum.exists():
        pytest.skip("shared data absent")
    a = L.load_euroc_csv(csv)
    b = L.load_tum(tum)
    ia, ib = L.associate_indices(a.timestamps, b.timestamps, 1e-3)
    assert len(ia) > 0.9 * min(len(a), len(b))
    np.testing.assert_allclose(a.positions[ia], b.positions[ib], atol=1e-5)
    np.testing.assert_allclose(a.quats[ia], b.quats[ib], atol=1e-5)


def test_association_matches_evo():
    from evo.core import sync
    rng = np.random.default_rng(0)
    t_gt = np.cumsum(rng.uniform(0.004, 0.006, 500))
    t_est = np.sort(rng.uniform(t_gt[0] - 0.5, t_gt[-1] + 0.5, 300))
    i_e, i_g = L.associate_indices(t_est, t_gt, max_diff=0.002)
    r_e, r_g = sync.matching_time_indices(t_est, t_gt, max_diff=0.002)
    np.testing.assert_array_equal(i_e, r_e)
    np.testing.assert_array_equal(i_g, r_g)
    assert 0 < len(i_e) < len(t_est)


def test_state_files_roundtrip(tmp_path):
    e, s, g = S.write_state_files(tmp_path, n=20, num_cams=2)
    est, std, gt = L.load_state(e), L.load_state_std(s), L.load_state(g)
    assert len(est) == len(std) == len(gt) == 20
    assert est.num_cams == 2 and est.intrinsics.shape == (20, 2, 8)
    assert est.q_ItoC.shape == (20, 2, 4) and std.q_ItoC.shape == (20, 2, 3)
    assert std.q_GtoI.shape == (20, 3) and std.p_IinC.shape == (20, 2, 3)
    np.testing.assert_allclose(np.linalg.norm(est.q_GtoI, axis=1), 1.0, atol=1e-9)


def test_timing_both_header_styles(tmp_path):
    v1 = S.write_timing_file(tmp_path / "ours.csv", n=40)
    v2 = S.write_timing_file(tmp_path / "ov.txt", n=40, ov_eval_header=True)
    a, b = L.load_timing(tmp_path / "ours.csv"), L.load_timing(tmp_path / "ov.txt")
    assert a.names == b.names == list(S.TIMING_COMPONENTS) + ["total"]
    np.testing.assert_allclose(a.values, v1, atol=1e-8)
    np.testing.assert_allclose(b.values, v2, atol=1e-8)


def test_resource_log(tmp_path):
    S.write_resource_log(tmp_path / "r.txt", n=10)
    r = L.load_resources(tmp_path / "r.txt")
    assert len(r.timestamps) == 10 and r.threads.min() >= 12


@pytest.mark.parametrize("loader", [L.load_tum, L.load_euroc_csv, L.load_state,
                                    L.load_state_std, L.load_timing, L.load_resources])
def test_missing_and_empty_files_name_the_file(tmp_path, loader):
    missing = tmp_path / "nope.txt"
    with pytest.raises(FileNotFoundError, match="nope.txt"):
        loader(missing)
    empty = tmp_path / "empty_file.txt"
    empty.write_text("# only a header\n")
    with pytest.raises(L.EvalInputError, match="empty_file.txt.*empty"):
        loader(empty)


def test_wrong_column_count_names_file_and_line(tmp_path):
    f = tmp_path / "short.txt"
    f.write_text("# h\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n")
    with pytest.raises(L.EvalInputError, match=r"short.txt:3: wrong column count 7"):
        L.load_tum(f)
    e, s, g = S.write_state_files(tmp_path, n=3, num_cams=1)
    lines = Path(e).read_text().splitlines()
    lines[2] = lines[2] + " 1.0"
    Path(e).write_text("\n".join(lines) + "\n")
    with pytest.raises(L.EvalInputError, match=r"state_estimate.txt:3: wrong column count"):
        L.load_state(e)
    t = tmp_path / "t.csv"
    t.write_text("timestamp,a,total\n1,0.1,0.1\n2,0.1\n")
    with pytest.raises(L.EvalInputError, match=r"t.csv:3: wrong column count 2"):
        L.load_timing(t)
    bad = tmp_path / "nonnum.txt"
    bad.write_text("1 0 0 0 0 0 0 1\n2 0 x 0 0 0 0 1\n")
    with pytest.raises(L.EvalInputError, match=r"nonnum.txt:2: non-numeric"):
        L.load_tum(bad)


def test_no_overlap_names_both_files(tmp_path):
    a = S.synthetic_trajectory(n=20, t0=0.0)
    b = S.synthetic_trajectory(n=20, t0=100.0)
    L.write_tum(tmp_path / "est_file.txt", a)
    L.write_tum(tmp_path / "gt_file.txt", b)
    with pytest.raises(L.EvalInputError, match="no overlapping timestamps.*est_file.txt.*"
                                               "gt_file.txt"):
        L.associate(L.load_tum(tmp_path / "est_file.txt"), L.load_tum(tmp_path / "gt_file.txt"))
