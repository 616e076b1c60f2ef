"""Evaluation scripts (ov_eval style): printed output, --json, plots, bad input."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from openvins_py.eval import cli
from openvins_py.eval import loaders as L
from openvins_py.eval import metrics as M
from openvins_py.eval import plotting as P
from openvins_py.eval import synthetic as S

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("tree")
    truth, algs = S.write_run_tree(root, algorithms=("ov_mono", "ov_stereo", "vins_x"),
                                   datasets=("V1_01_easy", "V2_01_easy"), runs=2, n=300)
    return truth, algs


def test_error_singlerun_json_matches_api(tree, tmp_path, capsys):
    truth, algs = tree
    gt, est = truth / "V1_01_easy.txt", algs / "ov_mono" / "V1_01_easy" / "run1.txt"
    js = tmp_path / "out.json"
    rc = cli.error_singlerun(["posyaw", str(gt), str(est), "--json", str(js),
                              "--segments", "4,8,16", "--plot-dir", str(tmp_path / "p")])
    assert rc == 0
    out = capsys.readouterr().out
    assert "Absolute Trajectory Error" in out and "Relative Pose Error" in out
    assert "seg 4 - median_ori" in out
    d = json.loads(js.read_text())
    assert set(d["ate"]) == {f"{k}_{w}" for k in ("rmse", "mean", "min", "max", "std")
                             for w in ("ori", "pos")}
    assert set(d["rpe"]) == {"4", "8", "16"}
    assert set(d["rpe"]["8"]) == {"median_ori", "median_pos", "samples"}
    # same numbers as the API
    e_m, g_m = L.associate(L.load_tum(est), L.load_tum(gt), 0.02)
    from openvins_py.eval.alignment import align_trajectory
    e_a, _ = align_trajectory(e_m, g_m, "posyaw")
    ate = M.ate(e_a, g_m)
    assert abs(d["ate"]["rmse_pos"] - ate["rmse_pos"]) < 1e-12
    assert f"rmse_ori = {ate['rmse_ori']:.3f} | rmse_pos = {ate['rmse_pos']:.3f}" in out
    r8 = M.rpe(e_a, g_m, [8.0])[8.0]["stats"]
    assert d["rpe"]["8"]["samples"] == r8["samples"] > 0
    assert abs(d["rpe"]["8"]["median_pos"] - r8["median_pos"]) < 1e-12
    assert all(Path(p).exists() for p in d["plots"])


def test_error_dataset(tree, tmp_path, capsys):
    truth, algs = tree
    js = tmp_path / "ds.json"
    assert cli.error_dataset(["se3", str(truth / "V2_01_easy.txt"), str(algs), "--json",
                              str(js)]) == 0
    out = capsys.readouterr().out
    for name in ("ov_mono", "ov_stereo", "vins_x"):
        assert f"[COMP]: processing {name} algorithm" in out
    for tag in ("ATE: mean_ori", "ATE 2D: std_ori", "RPE: seg 8 - mean_ori", "RMSE: mean_ori",
                "RMSE 2D: mean_ori"):
        assert tag in out
    d = json.loads(js.read_text())["algorithms"]
    assert len(d["ov_mono"]["runs"]) == 2
    # more drift for later algorithms (synthetic tree), so ATE grows
    assert d["ov_mono"]["ate"]["mean_pos"] < d["vins_x"]["ate"]["mean_pos"]


def test_error_comparison_latex_tables(tree, tmp_path, capsys):
    truth, algs = tree
    js = tmp_path / "cmp.json"
    assert cli.error_comparison(["posyaw", str(truth), str(algs), "--json", str(js)]) == 0
    out = capsys.readouterr().out.splitlines()
    i_ate, i_rpe = out.index("ATE LATEX TABLE"), out.index("RPE LATEX TABLE")
    ate_hdr = out[i_ate + 2]
    assert ate_hdr == ("& \\textbf{V1\\_01\\_easy} & \\textbf{V2\\_01\\_easy} & "
                       "\\textbf{Average} \\\\ \\hline")
    ate_rows = out[i_ate + 3:i_ate + 6]
    assert [r.split(" & ")[0] for r in ate_rows] == ["ov\\_mono", "ov\\_stereo", "vins\\_x"]
    assert all(r.count(" / ") == 3 and r.endswith("\\\\") for r in ate_rows)
    rpe_hdr = out[i_rpe + 2]
    assert rpe_hdr.startswith("& \\textbf{8m} & \\textbf{16m}")
    rpe_rows = out[i_rpe + 3:i_rpe + 6]
    assert [r.split(" & ")[0] for r in rpe_rows] == ["ov\\_mono", "ov\\_stereo", "vins\\_x"]
    d = json.loads(js.read_text())
    a = d["ate"]["ov_mono"]
    assert abs(a["average"]["mean_pos"] - 0.5 * (a["V1_01_easy"]["mean_pos"]
                                                 + a["V2_01_easy"]["mean_pos"])) < 1e-12
    cell = ate_rows[0].split(" & ")[3].rstrip(" \\")
    assert cell == f"{a['average']['mean_ori']:.3f} / {a['average']['mean_pos']:.3f}"


def test_error_simulation(tmp_path, capsys):
    e, s, g = S.write_state_files(tmp_path, n=600, num_cams=2, seed=4)
    js = tmp_path / "sim.json"
    assert cli.error_simulation([str(e), str(s), str(g), "--json", str(js), "--plot-dir",
                                 str(tmp_path / "plots")]) == 0
    out = capsys.readouterr().out
    assert "NEES: mean_ori" in out
    d = json.loads(js.read_text())
    assert abs(d["nees"]["mean_ori"] - 3) < 0.4 and abs(d["nees"]["mean_pos"] - 3) < 0.4
    assert "cam1_ori" in d["components"]
    assert len(d["plots"]) == 6 + 3 * 2 + 1


def test_timing_scripts(tmp_path, capsys):
    vals = S.write_timing_file(tmp_path / "timing_mono.csv", n=300, seed=1)
    S.write_timing_file(tmp_path / "timing_stereo.txt", n=200, seed=2, scale=2.0,
                        ov_eval_header=True)
    js = tmp_path / "t.json"
    assert cli.timing_flamegraph([str(tmp_path / "timing_mono.csv"), "--json", str(js)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "[TIME]: loaded 300 timestamps from file (7 categories)!!"
    names = list(S.TIMING_COMPONENTS) + ["total"]
    for k, name in enumerate(names):
        v = vals[:, k]
        assert out[k + 1] == (f"mean_time = {v.mean():.4f} | std = {v.std():.4f} | "
                              f"99th = {np.percentile(v, 99):.4f} | max = {v.max():.4f} ({name})")
    d = json.loads(js.read_text())
    assert set(d["components"]["total"]) == {"mean_time", "std", "99th", "max"}
    assert cli.timing_comparison([str(tmp_path / "timing_mono.csv"),
                                  str(tmp_path / "timing_stereo.txt"),
                                  "--plot-dir", str(tmp_path), "--plot-format", "pdf"]) == 0
    out = capsys.readouterr().out
    assert "[TIME]: loading data for timing_stereo" in out
    assert (tmp_path / "timing_comparison.pdf").stat().st_size > 0
    assert cli.timing_histogram([str(tmp_path / "timing_mono.csv"), "--bins", "20"]) == 0
    capsys.readouterr()
    for alg, cpu in (("ov_mono", 80.0), ("ov_stereo", 120.0)):
        (tmp_path / "logs" / alg).mkdir(parents=True)
        for r in (1, 2):
            S.write_resource_log(tmp_path / "logs" / alg / f"run{r}.txt", n=50, seed=r, cpu=cpu)
    js2 = tmp_path / "res.json"
    assert cli.timing_percentages([str(tmp_path / "logs"), "--json", str(js2)]) == 0
    out = capsys.readouterr().out
    assert "[COMP]: processing ov_stereo algorithm" in out and "loaded 100 timestamps" in out
    d = json.loads(js2.read_text())["algorithms"]
    assert abs(d["ov_mono"]["mean_cpu"] - 80) < 5 and abs(d["ov_stereo"]["mean_cpu"] - 120) < 5


def test_figures_content(tree):
    truth, algs = tree
    gt = L.load_tum(truth / "V1_01_easy.txt")
    est = L.load_tum(algs / "ov_mono" / "V1_01_easy" / "run1.txt")
    fig = P.plot_trajectories([gt, est], ["gt", "mono"])
    ax_xy, ax_z = fig.axes
    assert len(ax_xy.lines) == 2 and len(ax_z.lines) == 2
    assert ax_xy.get_legend_handles_labels()[1] == ["gt", "mono"]
    np.testing.assert_allclose(ax_xy.lines[1].get_xdata(), est.positions[:, 0])
    comp = M.ComponentError("pos", ["x", "y", "z"], np.zeros((10, 3)), np.ones((10, 3)), "m")
    fig = P.plot_error_bounds(np.arange(10.0), comp)
    assert len(fig.axes) == 3 and all(len(a.lines) == 3 for a in fig.axes)
    np.testing.assert_allclose(fig.axes[0].lines[1].get_ydata(), 3.0)
    np.testing.assert_allclose(fig.axes[0].lines[2].get_ydata(), -3.0)
    comp.sigmas = None
    assert all(len(a.lines) == 1 for a in P.plot_error_bounds(np.arange(10.0), comp).axes)


def test_timing_figures(tmp_path):
    S.write_timing_file(tmp_path / "a.csv", n=50)
    S.write_timing_file(tmp_path / "b.csv", n=60, seed=3)
    a, b = L.load_timing(tmp_path / "a.csv"), L.load_timing(tmp_path / "b.csv")
    fig = P.plot_timing_flamegraph(a)
    ax = fig.axes[0]
    assert len(ax.collections) == 6 and len(ax.lines) == 1
    assert ax.get_legend_handles_labels()[1] == list(S.TIMING_COMPONENTS) + ["total"]
    fig = P.plot_timing_comparison([a, b])
    assert [ln.get_label() for ln in fig.axes[0].lines] == ["a", "b"]
    assert len(fig.axes[1].patches) == 2 * 7
    fig = P.plot_timing_histogram(a, bins=10)
    assert sum(len(x.patches) == 10 for x in fig.axes) == 7
    path = P.save_figure(fig, tmp_path / "figs", "hist", "png")
    assert path.read_bytes()[:4] == b"\x89PNG"


def test_plot_trajectories_script(tree, tmp_path, capsys):
    truth, algs = tree
    files = [str(algs / a / "V1_01_easy" / "run1.txt") for a in ("ov_mono", "vins_x")]
    js = tmp_path / "pt.json"
    assert cli.plot_trajectories(["sim3", str(truth / "V1_01_easy.txt"), *files,
                                  "--plot-dir", str(tmp_path), "--json", str(js)]) == 0
    d = json.loads(js.read_text())
    assert len(d["trajectories"]) == 2  # same file names -> disambiguated legend labels
    assert (tmp_path / "trajectories.png").exists()


def test_format_convert_script(tmp_path, capsys):
    tr = S.synthetic_trajectory(n=10, t0=1403715273.0)
    f = tmp_path / "data.csv"
    with open(f, "w") as fh:
        fh.write("#timestamp,px,py,pz,qw,qx,qy,qz\n")
        for t, p, q in zip(tr.timestamps, tr.positions, tr.quats):
            fh.write(f"{int(round(t * 1e9))},{p[0]},{p[1]},{p[2]},{q[3]},{q[0]},{q[1]},{q[2]}\n")
    assert cli.format_convert([str(tmp_path)]) == 0
    assert "(10 poses)" in capsys.readouterr().out
    np.testing.assert_allclose(L.load_tum(tmp_path / "data.txt").positions, tr.positions,
                               atol=1e-9)


def test_record_resources(tmp_path, capsys):
    proc = subprocess.Popen([sys.executable, "-c",
                             "import time\nt=time.time()\nwhile time.time()-t<1.0: pass"])
    try:
        out = tmp_path / "res.txt"
        js = tmp_path / "res.json"
        rc = cli.record_resources(["--pid", str(proc.pid), "--out", str(out), "--rate", "20",
                                   "--duration", "3", "--json", str(js)])
    finally:
        proc.wait(timeout=10)
    assert rc == 0
    log = L.load_resources(out)
    assert len(log.timestamps) >= 5
    # a busy loop, but on a loaded 2-core machine it may get only a few % of a core
    assert np.all(log.threads >= 1) and np.max(log.cpu_percent) > 1.0
    assert json.loads(js.read_text())["samples"] == len(log.timestamps)


def test_bad_input_exit_code_names_file(tree, tmp_path, capsys):
    truth, algs = tree
    gt = str(truth / "V1_01_easy.txt")
    assert cli.error_singlerun(["se3", gt, str(tmp_path / "missing_est.txt")]) == 2
    assert "missing_est.txt" in capsys.readouterr().err
    empty = tmp_path / "empty_est.txt"
    empty.write_text("")
    assert cli.error_singlerun(["se3", gt, str(empty)]) == 2
    assert "empty_est.txt: empty file" in capsys.readouterr().err
    far = L.load_tum(gt)
    far.timestamps = far.timestamps + 1e4
    L.write_tum(tmp_path / "far_est.txt", far)
    assert cli.error_singlerun(["se3", gt, str(tmp_path / "far_est.txt")]) == 2
    err = capsys.readouterr().err
    assert "no overlapping timestamps" in err and "far_est.txt" in err
    bad = tmp_path / "bad_timing.csv"
    bad.write_text("timestamp,a,total\n1,0.1\n")
    assert cli.timing_flamegraph([str(bad)]) == 2
    assert "bad_timing.csv:2: wrong column count" in capsys.readouterr().err


def test_wrapper_script_runs(tmp_path):
    S.write_timing_file(tmp_path / "t.csv", n=20)
    r = subprocess.run([sys.executable, str(REPO / "scripts" / "eval" / "timing_flamegraph.py"),
                        str(tmp_path / "t.csv")], capture_output=True, text=True,
                       timeout=600)  # a hang guard only: a loaded CI machine took > 60 s
    assert r.returncode == 0, r.stderr
    assert "(total)" in r.stdout


def test_singlerun_with_covariance_columns_prints_nees(tmp_path, capsys):
    """Estimate rows with ov_eval's 12 covariance columns: NEES printed, 3-sigma plots made."""
    gt = S.synthetic_trajectory(n=3000, seed=6)
    rng = np.random.default_rng(6)
    sig_o, sig_p = np.radians(0.5), 0.05
    from openvins_py.utils import quat_ops
    q_est = np.array([quat_ops.quat_multiply(quat_ops.quat_inverse(
        quat_ops.quat_from_small_angle(rng.normal(0, sig_o, 3))), q) for q in gt.quats])
    p_est = gt.positions - rng.normal(0, sig_p, (len(gt), 3))
    cov = [sig_o ** 2, 0, 0, sig_o ** 2, 0, sig_o ** 2, sig_p ** 2, 0, 0, sig_p ** 2, 0,
           sig_p ** 2]
    L.write_tum(tmp_path / "gt.txt", gt)
    with open(tmp_path / "est.txt", "w") as fh:
        fh.write("# timestamp(s) tx ty tz qx qy qz qw Pr11 Pr12 Pr13 Pr22 Pr23 Pr33 "
                 "Pt11 Pt12 Pt13 Pt22 Pt23 Pt33\n")
        for t, p, q in zip(gt.timestamps, p_est, q_est):
            fh.write(" ".join(f"{v:.12g}" for v in [t, *p, *q, *cov]) + "\n")
    js = tmp_path / "o.json"
    assert cli.error_singlerun(["none", str(tmp_path / "gt.txt"), str(tmp_path / "est.txt"),
                                "--json", str(js), "--plot-dir", str(tmp_path / "p")]) == 0
    d = json.loads(js.read_text())
    assert abs(d["nees"]["mean_ori"] - 3) < 0.25 and abs(d["nees"]["mean_pos"] - 3) < 0.25
    assert (tmp_path / "p" / "error_ori.png").exists()
    assert "NEES: mean_ori" in capsys.readouterr().out


