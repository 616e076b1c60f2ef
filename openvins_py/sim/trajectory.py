"""Trajectory files in TUM layout: ``timestamp tx ty tz qx qy qz qw`` per line.

The quaternion is the Hamilton quaternion of the body (IMU) orientation in the global frame,
which has the same four components as the JPL ``q_GtoI`` used in this package. Lines starting
with ``#`` and blank lines are skipped; columns after the eighth are ignored (the OpenVINS
simulation trajectories carry six extra covariance columns).
"""
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..utils.quat_ops import quat_2_rot

__all__ = ["Trajectory", "TrajectoryError", "load_tum", "write_tum", "MIN_POSES"]

# A cubic B-spline segment needs four control poses.
MIN_POSES = 4
# Physical ranges of a trajectory: positions within 1000 km of the origin, quaternions of unit
# norm to 1 % (files store 6-12 digits; a norm off by more is a wrong column, not rounding),
# timestamps >= 0.
MAX_POSITION_M = 1e6
QUAT_NORM_TOL = 1e-2


class TrajectoryError(ValueError):
    """A malformed trajectory file; the message names the file and the line."""


@dataclass
class Trajectory:
    """Poses of a body in the global frame, timestamps strictly increasing (seconds)."""
    times: np.ndarray     # (N,)
    p_IinG: np.ndarray    # (N,3)
    q_GtoI: np.ndarray    # (N,4) JPL [qx, qy, qz, qw], unit norm
    path: str = ""

    def __len__(self):
        return int(self.times.shape[0])

    def rotations_ItoG(self):
        """``(N,3,3)`` rotation matrices ``R_ItoG`` (contiguous float64)."""
        out = np.empty((len(self), 3, 3))
        for k in range(len(self)):
            out[k] = quat_2_rot(self.q_GtoI[k]).T
        return out


def load_tum(path, min_poses=MIN_POSES):
    """Read and validate a TUM trajectory file.

    Raises :class:`TrajectoryError` naming the file and line for: fewer than 8 columns, a value
    that is not a number, NaN/inf, a zero or non-unit quaternion (norm off by more than
    ``QUAT_NORM_TOL``), a negative timestamp, a position beyond ``MAX_POSITION_M``, a timestamp
    not strictly greater than the previous one, or fewer than ``min_poses`` poses.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise TrajectoryError(f"{path}: cannot read trajectory file ({exc})") from exc
    rows = []
    line_numbers = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) < 8:
            raise TrajectoryError(
                f"{path}:{lineno}: expected at least 8 columns "
                f"'timestamp tx ty tz qx qy qz qw', got {len(parts)}: {line!r}")
        try:
            values = [float(x) for x in parts[:8]]
        except ValueError:
            raise TrajectoryError(f"{path}:{lineno}: non-numeric value in {line!r}") from None
        if not all(np.isfinite(values)):
            raise TrajectoryError(f"{path}:{lineno}: NaN or infinite value in {line!r}")
        qnorm = float(np.linalg.norm(values[4:8]))
        if qnorm < 1e-6:
            raise TrajectoryError(f"{path}:{lineno}: zero quaternion in {line!r}")
        if abs(qnorm - 1.0) > QUAT_NORM_TOL:
            raise TrajectoryError(f"{path}:{lineno}: quaternion norm {qnorm:.6g} is not 1 (tolerance "
                                  f"{QUAT_NORM_TOL:g}) in {line!r}")
        if values[0] < 0.0:
            raise TrajectoryError(f"{path}:{lineno}: negative timestamp {values[0]!r}")
        if max(abs(v) for v in values[1:4]) > MAX_POSITION_M:
            raise TrajectoryError(f"{path}:{lineno}: position {values[1:4]} is more than "
                                  f"{MAX_POSITION_M:g} m from the origin")
        if rows and values[0] <= rows[-1][0]:
            what = "duplicated" if values[0] == rows[-1][0] else "non-monotonic"
            raise TrajectoryError(
                f"{path}:{lineno}: {what} timestamp {values[0]!r} (previous pose at line "
                f"{line_numbers[-1]} has {rows[-1][0]!r}); timestamps must strictly increase")
        rows.append(values)
        line_numbers.append(lineno)
    if len(rows) < min_poses:
        last = f"line {line_numbers[-1]}" if line_numbers else "no data lines"
        raise TrajectoryError(
            f"{path}: only {len(rows)} pose(s) (last data at {last}); need at least {min_poses}")
    data = np.array(rows, dtype=np.float64)
    q = data[:, 4:8] / np.linalg.norm(data[:, 4:8], axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return Trajectory(np.ascontiguousarray(data[:, 0]), np.ascontiguousarray(data[:, 1:4]),
                      np.ascontiguousarray(q), str(path))


def write_tum(path, times, p_IinG, q_GtoI, header=()):
    """Write a TUM trajectory (``header`` lines are written as ``# ...`` comments first)."""
    times = np.asarray(times, dtype=np.float64)
    p = np.asarray(p_IinG, dtype=np.float64)
    q = np.asarray(q_GtoI, dtype=np.float64)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"# {h}" for h in header]
    lines.append("# timestamp tx ty tz qx qy qz qw")
    for k in range(times.shape[0]):
        lines.append(f"{times[k]:.6f} {p[k, 0]:.9f} {p[k, 1]:.9f} {p[k, 2]:.9f} "
                     f"{q[k, 0]:.12f} {q[k, 1]:.12f} {q[k, 2]:.12f} {q[k, 3]:.12f}")
    path.write_text("\n".join(lines) + "\n")
