"""SE(3) B-spline and TUM trajectory reader: interpolation of the trajectory, exactness,
derivatives, range and bad input."""
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm, logm
from scipy.spatial.transform import Rotation, Slerp

from openvins_py.sim import (BsplineSE3, SplineRangeError, Trajectory, TrajectoryError, load_tum,
                             write_tum)
from openvins_py.sim.bspline import SplineFitError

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


def _relative_spline(path, interpolate=True):
    """Spline of a trajectory file with times shifted to start at 0 (finite differences and
    1e-9 pose checks need fine time resolution, which absolute Unix times in float64 lack)."""
    tr = load_tum(path)
    tr.times = tr.times - tr.times[0]
    return BsplineSE3.from_trajectory(tr, interpolate=interpolate), tr


def _resampled_reference(tr, times):
    """File poses at ``times``: SciPy Slerp for rotation, linear position (independent of the
    resampling kernel)."""
    R = Slerp(tr.times, Rotation.from_quat(tr.q_GtoI))(times).as_matrix()
    p = np.column_stack([np.interp(times, tr.times, tr.p_IinG[:, c]) for c in range(3)])
    return R, p


def _pose_errors(R_a, p_a, R_b, p_b):
    """Per-pose rotation angle (rad) and position distance (m)."""
    ang = Rotation.from_matrix(np.einsum("nji,njk->nik", R_a, R_b)).magnitude()
    return ang, np.linalg.norm(p_a - p_b, axis=1)


def _pose_matrix(R, p):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


# ------------------------------------------------------------------ exactness at control times
def test_constant_twist_trajectory_is_reproduced_exactly():
    # A constant-twist motion T_k = T0 exp(k xi) is the one case where the approximating cubic
    # B-spline passes through its control poses: the interpolating fit has nothing to correct,
    # and the spline must equal the geodesic everywhere.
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
    assert sp.fit_iterations <= 1
    assert np.abs(sp.ctrl_T - BsplineSE3.from_trajectory(traj, interpolate=False).ctrl_T).max() < 1e-12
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
def test_spline_interpolates_resampled_poses_at_control_times(path):
    if not path.is_file():
        pytest.skip(f"{path} absent")
    sp, tr = _relative_spline(path)
    assert sp.interpolated and 1 <= sp.fit_iterations <= 10
    ct = sp.control_times
    R_ref, p_ref = _resampled_reference(tr, ct)
    # The resampling kernel agrees with the SciPy reference (sample_T are the fit targets).
    assert np.abs(sp.sample_T[:, :3, :3] - R_ref).max() < 1e-12
    assert np.abs(sp.sample_T[:, :3, 3] - p_ref).max() < 1e-12
    # Every control time of the valid interval [t_1, t_{N-2}], both ends included.
    k = sp.evaluate(ct[1:-1])
    ang, dist = _pose_errors(k["R_ItoG"], k["p_IinG"], R_ref[1:-1], p_ref[1:-1])
    assert ang.max() < 1e-9 and dist.max() < 1e-9
    # Non-trivial: the control poses moved away from the samples (the plain spline misses them).
    k0 = BsplineSE3.from_trajectory(tr, interpolate=False).evaluate(ct[1:-1])
    ang0, dist0 = _pose_errors(k0["R_ItoG"], k0["p_IinG"], R_ref[1:-1], p_ref[1:-1])
    assert max(ang0.max(), dist0.max()) > 1e-4
    # End control poses are the samples themselves.
    assert np.array_equal(sp.ctrl_T[[0, -1]], sp.sample_T[[0, -1]])


