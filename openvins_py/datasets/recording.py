"""Measurement recordings of the simulator (a folder of CSV and YAML files).

Layout (all timestamps are integer nanoseconds, rounded from float64 seconds):

- ``imu.csv``: ``timestamp [ns], w_x, w_y, w_z, a_x, a_y, a_z`` (EuRoC column order, IMU clock,
  rad/s and m/s^2, IMU frame).
- ``tracks_camK.csv`` (one per camera ``K``): ``timestamp [ns], feature_id, u, v`` in raw
  (distorted) pixels; the timestamp is in the **camera clock**
  ``t_cam = t_imu - timeshift_cam_imu`` (Kalibr: ``t_imu = t_cam + timeshift_cam_imu``), with
  the *true* time shift. Rows are sorted by timestamp, then feature id.
- ``map.csv``: ``feature_id, x, y, z``: map points in the global frame [m].
- ``groundtruth.csv``: ``timestamp [ns], p_x, p_y, p_z, q_w, q_x, q_y, q_z, v_x, v_y, v_z,
  bg_x, bg_y, bg_z, ba_x, ba_y, ba_z`` (EuRoC ground-truth layout, IMU clock); ``q`` is the
  Hamilton quaternion of the body in the global frame (its ``x, y, z, w`` are the components of
  the JPL ``q_GtoI``).
- ``calibration_true.yaml`` / ``calibration_perturbed.yaml``: Kalibr ``imucam`` chains (``camK``
  entries with ``T_imu_cam``, ``intrinsics``, ``distortion_model``, ``distortion_coeffs``,
  ``resolution``, ``timeshift_cam_imu``): the values used to make the measurements and the
  (perturbed) initial guess given to the estimator.
- ``info.yaml`` (optional): metadata (seeds, trajectory, rates, start time).

Every CSV file starts with one ``#`` header line. :func:`load_recording` validates everything
and raises :class:`RecordingError` naming the file and line.
"""
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from ..utils.input_checks import DEFAULT_MAX_ACCEL, DEFAULT_MAX_GYRO, camera_problem, imu_reading_problem
from ..utils.quat_ops import quat_2_rot, rot_2_quat
from ..utils.sensor_calib import CameraCalib
from .imu_gaps import IMU_GAP_PERIODS, IMU_MAX_GAP, check_imu_gaps

log = logging.getLogger("openvins_py")

__all__ = ["Recording", "CameraTracks", "RecordingError", "load_recording", "write_recording",
           "calibration_yaml_dict", "parse_calibration_yaml", "IMU_HEADER", "TRACKS_HEADER",
           "MAP_HEADER", "GROUNDTRUTH_HEADER"]

IMU_HEADER = ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
              "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]")
TRACKS_HEADER = "#timestamp [ns],feature_id,u [px],v [px]"
MAP_HEADER = "#feature_id,p_x [m],p_y [m],p_z [m]"
GROUNDTRUTH_HEADER = (
    "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],"
    "q_RS_z [],v_RS_R_x [m s^-1],v_RS_R_y [m s^-1],v_RS_R_z [m s^-1],b_w_RS_S_x [rad s^-1],"
    "b_w_RS_S_y [rad s^-1],b_w_RS_S_z [rad s^-1],b_a_RS_S_x [m s^-2],b_a_RS_S_y [m s^-2],"
    "b_a_RS_S_z [m s^-2]")

_FLOAT = "%.17g"  # exact float64 round trip


class RecordingError(ValueError):
    """A malformed recording; the message names the file and (when known) the line."""


