"""Readers, writers and converters for trajectory, full-state, timing and resource files.

Conventions:
- A :class:`Trajectory` holds TUM rows: ``timestamp tx ty tz qx qy qz qw`` with the Hamilton
  quaternion of the body pose in the global frame (``R_ItoG``). Its four components are the
  JPL ``q_GtoI`` of the estimator (see ``openvins_py.utils.quat_ops``).
- Every reader raises :class:`EvalInputError` (a ``ValueError``) or ``FileNotFoundError`` whose
  message names the file (and line where it applies).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np


class EvalInputError(ValueError):
    """Bad evaluation input (empty file, wrong columns, no overlap, ...); message names the file."""


# --------------------------------------------------------------------------------------------
# Generic numeric table reading
# --------------------------------------------------------------------------------------------

def _check_file(path) -> Path:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: file not found")
    if not path.is_file():
        raise EvalInputError(f"{path}: not a regular file")
    return path


def _read_numeric_rows(path, delimiter=None, comment="#"):
    """Rows of floats of a text file (``comment`` lines and blank lines skipped).

    Returns ``(rows, line_numbers, header_lines)``; rows keep their own length so callers
    can check column counts and report the offending line.
    """
    path = _check_file(path)
    rows, lines, headers = [], [], []
    with open(path, "r", encoding="utf-8", errors="replace") as fh:
        for lineno, raw in enumerate(fh, start=1):
            text = raw.strip()
            if not text:
                continue
            if text.startswith(comment):
                headers.append(text)
                continue
            if delimiter is None:
                parts = text.replace(",", " ").split()
            else:
                parts = [p.strip() for p in text.split(delimiter)]
                if parts and parts[-1] == "":
                    parts = parts[:-1]
            try:
                values = [float(p) for p in parts]
            except ValueError:
                if not rows and not headers:
                    # An uncommented header line at the top (e.g. CSV with names).
                    headers.append(text)
                    continue
                raise EvalInputError(f"{path}:{lineno}: non-numeric value in line {text[:80]!r}")
            if not all(math.isfinite(v) for v in values):
                raise EvalInputError(f"{path}:{lineno}: NaN or infinite value in line {text[:80]!r}")
            rows.append(values)
            lines.append(lineno)
    return rows, lines, headers


def _to_array(path, rows, lines, min_cols, what, exact_cols=None):
    if not rows:
        raise EvalInputError(f"{path}: empty file (no {what} rows)")
    for row, lineno in zip(rows, lines):
        n = len(row)
        if (exact_cols is not None and n != exact_cols) or n < min_cols:
            need = f"{exact_cols}" if exact_cols is not None else f"at least {min_cols}"
            raise EvalInputError(
                f"{path}:{lineno}: wrong column count {n} for a {what} row (expected {need})")
    width = min(len(r) for r in rows) if exact_cols is None else exact_cols
    return np.array([r[:width] for r in rows], dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Trajectories (TUM) and EuRoC ground truth
# --------------------------------------------------------------------------------------------

@dataclass
class Trajectory:
    """Poses over time: ``timestamps (N,)`` s, ``positions (N,3)`` p_IinG, ``quats (N,4)``
    TUM ``[qx qy qz qw]`` (Hamilton body in global == JPL q_GtoI), normalized with qw >= 0.

    ``cov_ori`` / ``cov_pos`` (N,3,3) are set when the file carries the ov_eval covariance
    columns (``Pr11 Pr12 Pr13 Pr22 Pr23 Pr33 Pt11 Pt12 Pt13 Pt22 Pt23 Pt33``).
    """
    timestamps: np.ndarray
    positions: np.ndarray
    quats: np.ndarray
    name: str = ""
    path: str = ""
    cov_ori: np.ndarray | None = None
    cov_pos: np.ndarray | None = None

    def __post_init__(self):
        self.timestamps = np.ascontiguousarray(self.timestamps, dtype=np.float64)
        self.positions = np.ascontiguousarray(self.positions, dtype=np.float64).reshape(-1, 3)
        q = np.asarray(self.quats, dtype=np.float64).reshape(-1, 4)
        n = np.linalg.norm(q, axis=1, keepdims=True)
        if np.any(n < 1e-12):
            raise EvalInputError(f"{self.path or self.name}: zero-norm quaternion")
        q = q / n
        q = np.where(q[:, 3:4] < 0.0, -q, q)
        self.quats = np.ascontiguousarray(q)
        if not (len(self.timestamps) == len(self.positions) == len(self.quats)):
            raise EvalInputError(f"{self.path or self.name}: inconsistent array lengths")

    def __len__(self):
        return len(self.timestamps)

    def subset(self, idx) -> "Trajectory":
        """Copy with the rows ``idx`` only."""
        idx = np.asarray(idx)
        return Trajectory(
            self.timestamps[idx], self.positions[idx], self.quats[idx], self.name, self.path,
            None if self.cov_ori is None else self.cov_ori[idx],
            None if self.cov_pos is None else self.cov_pos[idx])

    def path_length(self) -> float:
        """Travelled distance (sum of position increments) in metres."""
        if len(self) < 2:
            return 0.0
        return float(np.sum(np.linalg.norm(np.diff(self.positions, axis=0), axis=1)))

    def rotations(self) -> np.ndarray:
        """``R_ItoG`` (N,3,3) of every pose."""
        return quats_to_rotations(self.quats)

    def has_covariance(self) -> bool:
        return self.cov_ori is not None and self.cov_pos is not None


_TUM_COV_COLS = 8 + 12


def _upper_to_sym(u):
    """(N,6) upper triangle ``11 12 13 22 23 33`` -> (N,3,3) symmetric."""
    idx = [[0, 1, 2], [1, 3, 4], [2, 4, 5]]
    return u[:, idx]


def load_tum(path, name=None) -> Trajectory:
    """Read a TUM trajectory file (``#`` comments and extra trailing columns tolerated).

    Rows with exactly 20 columns are read as ov_eval pose-with-covariance rows (upper
    triangles of the 3x3 orientation and position covariances).
    """
    path = _check_file(path)
    rows, lines, _ = _read_numeric_rows(path)
    data = _to_array(path, rows, lines, 8, "TUM pose (timestamp tx ty tz qx qy qz qw)")
    order = np.argsort(data[:, 0], kind="stable")
    data = data[order]
    traj = Trajectory(data[:, 0], data[:, 1:4], data[:, 4:8],
                      name=name if name is not None else path.stem, path=str(path))
    if data.shape[1] == _TUM_COV_COLS:
        traj.cov_ori = _upper_to_sym(data[:, 8:14])
        traj.cov_pos = _upper_to_sym(data[:, 14:20])
    return traj


def write_tum(path, traj: Trajectory, header=True) -> None:
    """Write ``traj`` as a TUM file (with a ``#`` header line)."""
    path = Path(path)
    data = np.column_stack([traj.timestamps, traj.positions, traj.quats])
    with open(path, "w", encoding="utf-8") as fh:
        if header:
            fh.write("# timestamp(s) tx ty tz qx qy qz qw\n")
        np.savetxt(fh, data, fmt=["%.9f"] + ["%.9f"] * 7)


def load_euroc_csv(path, name=None) -> Trajectory:
    """Read an EuRoC/ASL ground-truth CSV (``time(ns), p xyz, q wxyz, ...``) as a trajectory."""
    path = _check_file(path)
    rows, lines, _ = _read_numeric_rows(path)
    data = _to_array(path, rows, lines, 8, "EuRoC ground-truth (time_ns p_xyz q_wxyz)")
    ints = _euroc_times_exact(path)
    if len(ints) == len(data) and all(v is not None for v in ints):
        # Integer nanoseconds: split so the seconds keep float64 precision.
        t = np.array([v // 10**9 + (v % 10**9) * 1e-9 for v in ints])
    else:
        t = data[:, 0] * 1e-9
    quats = data[:, [5, 6, 7, 4]]
    order = np.argsort(t, kind="stable")
    return Trajectory(t[order], data[order, 1:4], quats[order],
                      name=name if name is not None else path.stem, path=str(path))


def _euroc_times_exact(path):
    """Nanosecond timestamps parsed as integers (float parsing would round them)."""
    out = []
    with open(path, "r", encoding="utf-8", errors="replace") as fh:
        for raw in fh:
            text = raw.strip()
            if not text or text.startswith("#"):
                continue
            first = text.replace(",", " ").split()[0]
            try:
                out.append(int(first))
            except ValueError:
                out.append(None)
    return out


def format_convert(path) -> list[Path]:
    """Convert an EuRoC CSV file, or every ``*.csv`` below a folder, into TUM ``.txt`` files
    written beside the inputs. Returns the written paths."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: file or folder not found")
    files = sorted(path.rglob("*.csv")) if path.is_dir() else [path]
    if path.is_dir() and not files:
        raise EvalInputError(f"{path}: no .csv files found in folder")
    written = []
    for f in files:
        traj = load_euroc_csv(f)
        ints = [v for v in _euroc_times_exact(f) if v is not None]
        out = f.with_suffix(".txt")
        data = np.column_stack([traj.positions, traj.quats])
        if len(ints) == len(traj):
            ints_sorted = sorted(ints)
            stamps = [f"{v // 10**9}.{v % 10**9:09d}" for v in ints_sorted]
        else:
            stamps = [f"{t:.9f}" for t in traj.timestamps]
        with open(out, "w", encoding="utf-8") as fh:
            fh.write("# timestamp(s) tx ty tz qx qy qz qw\n")
            for s, row in zip(stamps, data):
                fh.write(s + " " + " ".join(f"{v:.9f}" for v in row) + "\n")
        written.append(out)
    return written


def load_trajectory(path, name=None) -> Trajectory:
    """TUM ``.txt`` or EuRoC ``.csv`` (chosen by extension)."""
    if str(path).lower().endswith(".csv"):
        return load_euroc_csv(path, name)
    return load_tum(path, name)


# --------------------------------------------------------------------------------------------
# Association
# --------------------------------------------------------------------------------------------

def associate_indices(t_est, t_gt, max_diff=0.02, offset=0.0):
    """Nearest-timestamp association: for each estimate stamp, the closest ground-truth stamp
    (``t_gt + offset``) if within ``max_diff`` s. Both arrays sorted. Returns index arrays."""
    t_est = np.asarray(t_est, dtype=np.float64)
    t_gt = np.asarray(t_gt, dtype=np.float64) + offset
    if len(t_est) == 0 or len(t_gt) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    hi = np.clip(np.searchsorted(t_gt, t_est, side="right"), 0, len(t_gt) - 1)
    lo = np.clip(hi - 1, 0, len(t_gt) - 1)
    d_hi = np.abs(t_gt[hi] - t_est)
    d_lo = np.abs(t_est - t_gt[lo])
    best = np.where(d_hi < d_lo, hi, lo)
    diff = np.minimum(d_hi, d_lo)
    keep = diff <= max_diff
    return np.nonzero(keep)[0].astype(np.int64), best[keep].astype(np.int64)


def associate(est: Trajectory, gt: Trajectory, max_diff=0.02, offset=0.0):
    """Matched copies ``(est_sub, gt_sub)`` with equal length; raises when nothing overlaps."""
    i_est, i_gt = associate_indices(est.timestamps, gt.timestamps, max_diff, offset)
    if len(i_est) == 0:
        raise EvalInputError(
            f"no overlapping timestamps between {est.path or est.name} "
            f"[{est.timestamps[0]:.3f}, {est.timestamps[-1]:.3f}] and {gt.path or gt.name} "
            f"[{gt.timestamps[0]:.3f}, {gt.timestamps[-1]:.3f}] (max diff {max_diff} s)")
    return est.subset(i_est), gt.subset(i_gt)


# --------------------------------------------------------------------------------------------
# Full-state files (state_estimate.txt, state_groundtruth.txt, state_std.txt)
# --------------------------------------------------------------------------------------------

_STATE_BASE = 1 + 4 + 3 + 3 + 3 + 3 + 1 + 1   # ... t_offset num_cams
_STATE_PER_CAM = 8 + 4 + 3
_STD_BASE = 1 + 3 + 3 + 3 + 3 + 3 + 1 + 1
_STD_PER_CAM = 8 + 3 + 3
# After the cameras (OpenVINS v2.7, optional for files of earlier writers): imu_model, dw (6),
# da (6), tg (9), q_GYROtoIMU, q_ACCtoIMU (4 each; 3 each in the std file).
_STATE_IMU_INTR = 1 + 6 + 6 + 9 + 4 + 4
_STD_IMU_INTR = 1 + 6 + 6 + 9 + 3 + 3


@dataclass
class FullState:
    """Full estimator state per timestep (values, or standard deviations when ``is_std``).

    Value files: ``q_GtoI (N,4)`` JPL, ``p_IinG``, ``v_IinG``, ``b_g``, ``b_a`` (N,3),
    ``t_offset (N,)``, ``intrinsics (N,C,8)``, ``q_ItoC (N,C,4)``, ``p_IinC (N,C,3)``.
    Std files: ``ori`` holds the 3 orientation sigmas in place of ``q_GtoI``; ``q_ItoC`` holds
    3 extrinsic-orientation sigmas.
    IMU intrinsics (None in files without them): ``imu_model (N,)`` (0 kalibr, 1 rpng),
    ``dw``, ``da`` (N,6), ``tg`` (N,9, T_g column-wise), ``q_GYROtoIMU``, ``q_ACCtoIMU`` (N,4; N,3
    sigmas in std files).
    """
    timestamps: np.ndarray
    q_GtoI: np.ndarray
    p_IinG: np.ndarray
    v_IinG: np.ndarray
    b_g: np.ndarray
    b_a: np.ndarray
    t_offset: np.ndarray
    num_cams: int
    intrinsics: np.ndarray
    q_ItoC: np.ndarray
    p_IinC: np.ndarray
    is_std: bool = False
    path: str = ""
    imu_model: np.ndarray = None
    dw: np.ndarray = None
    da: np.ndarray = None
    tg: np.ndarray = None
    q_GYROtoIMU: np.ndarray = None
    q_ACCtoIMU: np.ndarray = None

    def __len__(self):
        return len(self.timestamps)

    @property
    def has_imu_intrinsics(self) -> bool:
        return self.dw is not None

    def subset(self, idx) -> "FullState":
        idx = np.asarray(idx)
        intr = [None if a is None else a[idx] for a in (self.imu_model, self.dw, self.da, self.tg,
                                                         self.q_GYROtoIMU, self.q_ACCtoIMU)]
        return FullState(self.timestamps[idx], self.q_GtoI[idx], self.p_IinG[idx],
                         self.v_IinG[idx], self.b_g[idx], self.b_a[idx], self.t_offset[idx],
                         self.num_cams, self.intrinsics[idx], self.q_ItoC[idx],
                         self.p_IinC[idx], self.is_std, self.path, *intr)

    def to_trajectory(self, name=None) -> Trajectory:
        """Pose part as a TUM trajectory (JPL q_GtoI has the TUM components)."""
        return Trajectory(self.timestamps, self.p_IinG, self.q_GtoI,
                          name=name or Path(self.path).stem, path=self.path)


def _load_state_like(path, is_std):
    path = _check_file(path)
    rows, lines, _ = _read_numeric_rows(path)
    base, per_cam = (_STD_BASE, _STD_PER_CAM) if is_std else (_STATE_BASE, _STATE_PER_CAM)
    n_intr = _STD_IMU_INTR if is_std else _STATE_IMU_INTR
    with_intr = None
    what = "state std" if is_std else "full state"
    if not rows:
        raise EvalInputError(f"{path}: empty file (no {what} rows)")
    ncam_col = base - 1
    num_cams = None
    for row, lineno in zip(rows, lines):
        if len(row) < base:
            raise EvalInputError(f"{path}:{lineno}: wrong column count {len(row)} for a "
                                 f"{what} row (expected at least {base})")
        nc = int(round(row[ncam_col]))
        if num_cams is None:
            num_cams = nc
        if nc != num_cams or nc < 0:
            raise EvalInputError(f"{path}:{lineno}: num_cams {nc} differs from first row "
                                 f"({num_cams})")
        expect = base + per_cam * nc
        if len(row) not in (expect, expect + n_intr) or (
                with_intr is not None and (len(row) == expect + n_intr) != with_intr):
            raise EvalInputError(f"{path}:{lineno}: wrong column count {len(row)} for a "
                                 f"{what} row with {nc} cameras (expected {expect}, or "
                                 f"{expect + n_intr} with the IMU intrinsics, as the first row)")
        with_intr = len(row) == expect + n_intr
    d = np.array(rows, dtype=np.float64)
    C = num_cams
    end = base + per_cam * C
    cams = d[:, base:end].reshape(len(d), C, per_cam)
    intr = [None] * 6
    if with_intr:
        nr = 3 if is_std else 4
        sizes = (1, 6, 6, 9, nr, nr)
        o = end
        for i, n in enumerate(sizes):
            intr[i] = d[:, o:o + n].copy()
            o += n
        intr[0] = np.round(intr[0][:, 0]).astype(int)
    o = 1
    nq = 3 if is_std else 4
    q = d[:, o:o + nq]; o += nq
    p = d[:, o:o + 3]; o += 3
    v = d[:, o:o + 3]; o += 3
    bg = d[:, o:o + 3]; o += 3
    ba = d[:, o:o + 3]; o += 3
    toff = d[:, o]
    ne = 3 if is_std else 4
    return FullState(d[:, 0].copy(), q.copy(), p.copy(), v.copy(), bg.copy(), ba.copy(),
                     toff.copy(), C, cams[:, :, 0:8].copy(), cams[:, :, 8:8 + ne].copy(),
                     cams[:, :, 8 + ne:8 + ne + 3].copy(), is_std, str(path), *intr)


def load_state(path) -> FullState:
    """Read ``state_estimate.txt`` / ``state_groundtruth.txt``."""
    return _load_state_like(path, is_std=False)


def load_state_std(path) -> FullState:
    """Read ``state_std.txt`` (standard deviations of the error state)."""
    return _load_state_like(path, is_std=True)


# --------------------------------------------------------------------------------------------
# Timing and resource logs
# --------------------------------------------------------------------------------------------

@dataclass
class TimingData:
    """Per-frame component times: ``names`` of the columns after the timestamp (last one is
    the total), ``timestamps (N,)``, ``values (N, len(names))`` seconds."""
    names: list
    timestamps: np.ndarray
    values: np.ndarray
    path: str = ""

    @property
    def name(self):
        return Path(self.path).stem


def load_timing(path) -> TimingData:
    """Read a timing CSV: header ``timestamp,<component>,...,total`` (ours) or ``#timestamp
    (sec),...`` (ov_eval), then one comma-separated row per frame."""
    path = _check_file(path)
    header = None
    rows, lines = [], []
    with open(path, "r", encoding="utf-8", errors="replace") as fh:
        for lineno, raw in enumerate(fh, start=1):
            text = raw.strip()
            if not text:
                continue
            parts = [p.strip() for p in text.lstrip("#").split(",")]
            if parts and parts[-1] == "":
                parts = parts[:-1]
            if header is None and (text.startswith("#") or not _is_float(parts[0])):
                header = parts
                continue
            if text.startswith("#"):
                continue
            try:
                rows.append([float(p) for p in parts])
            except ValueError:
                raise EvalInputError(f"{path}:{lineno}: non-numeric value in timing row")
            lines.append(lineno)
    if not rows:
        raise EvalInputError(f"{path}: empty file (no timing rows)")
    if header is None:
        raise EvalInputError(f"{path}: missing header (timestamp,<component>,"
                             f"...,total)")
    if len(header) < 2:
        raise EvalInputError(f"{path}: header needs a timestamp and at least a total column")
    data = _to_array(path, rows, lines, len(header), "timing", exact_cols=len(header))
    return TimingData(header[1:], data[:, 0].copy(), data[:, 1:].copy(), str(path))


def _is_float(s):
    try:
        float(s)
        return True
    except ValueError:
        return False


def write_timing(path, names, timestamps, values) -> None:
    """Write a timing CSV in the format :func:`load_timing` reads."""
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(",".join(["timestamp"] + list(names)) + "\n")
        for t, row in zip(timestamps, values):
            fh.write(",".join([f"{t:.9f}"] + [f"{v:.9f}" for v in row]) + "\n")


@dataclass
class ResourceLog:
    """Resource samples: ``timestamps``, summed ``cpu_percent``, ``mem_percent``, ``threads``
    over the recorded processes."""
    timestamps: np.ndarray
    cpu_percent: np.ndarray
    mem_percent: np.ndarray
    threads: np.ndarray
    path: str = ""


def load_resources(path) -> ResourceLog:
    """Read a resource log (``timestamp summed_cpu% summed_mem% summed_threads [per-process
    triples]``), as written by ``record_resources`` and ov_eval's pid_ros.py."""
    path = _check_file(path)
    rows, lines, _ = _read_numeric_rows(path)
    d = _to_array(path, rows, lines, 4, "resource (timestamp cpu% mem% threads)")
    return ResourceLog(d[:, 0].copy(), d[:, 1].copy(), d[:, 2].copy(), d[:, 3].copy(),
                       str(path))


# --------------------------------------------------------------------------------------------
# Rotation helpers (vectorized)
# --------------------------------------------------------------------------------------------

def quats_to_rotations(q) -> np.ndarray:
    """(N,4) TUM/Hamilton ``[x y z w]`` of body-in-global -> (N,3,3) ``R_ItoG``.

    Same matrices as ``quat_2_rot(q_GtoI).T`` of ``openvins_py.utils.quat_ops``."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def rotations_to_quats(R) -> np.ndarray:
    """(N,3,3) ``R_ItoG`` -> (N,4) TUM ``[x y z w]`` with w >= 0."""
    from scipy.spatial.transform import Rotation
    q = Rotation.from_matrix(np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)).as_quat()
    return np.where(q[:, 3:4] < 0.0, -q, q)


def list_run_files(folder) -> list[Path]:
    """Trajectory files (``*.txt``, ``*.csv``) of a run folder, sorted by name."""
    folder = Path(folder)
    return sorted(p for p in folder.iterdir()
                  if p.is_file() and p.suffix.lower() in (".txt", ".csv"))


def list_subdirs(folder) -> list[Path]:
    folder = Path(folder)
    if not folder.exists():
        raise FileNotFoundError(f"{folder}: folder not found")
    if not folder.is_dir():
        raise EvalInputError(f"{folder}: not a folder")
    return sorted(p for p in folder.iterdir() if p.is_dir())
