"""Semi-real recordings: the real IMU and ground truth of an ASL (EuRoC) folder, simulated tracks.

A semi-real recording keeps everything inertial real (the IMU readings, their noise, biases and
timing, and the ground truth they disagree with) and replaces the images by feature tracks of a
random point map seen from the ground-truth poses:

- Frames are at the ground-truth times from ``start`` seconds after the first ground-truth row,
  thinned to at most ``max_rate`` Hz (EuRoC's 200 Hz ground truth gives 20 Hz frames; the
  ``euroc_micro`` snippet already has 20 Hz ground truth). The camera pose of a frame is the
  ground-truth IMU pose composed with the camera extrinsics.
- The IMU rows are the real ones from the first frame time on; the filter is started from the
  ground truth at that time (``run_recording.py`` does this).
- Tracks and map (a tracker keeps ``tracks`` features, the simulator places the points): at every
  frame, when camera 0 sees fewer than ``tracks`` tracked points, it first starts tracks on map
  points back in its view (picked at random) and then makes new points at uniformly random
  pixels of camera 0, at a depth (camera ``z``) uniform in ``[min_depth, max_depth]``.
- A point is visible in a camera when it is in front (``z >= 0.1 m``), inside the field of view
  and its raw pixel is inside the image. A *track* is a run of consecutive frames in which the
  point is visible in at least one camera of the recording; the track id is shared by the
  cameras. When the point leaves every view the track ends; if it comes back it starts a new
  track with a new id when it is picked again (``map.csv`` holds the point under each of its
  ids), as a tracker would. Camera ``k > 0`` sees the tracked points in its view.
- Gaussian pixel noise ``sigma`` [px] on the raw (distorted) pixels.
- Randomness: ``numpy.random.SeedSequence(seed)`` child 0 draws the map, child ``1 + k`` the
  pixel noise of camera ``k``: a recording is a function of its arguments.

The recording's true and "perturbed" calibrations are both the given calibration (nothing is
perturbed: the camera model is the real one).
"""
import math
import warnings
from dataclasses import dataclass

import numpy as np

from ..cam.models import make_camera
from ..datasets.euroc import EurocDataset
from ..datasets.recording import write_recording
from ..utils.quat_ops import quat_2_rot, rot_2_quat
from ..utils.sensor_calib import CameraCalib
from . import kernels as _k
from .simulator import MIN_FEATURE_DEPTH, _MODEL_CODES, _fov_radius

__all__ = ["SemirealOptions", "SemirealError", "make_semireal", "euroc_calibration"]

_MAX_GEN_ROUNDS = 50


class SemirealError(ValueError):
    """Bad arguments or an unusable ASL folder for a semi-real recording."""