def _write_tum_rows(path, t, p, R_BtoW):
    from scipy.spatial.transform import Rotation
    q = Rotation.from_matrix(R_BtoW).as_quat()  # TUM: x y z w of the body-to-world rotation
    np.savetxt(path, np.column_stack([t, p, q]), fmt="%.12f")


@pytest.mark.parametrize("mode", ["se3", "posyaw"])
def test_error_singlerun_ate_of_a_known_offset_is_known_in_closed_form(mode, tmp_path):
    """The estimate is the truth moved by a rigid transform (yaw-only for posyaw) plus offsets
    of known size that no alignment can absorb: +-c along the world z axis alternating on pairs
    of poses at one position (zero mean, uncorrelated with the positions), and an orientation
    error of +-delta about x. After alignment the ATE is exactly c and delta."""
    from scipy.spatial.transform import Rotation
    rng = np.random.default_rng(5)
    n = 200
    s = np.linspace(0.0, 2 * np.pi, n // 2)
    centers = np.column_stack([3 * np.cos(s), 2 * np.sin(2 * s), 0.5 * np.sin(3 * s)])
    p_gt = np.repeat(centers, 2, axis=0)  # every position twice: the +c and the -c pose
    R_gt = Rotation.from_rotvec(rng.normal(0, 0.6, (n, 3))).as_matrix()
    t = 100.0 + 0.05 * np.arange(n)
    c, delta = 0.05, np.radians(2.0)
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    if mode == "se3":
        R_a = Rotation.from_rotvec([0.3, -0.2, 1.1]).as_matrix()
    else:
        R_a = Rotation.from_rotvec([0.0, 0.0, 1.1]).as_matrix()
    t_a = np.array([4.0, -2.0, 1.5])
    # offsets along the world z axis, so that their sum against the (paired) positions is zero
    d = c * sign[:, None] * np.array([0.0, 0.0, 1.0])
    p_est = (R_a @ (p_gt + d).T).T + t_a
    R_err = Rotation.from_rotvec(delta * sign[:, None] * np.array([1.0, 0.0, 0.0])).as_matrix()
    R_est = np.einsum("ij,njk,nkl->nil", R_a, R_gt, R_err)
    gt, est = tmp_path / "gt.txt", tmp_path / "est.txt"
    _write_tum_rows(gt, t, p_gt, R_gt)
    _write_tum_rows(est, t, p_est, R_est)
    js = tmp_path / "out.json"
    assert cli.error_singlerun([mode, str(gt), str(est), "--json", str(js)]) == 0
    ate = json.loads(js.read_text())["ate"]
    # files hold 12 decimals: errors of ~1e-12 m / rad, far below what is compared
    assert ate["rmse_pos"] == pytest.approx(c, rel=1e-9)
    assert ate["mean_pos"] == pytest.approx(c, rel=1e-9)
    assert ate["max_pos"] == pytest.approx(c, rel=1e-9)
    assert ate["std_pos"] == pytest.approx(0.0, abs=1e-9)
    assert ate["rmse_ori"] == pytest.approx(np.degrees(delta), rel=1e-9)
    assert ate["min_ori"] == pytest.approx(np.degrees(delta), rel=1e-9)
