"""SE(3) B-spline and TUM trajectory reader: exactness, derivatives, range and bad input."""
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm, logm
from scipy.spatial.transform import Rotation

from openvins_py.sim import BsplineSE3, SplineRangeError, Trajectory, TrajectoryError, load_tum

REPO = Path(__file__).resolve().parents[2]
SHARED_TRAJ = REPO.parent / "shared" / "data" / "trajectories"
UDEL = SHARED_TRAJ / "udel_gore.txt"
SHIPPED = [REPO / "data" / "trajectories" / "handheld_walk.txt",
           REPO / "data" / "trajectories" / "drone_figure8.txt"]


def _hat(xi):
    w, u = xi[:3], xi[3:]
    H = np.zeros((4, 4))
    H[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
    H[:3, 3] = u
    return H


def _relative_spline(path):
    """Spline of a trajectory file with times shifted to start at 0 (finite differences need
    fine time resolution, which absolute Unix times in float64 do not have)."""
    tr = load_tum(path)
    tr.times = tr.times - tr.times[0]
    return BsplineSE3.from_trajectory(tr), tr


def _pose_matrix(R, p):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


# ------------------------------------------------------------------ exactness at control times
def test_constant_twist_trajectory_is_reproduced_exactly():
    # A constant-twist motion T_k = T0 exp(k xi) is the one case where the approximating cubic
    # B-spline passes through its control poses; it must then equal the geodesic everywhere.
    dt = 0.05
    xi = np.array([0.02, -0.015, 0.03, 0.04, 0.01, -0.02])
    T0 = _pose_matrix(Rotation.from_rotvec([0.3, -0.2, 1.0]).as_matrix(), [1.0, -2.0, 0.5])
    n = 40
    Ts = [T0 @ expm(k * _hat(xi)) for k in range(n)]
    times = 100.0 + dt * np.arange(n)
    R = np.array([T[:3, :3] for T in Ts])
    traj = Trajectory(times, np.array([T[:3, 3] for T in Ts]),
                      Rotation.from_matrix(R).as_quat())  # Hamilton R_ItoG == JPL q_GtoI
    sp = BsplineSE3.from_trajectory(traj)
    assert sp.dt == pytest.approx(dt)
    t_eval = np.concatenate([times[1:-2], times[1:-2] + 0.37 * dt])
    k = sp.evaluate(t_eval)
    for m, t in enumerate(t_eval):
        T_ref = T0 @ expm((t - times[0]) / dt * _hat(xi))
        assert np.abs(k["R_ItoG"][m] - T_ref[:3, :3]).max() < 1e-9
        assert np.abs(k["p_IinG"][m] - T_ref[:3, 3]).max() < 1e-9
        # Body twist is constant: w = xi_w / dt, v_G = R xi_u / dt.
        assert np.abs(k["w_IinI"][m] - xi[:3] / dt).max() < 1e-9
        assert np.abs(k["v_IinG"][m] - T_ref[:3, :3] @ xi[3:] / dt).max() < 1e-9
        assert np.abs(k["alpha_IinI"][m]).max() < 1e-8
        # a_G = d/dt (R u/dt) = R [w]x u / dt^2.
        a_ref = T_ref[:3, :3] @ np.cross(xi[:3], xi[3:]) / dt ** 2
        assert np.abs(k["a_IinG"][m] - a_ref).max() < 1e-8


def _reference_pose(ctrl, i, u):
    """Seed formula with SciPy expm/logm: T_{i-1} A0 A1 A2 at u in segment [t_i, t_{i+1})."""
    B = [(5 + 3 * u - 3 * u ** 2 + u ** 3) / 6, (1 + 3 * u + 3 * u ** 2 - 2 * u ** 3) / 6, u ** 3 / 6]
    T = ctrl[i - 1].copy()
    for j in range(3):
        Om = np.real(logm(np.linalg.inv(ctrl[i - 1 + j]) @ ctrl[i + j]))
        T = T @ expm(B[j] * Om)
    return T


@pytest.mark.parametrize("which", ["udel", "handheld"])
def test_pose_at_control_times_matches_seed_formula(which):
    path = UDEL if which == "udel" else SHIPPED[0]
    if not path.is_file():
        pytest.skip(f"{path} absent")
    sp, _ = _relative_spline(path)
    rng = np.random.default_rng(3)
    idx = rng.choice(np.arange(1, sp.num_control - 3), 25, replace=False)
    ct = sp.control_times
    for i in idx:
        for u in (0.0, 0.5):
            T_ref = _reference_pose(sp.ctrl_T, i, u)
            R, p = sp.get_pose(ct[i] + u * sp.dt)
            assert np.abs(R.T - T_ref[:3, :3]).max() < 1e-9
            assert np.abs(p - T_ref[:3, 3]).max() < 1e-9


@pytest.mark.parametrize("path", [UDEL] + SHIPPED, ids=lambda p: p.stem)
def test_spline_follows_the_file_closely(path):
    # The spline approximates the poses; deviation is ~dt^2/6 * acceleration (mm level).
    if not path.is_file():
        pytest.skip(f"{path} absent")
    sp, tr = _relative_spline(path)
    ct = sp.control_times[1:-2]
    nearest = np.clip(np.searchsorted(tr.times, ct - 1e-6), 0, len(tr) - 1)
    assert np.abs(tr.times[nearest] - ct).max() < 1e-5
    k = sp.evaluate(ct)
    dev = np.linalg.norm(k["p_IinG"] - tr.p_IinG[nearest], axis=1)
    assert dev.max() < 0.02
    R_file = Rotation.from_quat(tr.q_GtoI[nearest]).as_matrix()
    ang = Rotation.from_matrix(np.einsum("nji,njk->nik", R_file, k["R_ItoG"])).magnitude()
    assert ang.max() < 0.02


# ------------------------------------------------------------------ derivatives
@pytest.mark.parametrize("path", [UDEL] + SHIPPED, ids=lambda p: p.stem)
def test_derivatives_match_finite_differences(path):
    if not path.is_file():
        pytest.skip(f"{path} absent")
    sp, _ = _relative_spline(path)
    rng = np.random.default_rng(7)
    seg = rng.integers(1, sp.num_control - 3, 40)
    t_mid = sp.t0 + (seg + rng.uniform(0.2, 0.8, seg.size)) * sp.dt  # away from knots
    # Five-point stencils (O(h^4)): small truncation at an h large enough that the ~1e-15
    # relative rounding of the pose stays far below the tolerance.
    h = 1e-3
    k = [sp.evaluate(t_mid + j * h) for j in (-2, -1, 0, 1, 2)]
    k0 = k[2]

    def d1(key):
        f = [x[key] for x in k]
        return (f[0] - 8 * f[1] + 8 * f[3] - f[4]) / (12 * h)

    def d2(key):
        f = [x[key] for x in k]
        return (-f[0] + 16 * f[1] - 30 * f[2] + 16 * f[3] - f[4]) / (12 * h ** 2)

    def rel(a, b):
        return np.linalg.norm(a - b, axis=1) / np.maximum(np.linalg.norm(b, axis=1), 1e-2)

    v_fd = d1("p_IinG")
    a_fd = d2("p_IinG")
    W = np.transpose(k0["R_ItoG"], (0, 2, 1)) @ d1("R_ItoG")
    w_fd = 0.5 * np.column_stack([W[:, 2, 1] - W[:, 1, 2], W[:, 0, 2] - W[:, 2, 0],
                                  W[:, 1, 0] - W[:, 0, 1]])
    alpha_fd = d1("w_IinI")
    assert rel(k0["v_IinG"], v_fd).max() < 1e-5
    assert rel(k0["a_IinG"], a_fd).max() < 1e-5
    assert rel(k0["w_IinI"], w_fd).max() < 1e-5
    assert rel(k0["alpha_IinI"], alpha_fd).max() < 1e-5


def test_velocity_is_continuous_across_knots():
    sp, _ = _relative_spline(SHIPPED[1])
    knots = sp.control_times[5:50]
    eps = 1e-7
    a = sp.evaluate(knots - eps)
    b = sp.evaluate(knots + eps)
    for key in ("p_IinG", "v_IinG", "a_IinG", "w_IinI", "alpha_IinI"):
        assert np.abs(a[key] - b[key]).max() < 1e-4, key


# ------------------------------------------------------------------ range and bad input
def test_outside_spline_raises():
    sp, _ = _relative_spline(SHIPPED[0])
    with pytest.raises(SplineRangeError, match="outside the spline interval"):
        sp.evaluate(sp.start_time - 0.01)
    with pytest.raises(SplineRangeError, match="handheld_walk"):
        sp.get_pose(sp.end_time + 0.01)
    with pytest.raises(SplineRangeError):
        sp.evaluate([sp.start_time, np.nan])
    sp.evaluate([sp.start_time, sp.end_time])  # both ends are valid
    assert sp.contains(sp.start_time) and not sp.contains(sp.end_time + 1.0)


def test_reader_ignores_comments_and_extra_columns(tmp_path):
    f = tmp_path / "t.txt"
    f.write_text("# format: timestamp tx ty tz qx qy qz qw Ptx\n"
                 + "".join(f"{k * 0.05:.2f} {k} 0 0 0 0 0 1 9 9 9\n# mid comment\n\n"
                           for k in range(6)))
    tr = load_tum(f)
    assert len(tr) == 6
    assert np.allclose(tr.p_IinG[:, 0], np.arange(6))
    assert np.allclose(tr.q_GtoI, [0, 0, 0, 1])
    if UDEL.is_file():
        tr = load_tum(UDEL)
        first = UDEL.read_text().splitlines()[1].split()
        assert tr.times[0] == float(first[0])
        assert np.allclose(tr.q_GtoI[0], np.array(first[4:8], float) / np.linalg.norm(np.array(first[4:8], float)))


def _write(tmp_path, rows):
    f = tmp_path / "bad.txt"
    f.write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(rows) + "\n")
    return f