@dataclass
class SemirealOptions:
    cams: int = 1               # cameras in the recording (cam0 .. cam{cams-1})
    start: float = 6.0          # [s] after the first ground-truth row
    duration: float = math.inf  # [s] of the recording from its start
    seed: int = 1               # map and noise seed
    tracks: int = 150           # active tracks wanted in camera 0 per frame
    sigma: float = 1.0          # pixel noise [px]
    min_depth: float = 1.0      # [m] depth range of new points (camera z)
    max_depth: float = 6.0
    max_rate: float = 20.0      # [Hz] frame rate cap (ground-truth rows are thinned to it)

    def check(self):
        if not (isinstance(self.cams, (int, np.integer)) and self.cams >= 1):
            raise SemirealError(f"semireal: --cams must be a positive integer, got {self.cams!r}")
        if not (isinstance(self.tracks, (int, np.integer)) and self.tracks >= 1):
            raise SemirealError(f"semireal: --tracks must be a positive integer, got {self.tracks!r}")
        if not (isinstance(self.seed, (int, np.integer)) and self.seed >= 0):
            raise SemirealError(f"semireal: --seed must be a non-negative integer, got {self.seed!r}")
        for name in ("start", "sigma"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise SemirealError(f"semireal: --{name} must be a finite number >= 0, got {v!r}")
        if not (self.duration > 0):
            raise SemirealError(f"semireal: --duration must be positive, got {self.duration!r}")
        if not (math.isfinite(self.max_rate) and self.max_rate > 0):
            raise SemirealError(f"semireal: max_rate must be positive, got {self.max_rate!r}")
        if not (MIN_FEATURE_DEPTH <= self.min_depth < self.max_depth and math.isfinite(self.max_depth)):
            raise SemirealError(f"semireal: depth range must satisfy {MIN_FEATURE_DEPTH} <= "
                                f"min < max, got [{self.min_depth}, {self.max_depth}]")


def euroc_calibration(ds, cams):
    """``CameraCalib`` list of cameras ``0 .. cams-1`` from the ASL ``sensor.yaml`` files
    (``T_BS`` is Kalibr's ``T_imu_cam`` for EuRoC, whose body frame is the IMU)."""
    out = []
    for k in range(cams):
        if k not in ds.cameras:
            raise SemirealError(f"semireal: {ds.root}: no cam{k} folder (asked for {cams} cameras)")
        c = ds.cameras[k]
        R_CtoI, p_CinI = c.T_BS[0:3, 0:3], c.T_BS[0:3, 3]
        R_ItoC = np.ascontiguousarray(R_CtoI.T)
        out.append(CameraCalib(cam_id=k, model=c.model, intrinsics=np.array(c.intrinsics, float),
                               distortion=np.array(c.distortion, float),
                               resolution=tuple(c.resolution), q_ItoC=rot_2_quat(R_ItoC),
                               p_IinC=-R_ItoC @ p_CinI, timeshift_cam_imu=0.0,
                               rostopic=f"/cam{k}/image_raw"))
    return out


class _Cam:
    def __init__(self, calib):
        key = str(calib.model).strip().lower()
        if key not in _MODEL_CODES:
            raise SemirealError(f"semireal: camera {calib.cam_id} has unknown model {calib.model!r}")
        self.code = _MODEL_CODES[key]
        self.width, self.height = int(calib.resolution[0]), int(calib.resolution[1])
        self.model = make_camera(key, calib.intrinsics, calib.distortion, (self.width, self.height))
        self.calib8 = np.ascontiguousarray(calib.calib8, dtype=np.float64)
        self.R_ItoC = np.ascontiguousarray(quat_2_rot(np.ascontiguousarray(calib.q_ItoC, float)))
        self.p_IinC = np.ascontiguousarray(calib.p_IinC, dtype=np.float64)
        self.fov = _fov_radius(self.model, self.width, self.height, self.code)

    def project(self, R_GtoI, p_IinG, pts, uv_out):
        return _k.project_map(R_GtoI, p_IinG, self.R_ItoC, self.p_IinC, pts, self.code,
                              self.calib8, self.width, self.height, MIN_FEATURE_DEPTH, math.inf,
                              self.fov, uv_out)

    def new_points(self, rng, R_GtoI, p_IinG, n, dmin, dmax):
        u = rng.uniform(0.0, self.width, n)
        v = rng.uniform(0.0, self.height, n)
        depth = rng.uniform(dmin, dmax, n)
        uvn = self.model.undistort(np.ascontiguousarray(np.stack([u, v], axis=1)))
        ok = np.all(np.isfinite(uvn), axis=1)
        p_FinC = depth[ok, None] * np.column_stack([uvn[ok], np.ones(int(ok.sum()))])
        p_FinI = (p_FinC - self.p_IinC) @ self.R_ItoC      # R_ItoC^T (p_FinC - p_IinC)
        return p_FinI @ R_GtoI + p_IinG                    # R_ItoG p_FinI + p_IinG


def _frame_rows(gt_ns, start, duration, max_rate):
    """Indices of the ground-truth rows used as frames."""
    t = (gt_ns - gt_ns[0]) * 1e-9
    first = int(np.searchsorted(t, start - 1e-9))
    if first >= t.size:
        raise SemirealError(f"semireal: --start {start} s is past the ground truth "
                            f"({t[-1]:.2f} s long)")
    period = np.median(np.diff(t)) if t.size > 1 else 1.0
    step = max(1, int(round((1.0 / max_rate) / period)))
    rows = np.arange(first, t.size, step)
    if math.isfinite(duration):
        rows = rows[t[rows] <= t[first] + duration + 1e-9]
    if rows.size < 2:
        raise SemirealError("semireal: fewer than 2 frames in the chosen span")
    return rows


def make_semireal(euroc_dir, out_dir, options=None, calibration=None):
    """Write a semi-real recording of the ASL folder ``euroc_dir`` into ``out_dir``.

    ``calibration``: ``(list[CameraCalib], timeshift_cam_imu)`` to use instead of the folder's
    ``sensor.yaml`` files. Returns a dict of figures (frames, tracks, mean active tracks, ...)."""
    o = options or SemirealOptions()
    o.check()
    with warnings.catch_warnings():
        # Only the camera folders' sensor.yaml are used: missing images do not matter.
        warnings.simplefilter("ignore")
        ds = EurocDataset(euroc_dir, cameras=list(range(o.cams)), missing_images="drop")
    gt = ds.groundtruth
    if gt is None or len(gt.timestamps_ns) < 2:
        raise SemirealError(f"semireal: {ds.root}: no state_groundtruth_estimate0/data.csv")
    if calibration is None:
        cams, dt = euroc_calibration(ds, o.cams), 0.0
    else:
        cams, dt = calibration
        if len(cams) < o.cams:
            raise SemirealError(f"semireal: the calibration has {len(cams)} cameras, --cams {o.cams}")
        cams = [c.copy() for c in cams[:o.cams]]
    for c in cams:
        c.timeshift_cam_imu = float(dt)
    models = [_Cam(c) for c in cams]

    rows = _frame_rows(gt.timestamps_ns, o.start, o.duration, o.max_rate)
    t0_ns, t1_ns = int(gt.timestamps_ns[rows[0]]), int(gt.timestamps_ns[rows[-1]])
    imu_ns = ds.imu_timestamps_ns
    sel = (imu_ns >= t0_ns) & (imu_ns <= t1_ns)
    if int(sel.sum()) < 2:
        raise SemirealError("semireal: fewer than 2 IMU readings in the chosen span")
    imu = ds.imu[sel]
    # The filter starts from the truth at the first IMU reading: the first frame must not be
    # before it.
    rows = rows[gt.timestamps_ns[rows] >= imu_ns[sel][0]]
    q_GtoI = gt.q_xyzw   # JPL q_GtoI components
    R_GtoI_all = [np.ascontiguousarray(quat_2_rot(np.ascontiguousarray(q))) for q in q_GtoI[rows]]
    p_all = gt.p[rows]

    seeds = np.random.SeedSequence(int(o.seed)).spawn(1 + o.cams)
    rng_map = np.random.default_rng(seeds[0])
    rng_px = [np.random.default_rng(s) for s in seeds[1:]]

    cap = 4096
    pts = np.empty((cap, 3))
    n_pts = 0
    point_track = np.full(cap, -1, dtype=np.int64)   # active track id of each point (-1: none)
    track_point = []                                  # track id -> point index
    frames = [([], []) for _ in range(o.cams)]
    active_counts = []
    for k in range(rows.size):
        R_GtoI, p_IinG = R_GtoI_all[k], np.ascontiguousarray(p_all[k])
        uv_buf = [np.empty((n_pts, 2)) for _ in models]
        masks = [m.project(R_GtoI, p_IinG, pts[:n_pts], uv_buf[i]) for i, m in enumerate(models)]
        visible = np.zeros(n_pts, dtype=bool)
        for m in masks:
            visible |= m
        # Tracks end for points out of every view.
        point_track[:n_pts][~visible] = -1
        tracked = point_track[:n_pts] >= 0
        missing = o.tracks - int(np.count_nonzero(masks[0] & tracked))
        starting = []
        if missing > 0:
            # A tracker re-detects map points back in view (new track ids) ...
            back = np.nonzero(masks[0] & ~tracked)[0]
            if back.size:
                back = rng_map.permutation(back)[:missing]
                starting.extend(int(j) for j in back)
                missing -= back.size
        n_old = n_pts
        for _round in range(_MAX_GEN_ROUNDS):
            # ... and new points at random cam0 pixels for the rest.
            if missing <= 0:
                break
            new = models[0].new_points(rng_map, R_GtoI, p_IinG, missing, o.min_depth, o.max_depth)
            uv_new = np.empty((new.shape[0], 2))
            ok = models[0].project(R_GtoI, p_IinG, np.ascontiguousarray(new), uv_new)
            new = new[ok]
            if n_pts + new.shape[0] > cap:
                cap = max(2 * cap, n_pts + new.shape[0])
                grown = np.empty((cap, 3))
                grown[:n_pts] = pts[:n_pts]
                pts = grown
                point_track = np.concatenate([point_track,
                                              np.full(cap - point_track.size, -1, np.int64)])
            pts[n_pts:n_pts + new.shape[0]] = new
            starting.extend(range(n_pts, n_pts + new.shape[0]))
            n_pts += new.shape[0]
            missing -= new.shape[0]
        if n_pts != n_old:
            uv_buf = [np.empty((n_pts, 2)) for _ in models]
            masks = [m.project(R_GtoI, p_IinG, pts[:n_pts], uv_buf[i]) for i, m in enumerate(models)]
        for j in starting:
            point_track[j] = len(track_point)
            track_point.append(int(j))
        tracked = point_track[:n_pts] >= 0
        active_counts.append(int(np.count_nonzero(masks[0] & tracked)))
        for ci in range(o.cams):
            idx = np.nonzero(masks[ci] & tracked)[0]
            uv = uv_buf[ci][idx].copy()
            if o.sigma > 0:
                uv += o.sigma * rng_px[ci].standard_normal(uv.shape)
            frames[ci][0].append(point_track[idx].copy())
            frames[ci][1].append(uv)

    frame_t_imu = gt.timestamps_ns[rows] * 1e-9
    track_point = np.array(track_point, dtype=np.int64)
    map_ids = np.arange(track_point.size, dtype=np.int64)
    gt_rows = np.nonzero((gt.timestamps_ns >= t0_ns) & (gt.timestamps_ns <= t1_ns))[0]
    gt_states = np.column_stack([gt.timestamps_ns[gt_rows] * 1e-9, q_GtoI[gt_rows], gt.p[gt_rows],
                                 gt.v[gt_rows], gt.bg[gt_rows], gt.ba[gt_rows]])
    tracks = [(frame_t_imu - float(dt), frames[ci][0], frames[ci][1]) for ci in range(o.cams)]
    lengths = np.bincount(np.concatenate(frames[0][0]), minlength=track_point.size) \
        if track_point.size else np.zeros(0)
    info = {
        "kind": "semireal",
        "source": str(ds.root),
        "start": float(o.start),
        "start_time": float(frame_t_imu[0]),
        "end_time": float(frame_t_imu[-1]),
        "seed": int(o.seed),
        "tracks": int(o.tracks),
        "sigma_px": float(o.sigma),
        "depth_range": [float(o.min_depth), float(o.max_depth)],
        "num_cameras": int(o.cams),
        "num_frames": int(rows.size),
        "num_tracks": int(track_point.size),
        "num_points": int(n_pts),
        "mean_active_tracks_cam0": float(np.mean(active_counts)),
        "mean_track_length_cam0": float(np.mean(lengths[lengths > 0])) if np.any(lengths > 0) else 0.0,
    }
    write_recording(out_dir, imu[:, 0], imu[:, 1:4], imu[:, 4:7], tracks, map_ids,
                    pts[track_point] if track_point.size else np.zeros((0, 3)), gt_states,
                    (cams, float(dt)), (cams, float(dt)), info)
    return info
