"""EuRoC MAV dataset reader (ASL folder layout).

Layout under ``root`` (the sequence folder holding ``mav0/``, or ``mav0/`` itself)::

    mav0/imu0/data.csv                      timestamp [ns], w_x, w_y, w_z [rad/s], a_x, a_y, a_z [m/s^2]
    mav0/imu0/sensor.yaml                   rate_hz, noise densities, T_BS
    mav0/camK/data.csv                      timestamp [ns], filename
    mav0/camK/data/<filename>               8-bit grayscale images
    mav0/camK/sensor.yaml                   T_BS, resolution, intrinsics, distortion
    mav0/state_groundtruth_estimate0/data.csv   (optional) timestamp [ns], p, q_wxyz, v, b_g, b_a

Everything is validated when the dataset is opened; problems raise :class:`EurocError` naming
the file (and line or key). Images are read only when asked for (``cv2.imread`` grayscale).
Times are float64 seconds (``ns * 1e-9``); the exact integer nanoseconds are kept as well.
"""
import math
from dataclasses import dataclass, field
from pathlib import Path
import warnings

import cv2
import numpy as np
import yaml

from ..utils.input_checks import (DEFAULT_MAX_ACCEL, DEFAULT_MAX_GYRO, MAX_EXTRINSIC_TRANSLATION,
                                  imu_reading_problem, intrinsics_problem)
from .imu_gaps import IMU_GAP_PERIODS, IMU_MAX_GAP, check_imu_gaps

__all__ = ["EurocDataset", "EurocError", "EurocCamera", "EurocGroundTruth", "read_sensor_yaml"]

GAP_FACTOR = 5.0   # an IMU gap larger than this many nominal periods is an error


class EurocError(ValueError):
    """A malformed EuRoC folder; the message names the file and, when known, the line/key."""


@dataclass
class EurocCamera:
    """One camera of the sequence: its image list and its ``sensor.yaml``."""
    cam_id: int
    folder: Path
    timestamps_ns: np.ndarray          # (N,) int64, strictly increasing
    filenames: list                    # N file names inside folder/data
    T_BS: np.ndarray                   # (4,4) sensor-to-body transform (Kalibr T_imu_cam when body = IMU)
    resolution: tuple                  # (width, height)
    intrinsics: np.ndarray             # [fu, fv, cu, cv]
    distortion_model: str              # "radial-tangential" or "equidistant"
    distortion: np.ndarray             # 4 coefficients
    rate_hz: float
    csv_lines: np.ndarray = field(repr=False, default=None)  # line number of each entry

    @property
    def times(self):
        """Image times [s] (float64)."""
        return self.timestamps_ns * 1e-9

    def image_path(self, index):
        return self.folder / "data" / self.filenames[index]

    @property
    def model(self):
        """Camera model name for :func:`openvins_py.cam.make_camera`."""
        return "equidistant" if self.distortion_model in ("equidistant", "fisheye") else "radtan"


@dataclass
class EurocGroundTruth:
    """Ground-truth states (EuRoC column order). ``q_wxyz`` is the Hamilton quaternion of the
    body in the world; its ``x, y, z, w`` are the components of the JPL ``q_GtoI``."""
    timestamps_ns: np.ndarray   # (N,) int64
    p: np.ndarray               # (N,3) position of the body in the world [m]
    q_wxyz: np.ndarray          # (N,4)
    v: np.ndarray               # (N,3) velocity [m/s]
    bg: np.ndarray              # (N,3) gyroscope bias [rad/s]
    ba: np.ndarray              # (N,3) accelerometer bias [m/s^2]

    @property
    def t(self):
        return self.timestamps_ns * 1e-9

    @property
    def q_xyzw(self):
        """``[qx, qy, qz, qw]``: JPL ``q_GtoI`` (same components as the Hamilton body pose)."""
        return self.q_wxyz[:, [1, 2, 3, 0]]

    def as_tum(self):
        """(N,8) ``t tx ty tz qx qy qz qw`` rows (TUM trajectory layout)."""
        return np.column_stack([self.t, self.p, self.q_xyzw])

    def __len__(self):
        return self.timestamps_ns.shape[0]