GOOD = [f"{k * 0.05:.2f} 0 0 0 0 0 0 1" for k in range(6)]


def test_reader_rejects_non_monotonic_timestamps(tmp_path):
    rows = list(GOOD)
    rows[3] = "0.05 0 0 0 0 0 0 1"
    f = _write(tmp_path, rows)
    with pytest.raises(TrajectoryError, match=rf"bad\.txt:5: non-monotonic timestamp"):
        load_tum(f)
    rows[3] = rows[2]
    with pytest.raises(TrajectoryError, match=rf"bad\.txt:5: duplicated timestamp"):
        load_tum(_write(tmp_path, rows))


def test_reader_rejects_nan_and_garbage(tmp_path):
    rows = list(GOOD)
    rows[2] = "0.10 0 nan 0 0 0 0 1"
    with pytest.raises(TrajectoryError, match=r"bad\.txt:4: NaN or infinite"):
        load_tum(_write(tmp_path, rows))
    rows[2] = "0.10 0 0 0 0 0 0 inf"
    with pytest.raises(TrajectoryError, match=r"bad\.txt:4: NaN or infinite"):
        load_tum(_write(tmp_path, rows))
    rows[2] = "0.10 0 0 zero 0 0 0 1"
    with pytest.raises(TrajectoryError, match=r"bad\.txt:4: non-numeric"):
        load_tum(_write(tmp_path, rows))
    rows[2] = "0.10 0 0 0 0 0 1"
    with pytest.raises(TrajectoryError, match=r"bad\.txt:4: expected at least 8 columns"):
        load_tum(_write(tmp_path, rows))
    rows[2] = "0.10 0 0 0 0 0 0 0"
    with pytest.raises(TrajectoryError, match=r"bad\.txt:4: zero quaternion"):
        load_tum(_write(tmp_path, rows))


def test_reader_rejects_too_few_poses(tmp_path):
    f = _write(tmp_path, GOOD[:3])
    with pytest.raises(TrajectoryError, match=r"bad\.txt: only 3 pose\(s\) \(last data at line 4\)"):
        load_tum(f)
    with pytest.raises(TrajectoryError, match="bad.txt"):
        BsplineSE3.from_file(f)
    with pytest.raises(TrajectoryError, match="cannot read"):
        load_tum(tmp_path / "missing.txt")
