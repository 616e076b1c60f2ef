"""Fault injection into a measurement recording (the fault matrix of ``benchmarks/faults.py``
and the fault tests).

Every function takes a :class:`~openvins_py.datasets.recording.Recording` and returns a new
one (the input is not modified); randomness comes from the given seed only. The fault time
``t_fault`` is in seconds of the IMU clock (the recording's track times are on the camera
clock, ``t_cam = t_imu - timeshift``; a fault at ``t_fault`` starts at the first frame at or
after it).

- :func:`drop_frames`: a fraction of the camera frames removed (not the first ones).
- :func:`outlier_tracks`: a fraction of the feature tracks made outliers, in three kinds (a
  third each by default). ``jump``: the track switches to another point at a random frame (a
  constant pixel offset of 8-40 px from there on, as a KLT track jumping to a neighbouring
  corner). ``slide``: a random walk of 1.5 px per frame from its first frame (a track drifting
  along an edge). ``moving``: the track follows a point on a moving object (its map point moving
  at a constant 0.2-1.0 m/s in a random direction from its first observation, projected through
  the true pose and calibration with the measurement's own noise): geometrically consistent,
  small per-frame innovations, the hardest kind for a gate.
- :func:`imu_dropout`: the IMU readings of ``[t_fault, t_fault + length)`` removed.
- :func:`accel_bias_step` / :func:`gyro_bias_step`: a bias step of the given magnitude added to
  every reading from ``t_fault`` on (and to the ground-truth bias).
- :func:`camera_time_jitter`: Gaussian noise of the given std on every frame's timestamp.
- :func:`imu_spike`: one accelerometer component of one reading set to a huge value.
- :func:`frozen_camera`: for ``length`` seconds from ``t_fault`` every frame repeats the
  tracks of the frame at ``t_fault`` (a frozen driver re-sending one image).
"""
import dataclasses
import shutil
from pathlib import Path

import numpy as np

from ..cam.models import make_camera
from ..datasets.recording import GROUNDTRUTH_HEADER, IMU_HEADER, TRACKS_HEADER, CameraTracks
from ..utils.quat_ops import quat_2_rot

__all__ = ["drop_frames", "outlier_tracks", "imu_dropout", "accel_bias_step", "gyro_bias_step",
           "camera_time_jitter", "imu_spike", "frozen_camera", "write_faulty_recording",
           "default_fault_time"]

# Direction of the bias steps (IMU frame): not along an axis, so no single axis hides it.
STEP_DIRECTION = np.array([0.6, -0.48, 0.64])
# Frames at the start that are never dropped or frozen (the filter's first window).
KEEP_FIRST_FRAMES = 15


def default_fault_time(rec):
    """IMU time 40 % into the recording: after the NEES warm-up, with time left to recover."""
    t = rec.imu_t
    return float(t[0] + 0.4 * (t[-1] - t[0]))


def _frames(tr):
    return [tr.frame(k) for k in range(len(tr))]