# ------------------------------------------------------------------------------ file helpers
def _require_file(path, what):
    if not path.is_file():
        raise EurocError(f"missing {what}: {path}")
    return path


def read_sensor_yaml(path):
    """Parse an ASL ``sensor.yaml`` (the ``%YAML:1.0`` line is accepted) into a dict."""
    path = Path(path)
    _require_file(path, "sensor file")
    text = path.read_text()
    lines = [ln for ln in text.splitlines() if not ln.lstrip().startswith("%YAML")]
    try:
        data = yaml.safe_load("\n".join(lines))
    except yaml.YAMLError as exc:
        raise EurocError(f"{path}: invalid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise EurocError(f"{path}: expected a mapping at the top level")
    return data


def _yaml_numbers(data, key, size, path):
    if key not in data:
        raise EurocError(f"{path}: missing key '{key}'")
    value = data[key]
    if isinstance(value, dict):     # OpenCV-style matrix {rows, cols, data}
        if "data" not in value:
            raise EurocError(f"{path}: key '{key}' has no 'data' entry")
        value = value["data"]
    try:
        arr = np.array(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise EurocError(f"{path}: key '{key}' must hold {size} numbers, got {value!r}") from exc
    if arr.size != size:
        raise EurocError(f"{path}: key '{key}' must hold {size} numbers, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise EurocError(f"{path}: key '{key}' has non-finite values: {value!r}")
    return arr


def _read_csv(path, n_cols, numeric_from=1):
    """Read an ASL csv: ``#`` / blank lines skipped. Returns ``(timestamps_ns int64,
    values float64 (N, n_cols - 1) or list of str rows, line numbers)``; every problem names
    the file and line."""
    _require_file(path, "data file")
    stamps, values, line_nos = [], [], []
    with open(path, "r") as fh:
        for line_no, line in enumerate(fh, start=1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            parts = [p.strip() for p in s.split(",")]
            if len(parts) != n_cols:
                raise EurocError(f"{path}:{line_no}: expected {n_cols} comma-separated values, "
                                 f"got {len(parts)}: {s[:80]!r}")
            try:
                stamps.append(int(parts[0]))
            except ValueError:
                raise EurocError(f"{path}:{line_no}: timestamp {parts[0]!r} is not an integer "
                                 f"number of nanoseconds") from None
            if numeric_from is None:
                values.append(parts[1:])
            else:
                try:
                    row = [float(p) for p in parts[1:]]
                except ValueError:
                    raise EurocError(f"{path}:{line_no}: non-numeric value in {s[:80]!r}") from None
                if not all(math.isfinite(x) for x in row):
                    raise EurocError(f"{path}:{line_no}: NaN or infinite value in {s[:80]!r}")
                values.append(row)
            line_nos.append(line_no)
    if not stamps:
        raise EurocError(f"{path}: no data rows")
    t = np.array(stamps, dtype=np.int64)
    lines = np.array(line_nos, dtype=np.int64)
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        k = bad[0] + 1
        kind = "duplicated" if dt[bad[0]] == 0 else "decreasing"
        raise EurocError(f"{path}:{lines[k]}: {kind} timestamp {t[k]} (previous {t[k - 1]} at "
                         f"line {lines[k - 1]}); timestamps must strictly increase")
    if numeric_from is not None:
        values = np.array(values, dtype=np.float64).reshape(len(stamps), n_cols - 1)
    return t, values, lines


# ------------------------------------------------------------------------------ dataset
class EurocDataset:
    """A EuRoC sequence in ASL layout.

    Parameters
    ----------
    root : path to the sequence folder (containing ``mav0``) or to ``mav0``.
    cameras : camera ids to load (default: every ``mav0/camK`` folder).
    missing_images : what to do with images listed in ``data.csv`` but absent:
        ``"trailing"`` (default) drops them with a warning only when they form the tail of the
        list (a truncated copy, like the workspace snippet whose ``cam1/data.csv`` lists 4
        images past its end) and raises otherwise; ``"error"`` always raises; ``"drop"`` always
        drops with a warning. Messages name the csv line and the first missing path.
    gap_factor : IMU samples further apart than ``gap_factor`` nominal periods
        (``1 / rate_hz`` of ``imu0/sensor.yaml``) are a gap.
    imu_max_gap : gaps up to this many seconds are accepted with a WARNING (the propagator
        runs through them with inflated noise); longer ones are an error.
    imu_max_gyro, imu_max_accel : an IMU sample beyond these [rad/s], [m/s^2] on any axis is an
        error naming its csv line (the config keys of the same names).

    Attributes: ``imu`` (N,7) ``[t_s, wx, wy, wz, ax, ay, az]``, ``imu_timestamps_ns``,
    ``imu_sensor`` (the yaml dict), ``cameras`` ({cam_id: :class:`EurocCamera`}),
    ``groundtruth`` (:class:`EurocGroundTruth` or None when the folder is absent).
    """

    def __init__(self, root, cameras=None, missing_images="trailing", gap_factor=GAP_FACTOR,
                 imu_max_gyro=DEFAULT_MAX_GYRO, imu_max_accel=DEFAULT_MAX_ACCEL,
                 imu_max_gap=IMU_MAX_GAP):
        root = Path(root)
        mav0 = root if root.name == "mav0" else root / "mav0"
        if not mav0.is_dir():
            raise EurocError(f"missing folder: {mav0} (expected the ASL layout root/mav0/...)")
        if missing_images not in ("trailing", "error", "drop"):
            raise EurocError(f"missing_images must be 'trailing', 'error' or 'drop', got {missing_images!r}")
        self.root = mav0
        self._imu_limits = (float(imu_max_gyro), float(imu_max_accel))
        self._load_imu(mav0 / "imu0", float(gap_factor), float(imu_max_gap))
        if cameras is None:
            cameras = sorted(int(p.name[3:]) for p in mav0.glob("cam*")
                             if p.is_dir() and p.name[3:].isdigit())
            if not cameras:
                raise EurocError(f"missing camera folders: no {mav0}/camK directory")
        self.cameras = {int(c): self._load_camera(mav0 / f"cam{int(c)}", int(c), missing_images)
                        for c in cameras}
        self.groundtruth = self._load_groundtruth(mav0 / "state_groundtruth_estimate0")

    # ------------------------------------------------------------------ loading
    def _load_imu(self, folder, gap_factor, imu_max_gap=IMU_MAX_GAP):
        csv = folder / "data.csv"
        t_ns, vals, lines = _read_csv(csv, 7)
        self.imu_sensor = read_sensor_yaml(folder / "sensor.yaml")
        rate = self.imu_sensor.get("rate_hz")
        if not isinstance(rate, (int, float)) or not rate > 0:
            raise EurocError(f"{folder / 'sensor.yaml'}: key 'rate_hz' must be a positive number, got {rate!r}")
        self.imu_rate_hz = float(rate)
        if t_ns.size < 2:
            raise EurocError(f"{csv}: need at least two IMU samples, got {t_ns.size}")
        bad = imu_reading_problem(vals[:, 0:3], vals[:, 3:6], *self._imu_limits)
        if bad is not None:
            raise EurocError(f"{csv}:{lines[bad[0]]}: {bad[1]}")
        # steps over gap_factor periods are gaps: up to imu_max_gap s logged, longer refused
        self.imu_gaps = check_imu_gaps(csv, t_ns, lines, gap_factor / (IMU_GAP_PERIODS * self.imu_rate_hz),
                                       imu_max_gap, EurocError)
        self.imu_timestamps_ns = t_ns
        self.imu = np.column_stack([t_ns * 1e-9, vals])

    def _load_camera(self, folder, cam_id, missing_images):
        if not folder.is_dir():
            raise EurocError(f"missing camera folder: {folder}")
        csv = folder / "data.csv"
        t_ns, rows, lines = _read_csv(csv, 2, numeric_from=None)
        names = [r[0] for r in rows]
        data_dir = folder / "data"
        if not data_dir.is_dir():
            raise EurocError(f"missing image folder: {data_dir}")
        present = np.array([(data_dir / n).is_file() for n in names], dtype=bool)
        if not present.all():
            k = int(np.flatnonzero(~present)[0])
            msg = (f"{csv}:{lines[k]}: missing image {data_dir / names[k]} "
                   f"({int((~present).sum())} of {len(names)} listed images absent)")
            n_ok = int(np.flatnonzero(present)[-1]) + 1 if present.any() else 0
            tail_only = not (~present[:n_ok]).any()
            if missing_images == "error" or (missing_images == "trailing" and not tail_only):
                raise EurocError(msg)
            warnings.warn(msg + ": dropped", stacklevel=3)
            t_ns, lines = t_ns[present], lines[present]
            names = [n for n, ok in zip(names, present) if ok]
            if not names:
                raise EurocError(f"{csv}: no image of the list exists")
        ypath = folder / "sensor.yaml"
        y = read_sensor_yaml(ypath)
        T = _yaml_numbers(y, "T_BS", 16, ypath).reshape(4, 4)
        R = T[:3, :3]
        if (np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) <= 0
                or not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9)):
            raise EurocError(f"{ypath}: key 'T_BS' is not a rigid transform (orthonormal rotation, "
                             "last row [0, 0, 0, 1])")
        if np.linalg.norm(T[:3, 3]) > MAX_EXTRINSIC_TRANSLATION:
            raise EurocError(f"{ypath}: key 'T_BS': the camera is {np.linalg.norm(T[:3, 3]):.3g} m from the "
                             f"body frame (at most {MAX_EXTRINSIC_TRANSLATION:g} m)")
        res = _yaml_numbers(y, "resolution", 2, ypath)
        if np.any(res <= 0) or np.any(res != np.round(res)):
            raise EurocError(f"{ypath}: key 'resolution' must be two positive integers, got {res.tolist()}")
        intr = _yaml_numbers(y, "intrinsics", 4, ypath)
        problem = intrinsics_problem(intr, res)
        if problem:
            raise EurocError(f"{ypath}: key 'intrinsics': {problem}")
        dist = _yaml_numbers(y, "distortion_coefficients", 4, ypath)
        model = str(y.get("distortion_model", "")).strip().lower()
        if model not in ("radial-tangential", "radtan", "equidistant", "fisheye"):
            raise EurocError(f"{ypath}: key 'distortion_model' must be radial-tangential or "
                             f"equidistant, got {y.get('distortion_model')!r}")
        rate = y.get("rate_hz", 0.0)
        if not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate < 0:
            raise EurocError(f"{ypath}: key 'rate_hz' must be a non-negative number, got {rate!r}")
        return EurocCamera(cam_id, folder, t_ns, names, T, (int(res[0]), int(res[1])), intr,
                           model, dist, float(rate), lines)

    def _load_groundtruth(self, folder):
        csv = folder / "data.csv"
        if not folder.is_dir():
            return None
        t_ns, v, lines = _read_csv(csv, 17)
        qn = np.linalg.norm(v[:, 3:7], axis=1)
        bad = np.flatnonzero(np.abs(qn - 1.0) > 1e-2)
        if bad.size:
            raise EurocError(f"{csv}:{lines[bad[0]]}: quaternion norm {qn[bad[0]]:.4f} is not 1")
        q = v[:, 3:7] / qn[:, None]
        return EurocGroundTruth(t_ns, v[:, 0:3].copy(), q, v[:, 7:10].copy(), v[:, 10:13].copy(),
                                v[:, 13:16].copy())

    # ------------------------------------------------------------------ queries
    @property
    def cam_ids(self):
        return sorted(self.cameras)

    def _cam(self, cam_id):
        if int(cam_id) not in self.cameras:
            raise KeyError(f"EurocDataset: no camera {cam_id!r}; have {self.cam_ids}")
        return self.cameras[int(cam_id)]

    def image_times(self, cam_id):
        """Image times [s] of camera ``cam_id``."""
        return self._cam(cam_id).times

    def image_path(self, cam_id, index):
        return self._cam(cam_id).image_path(index)

    def load_image(self, cam_id, index):
        """Image ``index`` of camera ``cam_id`` as a (H,W) uint8 array (read now)."""
        cam = self._cam(cam_id)
        path = cam.image_path(index)
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise EurocError(f"cannot read image {path} (listed at {cam.folder / 'data.csv'}:{cam.csv_lines[index]})")
        if (img.shape[1], img.shape[0]) != tuple(cam.resolution):
            raise EurocError(f"image {path} is {img.shape[1]}x{img.shape[0]}, "
                             f"{cam.folder / 'sensor.yaml'} says {cam.resolution[0]}x{cam.resolution[1]}")
        return img

    def stereo_pairs(self, cam0=0, cam1=1):
        """Frames present in both cameras (equal timestamps): ``(t_ns, idx0, idx1)`` arrays."""
        a, b = self._cam(cam0), self._cam(cam1)
        t, i0, i1 = np.intersect1d(a.timestamps_ns, b.timestamps_ns, assume_unique=True,
                                   return_indices=True)
        return t, i0, i1

    def make_camera(self, cam_id):
        """The :mod:`openvins_py.cam` model of camera ``cam_id`` from its sensor.yaml."""
        from ..cam import make_camera
        cam = self._cam(cam_id)
        return make_camera(cam.model, cam.intrinsics, cam.distortion, cam.resolution)

    def imu_between(self, start=None, end=None):
        """IMU rows with ``start <= t <= end`` [s]."""
        t = self.imu[:, 0]
        lo = 0 if start is None else int(np.searchsorted(t, start, side="left"))
        hi = t.size if end is None else int(np.searchsorted(t, end, side="right"))
        return self.imu[lo:hi]

    def frames(self, cam_ids=None, require_all=False):
        """Camera frames in time order: list of ``(t_ns, {cam_id: image index})``; cameras are
        grouped by equal timestamps. ``require_all`` keeps only frames seen by every camera."""
        cam_ids = self.cam_ids if cam_ids is None else [int(c) for c in cam_ids]
        stamps = np.unique(np.concatenate([self._cam(c).timestamps_ns for c in cam_ids]))
        per_cam = {}
        for c in cam_ids:
            ts = self._cam(c).timestamps_ns
            pos = np.searchsorted(ts, stamps)
            hit = (pos < ts.size) & (ts[np.minimum(pos, ts.size - 1)] == stamps)
            per_cam[c] = np.where(hit, pos, -1)
        out = []
        for k, t in enumerate(stamps.tolist()):
            entry = {c: int(per_cam[c][k]) for c in cam_ids if per_cam[c][k] >= 0}
            if require_all and len(entry) != len(cam_ids):
                continue
            out.append((t, entry))
        return out

    def measurements(self, start=None, end=None, cam_ids=None, require_all=False,
                     load_images=True):
        """Yield measurements in time order within ``[start, end]`` (seconds, inclusive):
        ``('imu', t, w (3,), a (3,))`` and ``('cam', t, {cam_id: image})``. At equal times the
        IMU sample comes first. Images are read as they are yielded (paths with
        ``load_images=False``)."""
        imu = self.imu_between(start, end)
        frames = self.frames(cam_ids, require_all)
        f_t = np.array([f[0] for f in frames], dtype=np.int64) * 1e-9
        keep = np.ones(f_t.size, dtype=bool)
        if start is not None:
            keep &= f_t >= start
        if end is not None:
            keep &= f_t <= end
        frames = [f for f, k in zip(frames, keep) if k]
        f_t = f_t[keep]
        i = j = 0
        n_imu, n_cam = imu.shape[0], len(frames)
        while i < n_imu or j < n_cam:
            if j >= n_cam or (i < n_imu and imu[i, 0] <= f_t[j]):
                row = imu[i]
                yield ("imu", float(row[0]), row[1:4].copy(), row[4:7].copy())
                i += 1
            else:
                entry = frames[j][1]
                if load_images:
                    imgs = {c: self.load_image(c, idx) for c, idx in entry.items()}
                else:
                    imgs = {c: self.image_path(c, idx) for c, idx in entry.items()}
                yield ("cam", float(f_t[j]), imgs)
                j += 1

    def __repr__(self):
        cams = ", ".join(f"cam{c}: {len(v.filenames)} images" for c, v in self.cameras.items())
        gt = "none" if self.groundtruth is None else f"{len(self.groundtruth)} states"
        return (f"EurocDataset({self.root}, imu: {self.imu.shape[0]} samples at {self.imu_rate_hz:g} Hz, "
                f"{cams}, groundtruth: {gt})")