# ------------------------------------------------------------------------------ data classes
@dataclass
class CameraTracks:
    """Feature measurements of one camera, grouped by frame (camera-clock timestamps)."""
    cam_id: int
    timestamps_ns: np.ndarray   # (F,) int64, strictly increasing
    offsets: np.ndarray         # (F+1,) rows of frame f are offsets[f]:offsets[f+1]
    feature_ids: np.ndarray     # (R,) int64
    uv: np.ndarray              # (R,2) raw pixels

    @property
    def times(self):
        """Frame timestamps in seconds (camera clock)."""
        return self.timestamps_ns.astype(np.float64) * 1e-9

    def __len__(self):
        return int(self.timestamps_ns.shape[0])

    def frame(self, index):
        """``(t_cam [s], feature_ids (n,), uv (n,2))`` of frame ``index``."""
        a, b = int(self.offsets[index]), int(self.offsets[index + 1])
        return float(self.timestamps_ns[index]) * 1e-9, self.feature_ids[a:b], self.uv[a:b]

    def __iter__(self):
        for f in range(len(self)):
            yield self.frame(f)


@dataclass
class Recording:
    """Everything in a recording folder (see the module docstring for the file layout)."""
    path: str
    imu_ns: np.ndarray          # (N,) int64
    imu_w: np.ndarray           # (N,3)
    imu_a: np.ndarray           # (N,3)
    tracks: list                # list[CameraTracks], index = camera id
    map_ids: np.ndarray         # (M,) int64
    map_points: np.ndarray      # (M,3) p_FinG
    gt_ns: np.ndarray           # (G,) int64
    gt_p: np.ndarray            # (G,3) p_IinG
    gt_q_GtoI: np.ndarray       # (G,4) JPL [x, y, z, w]
    gt_v: np.ndarray            # (G,3) v_IinG
    gt_bg: np.ndarray           # (G,3)
    gt_ba: np.ndarray           # (G,3)
    calib_true: list            # list[CameraCalib]
    calib_true_dt: float
    calib_perturbed: list       # list[CameraCalib]
    calib_perturbed_dt: float
    info: dict = field(default_factory=dict)

    @property
    def imu_t(self):
        return self.imu_ns.astype(np.float64) * 1e-9

    @property
    def gt_t(self):
        return self.gt_ns.astype(np.float64) * 1e-9

    @property
    def gt_states(self):
        """``(G,17)`` rows ``[t, q_GtoI (JPL), p, v, b_g, b_a]`` as the simulator's ``get_state``."""
        return np.column_stack([self.gt_t, self.gt_q_GtoI, self.gt_p, self.gt_v, self.gt_bg,
                                self.gt_ba])

    @property
    def feature_map(self):
        """Map as a dict ``feature_id -> p_FinG``."""
        return {int(i): self.map_points[k] for k, i in enumerate(self.map_ids)}

    @property
    def num_cameras(self):
        return len(self.tracks)


# ------------------------------------------------------------------------------ calibration
def calibration_yaml_dict(cameras, calib_dt):
    """Kalibr imucam-chain dict (``camK`` -> entry) for ``cameras`` with time shift ``calib_dt``."""
    out = {}
    for k, c in enumerate(cameras):
        R_ItoC = quat_2_rot(np.ascontiguousarray(c.q_ItoC, dtype=np.float64))
        R_CtoI = R_ItoC.T
        p_CinI = -R_CtoI @ np.asarray(c.p_IinC, dtype=np.float64)
        T = np.eye(4)
        T[0:3, 0:3] = R_CtoI
        T[0:3, 3] = p_CinI
        model = "equidistant" if str(c.model).lower() in ("equidistant", "fisheye") else "radtan"
        out[f"cam{k}"] = {
            "T_imu_cam": [[float(x) for x in row] for row in T],
            "camera_model": "pinhole",
            "distortion_model": model,
            "distortion_coeffs": [float(x) for x in np.asarray(c.distortion, float)],
            "intrinsics": [float(x) for x in np.asarray(c.intrinsics, float)],
            "resolution": [int(c.resolution[0]), int(c.resolution[1])],
            "timeshift_cam_imu": float(calib_dt),
            "rostopic": str(c.rostopic or f"/cam{k}/image_raw"),
        }
    return out