def _tracks_from_frames(cam_id, frames):
    """``CameraTracks`` from ``[(t_ns, ids, uv)]`` (ids sorted per frame)."""
    ns = np.array([f[0] for f in frames], dtype=np.int64)
    counts = np.array([len(f[1]) for f in frames], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    ids = (np.concatenate([np.asarray(f[1], dtype=np.int64) for f in frames])
           if frames else np.zeros(0, np.int64))
    uv = (np.concatenate([np.asarray(f[2], dtype=np.float64).reshape(-1, 2) for f in frames])
          if frames else np.zeros((0, 2)))
    return CameraTracks(cam_id, ns, offsets, ids, np.ascontiguousarray(uv))


def _frames_ns(tr):
    out = []
    for k in range(len(tr)):
        a, b = int(tr.offsets[k]), int(tr.offsets[k + 1])
        out.append((int(tr.timestamps_ns[k]), tr.feature_ids[a:b].copy(), tr.uv[a:b].copy()))
    return out


def _replace(rec, **kw):
    return dataclasses.replace(rec, **kw)


def drop_frames(rec, fraction, seed=0):
    """Remove ``fraction`` of the frames (the same frame times in every camera)."""
    rng = np.random.default_rng(seed)
    all_ns = np.unique(np.concatenate([tr.timestamps_ns for tr in rec.tracks]))
    cand = all_ns[KEEP_FIRST_FRAMES:]
    drop = set(rng.choice(cand, size=int(round(fraction * cand.size)), replace=False).tolist())
    tracks = [_tracks_from_frames(tr.cam_id, [f for f in _frames_ns(tr) if f[0] not in drop])
              for tr in rec.tracks]
    return _replace(rec, tracks=tracks)


OUTLIER_KINDS = ("jump", "slide", "moving")


class _TrueCamera:
    """Projection of world points into one camera at an IMU time, through the recording's
    ground truth (poses interpolated linearly, quaternion renormalized: 400 Hz truth) and the
    true calibration."""

    def __init__(self, rec, calib):
        self.model = make_camera(calib.model, calib.intrinsics, calib.distortion, calib.resolution)
        self.R_ItoC = quat_2_rot(np.asarray(calib.q_ItoC, dtype=np.float64))
        self.p_IinC = np.asarray(calib.p_IinC, dtype=np.float64)
        self.t, self.q, self.p = rec.gt_t, rec.gt_q_GtoI, rec.gt_p

    def project(self, t_imu, p_G):
        """Raw pixel of ``p_G`` (3,) at ``t_imu``, or None behind the camera."""
        k = int(np.clip(np.searchsorted(self.t, t_imu), 1, len(self.t) - 1))
        a = float(np.clip((t_imu - self.t[k - 1]) / (self.t[k] - self.t[k - 1]), 0.0, 1.0))
        q0, q1 = self.q[k - 1], self.q[k]
        q = (1 - a) * q0 + a * (q1 if np.dot(q0, q1) >= 0 else -q1)
        R_GtoI = quat_2_rot(q / np.linalg.norm(q))
        p_IinG = (1 - a) * self.p[k - 1] + a * self.p[k]
        p_C = self.R_ItoC @ (R_GtoI @ (p_G - p_IinG)) + self.p_IinC
        if p_C[2] < 0.05:
            return None
        return self.model.distort(p_C[:2] / p_C[2])


def outlier_tracks(rec, fraction, seed=0, jump_px=(8.0, 40.0), slide_px=1.5,
                   speed_mps=(0.2, 1.0), kinds=OUTLIER_KINDS):
    """Make ``fraction`` of the feature ids outliers in every camera (see the module doc); the
    outliers are dealt to ``kinds`` in turn."""
    kinds = tuple(kinds)
    if not kinds or any(k not in OUTLIER_KINDS for k in kinds):
        raise ValueError(f"outlier_tracks: kinds must be among {OUTLIER_KINDS}, got {kinds!r}")
    rng = np.random.default_rng(seed)
    ids = np.unique(np.concatenate([tr.feature_ids for tr in rec.tracks]))
    bad = rng.choice(ids, size=int(round(fraction * ids.size)), replace=False)
    kind = {int(i): kinds[k % len(kinds)] for k, i in enumerate(np.sort(bad))}
    # per outlier: the jump offset and the frame index (in its own track) it jumps at
    jump = {i: rng.uniform(*jump_px) * np.array([np.cos(a), np.sin(a)])
            for i, a in zip(kind, rng.uniform(0, 2 * np.pi, len(kind)))}
    jump_at = {i: int(rng.integers(1, 8)) for i in kind}
    moving = [i for i in kind if kind[i] == "moving"]
    if moving:
        point_of = {int(i): p for i, p in zip(rec.map_ids, rec.map_points)}
        missing = [i for i in moving if i not in point_of]
        if missing:
            raise ValueError(f"outlier_tracks: feature {missing[0]} of the tracks is not in the "
                             f"recording's map (map.csv): a moving outlier needs its point")
        d = rng.normal(size=(len(moving), 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        velocity = {i: v for i, v in zip(moving, rng.uniform(*speed_mps, len(moving))[:, None] * d)}
        cameras = [_TrueCamera(rec, c) for c in rec.calib_true]
    start_t = {}   # first observation time (IMU clock) of each moving outlier, any camera
    tracks = []
    for tr in rec.tracks:
        uv = tr.uv.copy()
        seen = {}
        walk = {}
        w, h = rec.calib_true[tr.cam_id].resolution
        for k in range(len(tr)):
            a, b = int(tr.offsets[k]), int(tr.offsets[k + 1])
            t_imu = float(tr.timestamps_ns[k]) * 1e-9 + rec.calib_true_dt
            for r in range(a, b):
                i = int(tr.feature_ids[r])
                if i not in kind:
                    continue
                n = seen.get(i, 0)
                seen[i] = n + 1
                if kind[i] == "jump":
                    if n >= jump_at[i]:
                        uv[r] += jump[i]
                elif kind[i] == "slide":
                    walk[i] = walk.get(i, np.zeros(2)) + (rng.normal(0.0, slide_px, 2) if n else 0.0)
                    uv[r] += walk[i]
                else:
                    t0 = start_t.setdefault(i, t_imu)
                    cam = cameras[tr.cam_id]
                    still = cam.project(t_imu, point_of[i])
                    moved = cam.project(t_imu, point_of[i] + velocity[i] * (t_imu - t0))
                    if still is not None and moved is not None:
                        uv[r] += moved - still      # keeps the measurement's own noise
                uv[r, 0] = min(max(uv[r, 0], 0.0), w - 1.0)
                uv[r, 1] = min(max(uv[r, 1], 0.0), h - 1.0)
        tracks.append(dataclasses.replace(tr, uv=np.ascontiguousarray(uv)))
    return _replace(rec, tracks=tracks)


def imu_dropout(rec, t_fault, length):
    """Remove the IMU readings in ``[t_fault, t_fault + length)``."""
    t = rec.imu_t
    keep = ~((t >= t_fault) & (t < t_fault + length))
    return _replace(rec, imu_ns=rec.imu_ns[keep].copy(), imu_w=rec.imu_w[keep].copy(),
                    imu_a=rec.imu_a[keep].copy())


def _bias_step(rec, t_fault, magnitude, gyro):
    step = magnitude * STEP_DIRECTION / np.linalg.norm(STEP_DIRECTION)
    on = rec.imu_t >= t_fault
    gt_on = rec.gt_t >= t_fault
    if gyro:
        w = rec.imu_w.copy()
        w[on] += step
        bg = rec.gt_bg.copy()
        bg[gt_on] += step
        return _replace(rec, imu_w=w, gt_bg=bg)
    a = rec.imu_a.copy()
    a[on] += step
    ba = rec.gt_ba.copy()
    ba[gt_on] += step
    return _replace(rec, imu_a=a, gt_ba=ba)


def accel_bias_step(rec, t_fault, magnitude):
    """Accelerometer bias step of ``magnitude`` m/s^2 from ``t_fault`` on."""
    return _bias_step(rec, t_fault, magnitude, gyro=False)


def gyro_bias_step(rec, t_fault, magnitude):
    """Gyroscope bias step of ``magnitude`` rad/s from ``t_fault`` on."""
    return _bias_step(rec, t_fault, magnitude, gyro=True)


def camera_time_jitter(rec, std_s, seed=0):
    """Gaussian jitter of std ``std_s`` on every frame time (kept increasing; the same frame
    time in every camera)."""
    rng = np.random.default_rng(seed)
    all_ns = np.unique(np.concatenate([tr.timestamps_ns for tr in rec.tracks]))
    jit = np.round(rng.normal(0.0, std_s, all_ns.size) * 1e9).astype(np.int64)
    new = all_ns + jit
    if np.any(np.diff(new) <= 0):
        raise ValueError("camera_time_jitter: jitter reorders the frames; use a smaller std")
    lut = dict(zip(all_ns.tolist(), new.tolist()))
    tracks = [dataclasses.replace(tr, timestamps_ns=np.array([lut[int(x)] for x in tr.timestamps_ns],
                                                             dtype=np.int64))
              for tr in rec.tracks]
    return _replace(rec, tracks=tracks)


def imu_spike(rec, t_fault, value=1e30, axis=0):
    """Accelerometer component ``axis`` of the first reading at or after ``t_fault`` set to
    ``value``."""
    k = int(np.searchsorted(rec.imu_t, t_fault))
    a = rec.imu_a.copy()
    a[k, axis] = value
    return _replace(rec, imu_a=a)


def frozen_camera(rec, t_fault, length):
    """Frames in ``[t_fault, t_fault + length)`` (camera clock + true time shift) repeat the
    tracks of the first of them, at their own times."""
    tracks = []
    for tr in rec.tracks:
        frames = _frames_ns(tr)
        t_imu = tr.times + rec.calib_true_dt
        inside = np.nonzero((t_imu >= t_fault) & (t_imu < t_fault + length))[0]
        if inside.size:
            k0 = int(inside[0])
            for k in inside[1:]:
                frames[k] = (frames[k][0], frames[k0][1].copy(), frames[k0][2].copy())
        tracks.append(_tracks_from_frames(tr.cam_id, frames))
    return _replace(rec, tracks=tracks)


# ------------------------------------------------------------------------------ writing
def _fmt_rows(ns, values):
    return "\n".join(str(int(t)) + "," + ",".join("%.17g" % x for x in row)
                     for t, row in zip(ns.tolist(), np.asarray(values).tolist()))


def write_faulty_recording(rec, out_dir, source_dir=None):
    """Write ``rec``'s IMU and tracks into ``out_dir`` (the recording layout); the files a fault
    does not change (map, ground truth except the biases, calibrations, info, config/) are
    copied from ``source_dir`` (default ``rec.path``); ``groundtruth.csv`` is rewritten when its
    biases differ from the source's."""
    src = Path(source_dir or rec.path)
    out = Path(out_dir)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    for name in ("map.csv", "calibration_true.yaml", "calibration_perturbed.yaml", "info.yaml"):
        if (src / name).is_file():
            shutil.copy2(src / name, out / name)
    if (src / "config").is_dir():
        shutil.copytree(src / "config", out / "config")
    (out / "imu.csv").write_text(IMU_HEADER + "\n" +
                                 _fmt_rows(rec.imu_ns, np.column_stack([rec.imu_w, rec.imu_a])) + "\n")
    for tr in rec.tracks:
        rows = np.column_stack([tr.feature_ids.astype(np.float64), tr.uv])
        ns = np.repeat(tr.timestamps_ns, np.diff(tr.offsets))
        lines = [f"{int(t)},{int(r[0])},{r[1]:.17g},{r[2]:.17g}" for t, r in zip(ns, rows.tolist())]
        (out / f"tracks_cam{tr.cam_id}.csv").write_text(TRACKS_HEADER + "\n" + "\n".join(lines) + "\n")
    q = rec.gt_q_GtoI
    gt_cols = np.column_stack([rec.gt_p, q[:, 3], q[:, 0], q[:, 1], q[:, 2], rec.gt_v, rec.gt_bg,
                               rec.gt_ba])
    (out / "groundtruth.csv").write_text(GROUNDTRUTH_HEADER + "\n" + _fmt_rows(rec.gt_ns, gt_cols) + "\n")
    return out