@pytest.mark.parametrize("path", [UDEL] + SHIPPED, ids=lambda p: p.stem)
def test_plain_spline_uses_resampled_poses_as_control_points(path):
    # interpolate=False: OpenVINS behaviour, the spline approximates the poses with a deviation
    # of ~dt^2/6 * acceleration (mm level), and stays close to the interpolating spline.
    if not path.is_file():
        pytest.skip(f"{path} absent")
    sp0, tr = _relative_spline(path, interpolate=False)
    assert not sp0.interpolated and sp0.fit_iterations == 0
    ct = sp0.control_times
    R_ref, p_ref = _resampled_reference(tr, ct)
    assert sp0.ctrl_T is sp0.sample_T
    assert np.abs(sp0.ctrl_T[:, :3, :3] - R_ref).max() < 1e-12
    assert np.abs(sp0.ctrl_T[:, :3, 3] - p_ref).max() < 1e-12
    k0 = sp0.evaluate(ct[1:-1])
    ang, dist = _pose_errors(k0["R_ItoG"], k0["p_IinG"], R_ref[1:-1], p_ref[1:-1])
    assert 1e-5 < dist.max() < 0.02 and ang.max() < 0.02
    sp = BsplineSE3.from_trajectory(tr)
    t = np.linspace(sp.start_time, sp.end_time, 2000)
    assert np.abs(sp.evaluate(t)["p_IinG"] - sp0.evaluate(t)["p_IinG"]).max() < 0.02


def test_from_file_interpolates_by_default_and_keeps_absolute_times():
    path = SHIPPED[0]
    sp = BsplineSE3.from_file(path)
    sp0 = BsplineSE3.from_file(path, interpolate=False)
    assert sp.interpolated and not sp0.interpolated
    assert sp.t0 == sp0.t0 and sp.dt == sp0.dt and sp.num_control == sp0.num_control
    assert np.array_equal(sp.sample_T, sp0.ctrl_T)
    tr = load_tum(path)
    R_ref, p_ref = _resampled_reference(tr, sp.control_times[1:-1])
    k = sp.evaluate(sp.control_times[1:-1])
    ang, dist = _pose_errors(k["R_ItoG"], k["p_IinG"], R_ref, p_ref)
    assert ang.max() < 1e-9 and dist.max() < 1e-9


def test_interpolating_constructor_passes_through_given_poses():
    rng = np.random.default_rng(11)
    n = 12
    rot = Rotation.from_rotvec(np.cumsum(rng.normal(scale=0.1, size=(n, 3)), axis=0)).as_matrix()
    T = np.array([_pose_matrix(rot[j], rng.normal(scale=0.2, size=3) + [0.05 * j, 0, 0])
                  for j in range(n)])
    sp = BsplineSE3.interpolating(T, 3.0, 0.1)
    k = sp.evaluate(3.0 + 0.1 * np.arange(1, n - 1))
    ang, dist = _pose_errors(k["R_ItoG"], k["p_IinG"], T[1:-1, :3, :3], T[1:-1, :3, 3])
    assert ang.max() < 1e-9 and dist.max() < 1e-9
    # Minimal spline: 4 control poses, two interior knots.
    sp4 = BsplineSE3.interpolating(T[:4], 0.0, 0.1)
    k4 = sp4.evaluate([0.1, 0.2])
    assert np.abs(k4["p_IinG"] - T[1:3, :3, 3]).max() < 1e-9


def test_jerky_trajectory_fails_to_fit_with_clear_error(tmp_path):
    # Random 2 rad rotation and random 1 m jump every sample: no smooth interpolant exists.
    rng = np.random.default_rng(5)
    n = 40
    rv = rng.normal(size=(n, 3))
    rv *= 2.0 / np.linalg.norm(rv, axis=1)[:, None]
    R = Rotation.identity()
    q = []
    for k in range(n):
        R = R * Rotation.from_rotvec(rv[k])
        q.append(R.as_quat())
    f = tmp_path / "jerky.txt"
    write_tum(f, 0.05 * np.arange(n), rng.normal(size=(n, 3)), np.array(q))
    with pytest.raises(SplineFitError, match=r"jerky\.txt.*did not converge in 30 iteration"):
        BsplineSE3.from_file(f)
    assert not BsplineSE3.from_file(f, interpolate=False).interpolated


# ------------------------------------------------------------------ derivatives
@pytest.mark.parametrize("path,interpolate", [(UDEL, True), (SHIPPED[0], True),
                                               (SHIPPED[1], True), (SHIPPED[0], False)],
                         ids=["udel_gore", "handheld_walk", "drone_figure8", "handheld_plain"])
def test_derivatives_match_finite_differences(path, interpolate):
    if not path.is_file():
        pytest.skip(f"{path} absent")
    sp, _ = _relative_spline(path, interpolate)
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