def _number_list(entry, key, size, where):
    if key not in entry:
        raise RecordingError(f"{where}: missing key '{key}'")
    try:
        arr = np.array(entry[key], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise RecordingError(f"{where}: key '{key}' must be numbers, got {entry[key]!r}") from None
    if arr.size != size or not np.all(np.isfinite(arr)):
        raise RecordingError(f"{where}: key '{key}' must be {size} finite numbers, got {entry[key]!r}")
    return arr


def parse_calibration_yaml(path):
    """Read a Kalibr imucam chain written by :func:`calibration_yaml_dict`:
    ``(list[CameraCalib], timeshift_cam_imu of cam0)``."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read ({exc})") from exc
    lines = text.splitlines()
    if lines and lines[0].startswith("%YAML"):
        text = "\n".join(lines[1:])
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise RecordingError(f"{path}: invalid YAML ({exc})") from exc
    if not isinstance(data, dict):
        raise RecordingError(f"{path}: expected a mapping of camK entries")
    cams = []
    k = 0
    while f"cam{k}" in data:
        e = data[f"cam{k}"]
        where = f"{path}: cam{k}"
        if not isinstance(e, dict):
            raise RecordingError(f"{where}: entry must be a mapping")
        if "T_imu_cam" in e:
            T = _number_list(e, "T_imu_cam", 16, where).reshape(4, 4)
        elif "T_cam_imu" in e:
            T = np.linalg.inv(_number_list(e, "T_cam_imu", 16, where).reshape(4, 4))
        else:
            raise RecordingError(f"{where}: missing key 'T_imu_cam' (or 'T_cam_imu')")
        R_CtoI = T[0:3, 0:3]
        if np.abs(R_CtoI @ R_CtoI.T - np.eye(3)).max() > 1e-6:
            raise RecordingError(f"{where}: 'T_imu_cam' rotation is not orthonormal")
        R_ItoC = np.ascontiguousarray(R_CtoI.T)
        model = str(e.get("distortion_model", "radtan")).lower()
        if model not in ("radtan", "equidistant", "fisheye"):
            raise RecordingError(f"{where}: unknown 'distortion_model' {model!r}")
        res = _number_list(e, "resolution", 2, where)
        try:
            dt = float(e.get("timeshift_cam_imu", 0.0))
        except (TypeError, ValueError):
            raise RecordingError(f"{where}: 'timeshift_cam_imu' must be a number") from None
        cam = CameraCalib(
            cam_id=k, model="equidistant" if model == "fisheye" else model,
            intrinsics=_number_list(e, "intrinsics", 4, where),
            distortion=_number_list(e, "distortion_coeffs", 4, where),
            resolution=(int(res[0]), int(res[1])), q_ItoC=rot_2_quat(R_ItoC),
            p_IinC=-R_ItoC @ T[0:3, 3], timeshift_cam_imu=dt, rostopic=str(e.get("rostopic", "")))
        if np.any(res < 1) or np.any(res != np.round(res)):
            raise RecordingError(f"{where}: key 'resolution' must be two positive integers, got {res.tolist()}")
        problem = camera_problem(cam)
        if problem:
            raise RecordingError(f"{where}: {problem}")
        cams.append(cam)
        k += 1
    if not cams:
        raise RecordingError(f"{path}: no 'cam0' entry")
    return cams, float(cams[0].timeshift_cam_imu)


# ------------------------------------------------------------------------------ writing
def _to_ns(t):
    return np.round(np.asarray(t, dtype=np.float64) * 1e9).astype(np.int64)


def _write_rows(path, header, ns, values):
    """``ns`` int column (or None) then float columns; deterministic text."""
    lines = [header]
    if ns is None:
        for row in values:
            lines.append(",".join(_FLOAT % x for x in row))
    else:
        for t, row in zip(ns, values):
            lines.append(str(int(t)) + "," + ",".join(_FLOAT % x for x in row))
    Path(path).write_text("\n".join(lines) + "\n")


RECORDING_FILES = ("imu.csv", "map.csv", "groundtruth.csv", "calibration_true.yaml",
                   "calibration_perturbed.yaml", "info.yaml")


def clear_recording(out_dir):
    """Remove the files a recording owns from ``out_dir`` (``tracks_cam*.csv`` included; other
    files stay), so that no file of an earlier export (e.g. a second camera's tracks) is left."""
    out = Path(out_dir)
    if not out.is_dir():
        return []
    paths = [out / n for n in RECORDING_FILES] + sorted(out.glob("tracks_cam*.csv"))
    removed = []
    for p in paths:
        if p.is_file() or p.is_symlink():
            p.unlink()
            removed.append(p)
    return removed


def write_recording(out_dir, imu_t, imu_w, imu_a, tracks, map_ids, map_points, gt_states,
                    calib_true, calib_perturbed, info=None):
    """Write a recording folder (the files of an earlier recording there are removed first).

    ``tracks``: per camera ``(frame_times_cam (F,), ids_per_frame [F arrays], uv_per_frame
    [F (n,2) arrays])``; ``gt_states``: ``(G,17)`` ``[t, q_GtoI, p, v, bg, ba]``;
    ``calib_true`` / ``calib_perturbed``: ``(list[CameraCalib], timeshift_cam_imu)``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    clear_recording(out)
    imu_ns = _to_ns(imu_t)
    _write_rows(out / "imu.csv", IMU_HEADER, imu_ns, np.column_stack([imu_w, imu_a]))
    for k, (frame_t, ids_list, uv_list) in enumerate(tracks):
        frame_ns = _to_ns(frame_t)
        lines = [TRACKS_HEADER]
        for t, ids, uv in zip(frame_ns, ids_list, uv_list):
            order = np.argsort(ids, kind="stable")
            ts = str(int(t))
            for i in order:
                lines.append(f"{ts},{int(ids[i])},{_FLOAT % uv[i, 0]},{_FLOAT % uv[i, 1]}")
        (out / f"tracks_cam{k}.csv").write_text("\n".join(lines) + "\n")
    lines = [MAP_HEADER]
    for i, p in zip(map_ids, map_points):
        lines.append(f"{int(i)}," + ",".join(_FLOAT % x for x in p))
    (out / "map.csv").write_text("\n".join(lines) + "\n")
    gt = np.asarray(gt_states, dtype=np.float64)
    q = gt[:, 1:5]
    gt_cols = np.column_stack([gt[:, 5:8], q[:, 3], q[:, 0], q[:, 1], q[:, 2], gt[:, 8:17]])
    _write_rows(out / "groundtruth.csv", GROUNDTRUTH_HEADER, _to_ns(gt[:, 0]), gt_cols)
    for name, (cams, dt) in (("calibration_true.yaml", calib_true),
                             ("calibration_perturbed.yaml", calib_perturbed)):
        body = yaml.safe_dump(calibration_yaml_dict(cams, dt), sort_keys=False,
                              default_flow_style=None)
        (out / name).write_text(f"# openvins_py simulator: {name[12:-5]} camera calibration "
                                "(Kalibr imucam chain)\n" + body)
    if info is not None:
        (out / "info.yaml").write_text(yaml.safe_dump(dict(info), sort_keys=True))


# ------------------------------------------------------------------------------ reading
def _read_table(path, ncols, int_cols=(0,)):
    """Parse a comma-separated file: returns ``(int columns (R, len(int_cols)), float columns
    (R, ncols - len(int_cols)), line numbers (R,))``."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: file missing")
    line_numbers = []
    rows = []
    with path.open() as fh:
        for lineno, raw in enumerate(fh, start=1):
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            parts = line.split(",")
            if len(parts) != ncols:
                raise RecordingError(f"{path}:{lineno}: expected {ncols} comma-separated values, "
                                     f"got {len(parts)}: {line!r}")
            rows.append(parts)
            line_numbers.append(lineno)
    lines = np.array(line_numbers, dtype=np.int64)
    float_cols = [c for c in range(ncols) if c not in int_cols]
    ints = np.empty((len(rows), len(int_cols)), dtype=np.int64)
    floats = np.empty((len(rows), len(float_cols)), dtype=np.float64)
    for r, parts in enumerate(rows):
        try:
            for j, c in enumerate(int_cols):
                ints[r, j] = int(parts[c])
        except ValueError:
            raise RecordingError(f"{path}:{line_numbers[r]}: column {c + 1} must be an integer, "
                                 f"got {parts[c].strip()!r}") from None
        try:
            for j, c in enumerate(float_cols):
                floats[r, j] = float(parts[c])
        except ValueError:
            raise RecordingError(f"{path}:{line_numbers[r]}: column {c + 1} must be a number, "
                                 f"got {parts[c].strip()!r}") from None
    bad = ~np.all(np.isfinite(floats), axis=1)
    if np.any(bad):
        r = int(np.argmax(bad))
        raise RecordingError(f"{path}:{line_numbers[r]}: NaN or infinite value")
    return ints, floats, lines


def _check_increasing(path, ns, lines, strict=True):
    d = np.diff(ns)
    bad = d <= 0 if strict else d < 0
    if np.any(bad):
        r = int(np.argmax(bad)) + 1
        what = "duplicated" if d[r - 1] == 0 else "non-monotonic"
        raise RecordingError(f"{path}:{lines[r]}: {what} timestamp {int(ns[r])} "
                             f"(previous {int(ns[r - 1])} at line {lines[r - 1]})")


IMU_GAP_FACTOR = IMU_GAP_PERIODS  # a step longer than this many median periods is a gap


def _check_imu_gaps(path, ns, lines, max_gap_s=IMU_MAX_GAP):
    """Gaps over ``max_gap_s`` are refused (file, line, time), shorter ones logged
    (:func:`~openvins_py.datasets.imu_gaps.check_imu_gaps`, the median period as nominal)."""
    d = np.diff(ns)
    if d.size == 0:
        return []
    return check_imu_gaps(path, ns, lines, float(np.median(d)) * 1e-9, max_gap_s, RecordingError)


# A tracked pixel lies inside its image. The margin (a fraction of the image size) allows the
# simulator's pixel noise on points at the border; a pixel further out is a corrupt row.
UV_MARGIN_REL = 0.1


def _load_tracks(path, cam_id, resolution=None):
    ints, floats, lines = _read_table(path, 4, int_cols=(0, 1))
    if ints.shape[0] == 0:
        raise RecordingError(f"{path}: no track rows (an empty or header-only file): camera {cam_id} "
                             "has no measurements")
    if resolution is not None:
        w, h = float(resolution[0]), float(resolution[1])
        m = UV_MARGIN_REL * max(w, h)
        out = ((floats[:, 0] < -m) | (floats[:, 0] > w + m) | (floats[:, 1] < -m) | (floats[:, 1] > h + m))
        if out.any():
            r = int(np.argmax(out))
            raise RecordingError(f"{path}:{lines[r]}: pixel ({floats[r, 0]:g}, {floats[r, 1]:g}) is outside "
                                 f"the {int(w)}x{int(h)} image of cam{cam_id} (calibration_true.yaml)")
    ns = ints[:, 0]
    ids = ints[:, 1]
    _check_increasing(path, ns, lines, strict=False)
    if np.any(ids < 0):
        r = int(np.argmax(ids < 0))
        raise RecordingError(f"{path}:{lines[r]}: negative feature id {int(ids[r])}")
    if ns.size:
        starts = np.concatenate([[0], np.nonzero(np.diff(ns))[0] + 1])
    else:
        starts = np.zeros(0, dtype=np.int64)
    offsets = np.concatenate([starts, [ns.size]]).astype(np.int64)
    # A feature id appears at most once per frame.
    key_order = np.lexsort((ids, ns))
    s_ns, s_ids = ns[key_order], ids[key_order]
    dup = (np.diff(s_ns) == 0) & (np.diff(s_ids) == 0)
    if np.any(dup):
        r = int(key_order[int(np.argmax(dup)) + 1])
        raise RecordingError(f"{path}:{lines[r]}: feature {int(ids[r])} appears twice in the "
                             f"frame at {int(ns[r])} ns")
    return CameraTracks(cam_id, ns[starts].copy() if ns.size else ns.copy(), offsets, ids.copy(),
                        np.ascontiguousarray(floats))


def _trim_tracks(tr, keep):
    """``tr`` with only the frames where ``keep (F,)`` is true."""
    rows = np.concatenate([np.arange(tr.offsets[f], tr.offsets[f + 1]) for f in np.flatnonzero(keep)]
                          or [np.zeros(0, np.int64)]).astype(np.int64)
    counts = np.diff(tr.offsets)[keep]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return CameraTracks(tr.cam_id, tr.timestamps_ns[keep].copy(), offsets, tr.feature_ids[rows].copy(),
                        np.ascontiguousarray(tr.uv[rows]))


def trim_to_imu(path, tracks, imu_ns, timeshift_cam_imu):
    """``tracks`` without the frames whose IMU time ``t_cam + timeshift_cam_imu`` lies outside the
    IMU readings ``[imu_ns[0], imu_ns[-1]]``: the estimator cannot place them. A WARNING says how
    many frames and how many seconds were dropped at each end; raises :class:`RecordingError`
    when no frame is left."""
    lo, hi = int(imu_ns[0]), int(imu_ns[-1])
    shift = int(round(float(timeshift_cam_imu) * 1e9))
    out = []
    for tr in tracks:
        t_imu = tr.timestamps_ns + shift
        keep = (t_imu >= lo) & (t_imu <= hi)
        name = f"{Path(path) / f'tracks_cam{tr.cam_id}.csv'}"
        if not keep.any():
            raise RecordingError(f"{name}: no frame lies within the IMU readings ({lo * 1e-9:.3f} .. "
                                 f"{hi * 1e-9:.3f} s, IMU clock); frames span {t_imu[0] * 1e-9:.3f} .. "
                                 f"{t_imu[-1] * 1e-9:.3f} s")
        before, after = t_imu < lo, t_imu > hi
        if before.any():
            log.warning("%s: %d frame(s) (%.3f s) before the first IMU reading at %.3f s dropped",
                        name, int(before.sum()), (lo - t_imu[0]) * 1e-9, lo * 1e-9)
        if after.any():
            log.warning("%s: %d frame(s) (%.3f s) after the last IMU reading at %.3f s dropped",
                        name, int(after.sum()), (t_imu[-1] - hi) * 1e-9, hi * 1e-9)
        out.append(tr if keep.all() else _trim_tracks(tr, keep))
    return out


def load_recording(directory, imu_max_gyro=DEFAULT_MAX_GYRO, imu_max_accel=DEFAULT_MAX_ACCEL,
                   imu_max_gap=IMU_MAX_GAP):
    """Read and validate a recording folder written by :func:`write_recording`.

    IMU readings beyond ``imu_max_gyro`` [rad/s] / ``imu_max_accel`` [m/s^2] on any axis are
    refused (file and line). IMU gaps up to ``imu_max_gap`` seconds are accepted with a
    WARNING, longer ones refused. Frames outside the IMU readings are dropped with a WARNING
    (:func:`trim_to_imu`)."""
    d = Path(directory)
    if not d.is_dir():
        raise RecordingError(f"{d}: recording folder not found")
    ints, imu, lines = _read_table(d / "imu.csv", 7)
    imu_ns = ints[:, 0]
    if imu_ns.size < 2:
        raise RecordingError(f"{d / 'imu.csv'}: needs at least 2 IMU readings, got {imu_ns.size}")
    bad = imu_reading_problem(imu[:, 0:3], imu[:, 3:6], imu_max_gyro, imu_max_accel)
    if bad is not None:
        raise RecordingError(f"{d / 'imu.csv'}:{lines[bad[0]]}: {bad[1]}")
    _check_increasing(d / "imu.csv", imu_ns, lines)
    _check_imu_gaps(d / "imu.csv", imu_ns, lines, imu_max_gap)

    track_files = sorted(d.glob("tracks_cam*.csv"), key=lambda p: p.name)
    cam_ids = []
    for p in track_files:
        suffix = p.stem[len("tracks_cam"):]
        if not suffix.isdigit():
            raise RecordingError(f"{p}: track files must be named tracks_camK.csv")
        cam_ids.append(int(suffix))
    cam_ids.sort()
    if cam_ids != list(range(len(cam_ids))) or not cam_ids:
        raise RecordingError(f"{d}: expected tracks_cam0.csv .. tracks_camK.csv, found "
                             f"{[p.name for p in track_files]}")
    calib_true, dt_true = parse_calibration_yaml(d / "calibration_true.yaml")
    calib_pert, dt_pert = parse_calibration_yaml(d / "calibration_perturbed.yaml")
    res = {c.cam_id: c.resolution for c in calib_true}
    tracks = [_load_tracks(d / f"tracks_cam{k}.csv", k, res.get(k)) for k in cam_ids]

    ints, pts, lines = _read_table(d / "map.csv", 4)
    map_ids = ints[:, 0]
    order = np.argsort(map_ids, kind="stable")
    dup = np.diff(map_ids[order]) == 0
    if np.any(dup):
        r = int(order[int(np.argmax(dup)) + 1])
        raise RecordingError(f"{d / 'map.csv'}:{lines[r]}: duplicated feature id {int(map_ids[r])}")
    for tr in tracks:
        missing = np.setdiff1d(np.unique(tr.feature_ids), map_ids)
        if missing.size:
            raise RecordingError(f"{d / f'tracks_cam{tr.cam_id}.csv'}: feature {int(missing[0])} "
                                 f"is not in map.csv")

    ints, gt, lines = _read_table(d / "groundtruth.csv", 17)
    gt_ns = ints[:, 0]
    if gt_ns.size < 2:
        raise RecordingError(f"{d / 'groundtruth.csv'}: needs at least 2 ground-truth states, got {gt_ns.size}")
    _check_increasing(d / "groundtruth.csv", gt_ns, lines)
    qn = np.linalg.norm(gt[:, 3:7], axis=1)
    if np.any(np.abs(qn - 1.0) > 1e-6):
        r = int(np.argmax(np.abs(qn - 1.0) > 1e-6))
        raise RecordingError(f"{d / 'groundtruth.csv'}:{lines[r]}: quaternion norm {qn[r]:.9g} != 1")
    q_GtoI = np.column_stack([gt[:, 4], gt[:, 5], gt[:, 6], gt[:, 3]])

    for name, cams in (("calibration_true.yaml", calib_true),
                       ("calibration_perturbed.yaml", calib_pert)):
        if len(cams) != len(tracks):
            raise RecordingError(f"{d / name}: {len(cams)} cameras but {len(tracks)} track files")
    tracks = trim_to_imu(d, tracks, imu_ns, dt_true)
    info = {}
    if (d / "info.yaml").is_file():
        try:
            info = yaml.safe_load((d / "info.yaml").read_text()) or {}
        except yaml.YAMLError as exc:
            raise RecordingError(f"{d / 'info.yaml'}: invalid YAML ({exc})") from exc
    return Recording(str(d), imu_ns, np.ascontiguousarray(imu[:, 0:3]),
                     np.ascontiguousarray(imu[:, 3:6]), tracks, map_ids,
                     np.ascontiguousarray(pts), gt_ns, np.ascontiguousarray(gt[:, 0:3]),
                     np.ascontiguousarray(q_GtoI), np.ascontiguousarray(gt[:, 7:10]),
                     np.ascontiguousarray(gt[:, 10:13]), np.ascontiguousarray(gt[:, 13:16]),
                     calib_true, dt_true, calib_pert, dt_pert, info)
