"""Run the estimator on a EuRoC sequence (ASL folder): images -> VioManager.feed_measurement_camera.

The loop reuses :func:`openvins_py.runs.run_loop.run_stream` (same outputs, same summary as the
simulation runs); this module only builds the measurement stream from the dataset (IMU readings
and the images of every frame; the manager's tracker tracks them) and the ground truth.

Ground truth: EuRoC's ``state_groundtruth_estimate0`` is the state of its sensor frame S, given
relative to the body by its ``sensor.yaml`` ``T_BS`` (identity in EuRoC: S is the body, which is
the IMU, ``imu0/sensor.yaml`` ``T_BS`` being identity as well). Both transforms are applied, so
the ground truth is always the IMU pose the filter estimates.
"""
import logging
import time
from pathlib import Path

import numpy as np

from ..datasets.euroc import EurocDataset, EurocError, read_sensor_yaml
from ..datasets.tumvi import TumViDataset, is_tumvi
from ..utils.quat_ops import quat_2_rot, rot_2_quat
from ..core.vio_manager import VioManager
from .progress import Progress
from .run_loop import init_status, interpolated_truth, run_stream
from .streams import merge_stream

__all__ = ["EurocRunError", "INIT_MODES", "open_euroc", "open_bag", "is_bag", "euroc_truth",
           "euroc_frames", "euroc_stream", "prepare_options", "run_euroc"]

log = logging.getLogger("openvins_py")

INIT_MODES = ("groundtruth", "auto")
# IMU kept before the first and after the last image [s] (propagation brackets every image).
IMU_MARGIN_S = 0.1
# Ground truth is used this far [s] outside its first/last sample (clock rounding).
GT_TOLERANCE_S = 1e-3
# --start / --end tolerance [s].
TIME_TOLERANCE_S = 1e-4
# VioManager methods that mean "initializes itself from the measurements".
class EurocRunError(ValueError):
    """The run cannot start (dataset/config mismatch, no ground truth for ``groundtruth`` init,
    empty time range, ...); the message says what to change."""


def num_used_cameras(opts):
    return max(1, min(int(opts.max_cameras), len(opts.cameras)))


def use_stereo(opts):
    return bool(opts.use_stereo) and num_used_cameras(opts) >= 2


def open_euroc(root, opts):
    """The :class:`EurocDataset` (a :class:`TumViDataset` for a TUM-VI folder: ``mocap0/``
    and no ``state_groundtruth_estimate0/``) at ``root`` with the cameras ``opts`` uses, checked against
    the config (resolution). Raises :class:`EurocError` / :class:`EurocRunError`."""
    n = num_used_cameras(opts)
    cls = TumViDataset if is_tumvi(root) else EurocDataset
    ds = cls(root, cameras=list(range(n)), imu_max_gyro=opts.imu_max_gyro,
             imu_max_accel=opts.imu_max_accel, imu_max_gap=opts.state.imu_max_gap)
    for c in range(n):
        have, want = tuple(ds.cameras[c].resolution), tuple(int(v) for v in opts.cameras[c].resolution)
        if have != want:
            raise EurocRunError(f"{ds.cameras[c].folder / 'sensor.yaml'}: resolution {have[0]}x{have[1]} "
                                f"but the config's cam{c} ({opts.config_path}) says {want[0]}x{want[1]}")
    return ds


def is_bag(path):
    """A ROS1 ``.bag`` file or a ROS2 bag folder (``metadata.yaml`` inside)."""
    path = Path(str(path))
    return (path.is_file() and path.suffix == ".bag") or (path.is_dir() and (path / "metadata.yaml").is_file())


def open_bag(path, opts, groundtruth=None, imu_topic=None, cam_topics=None):
    """The :class:`~openvins_py.datasets.rosbag.RosbagDataset` of ``path`` with the cameras
    ``opts`` uses (topics from the config's Kalibr ``rostopic`` unless ``cam_topics``; sizes
    checked against it) and the EuRoC-csv ``groundtruth`` (file or folder; None: none)."""
    from ..datasets.rosbag import DEFAULT_IMU_TOPIC, RosbagDataset
    cams = opts.cameras[:num_used_cameras(opts)]
    return RosbagDataset(path, imu_topic or DEFAULT_IMU_TOPIC, cam_topics, cameras=cams,
                         groundtruth=groundtruth, imu_max_gyro=opts.imu_max_gyro,
                         imu_max_accel=opts.imu_max_accel, imu_max_gap=opts.state.imu_max_gap)


def prepare_options(opts):
    """Options as the filter needs them for this run: cameras cut to ``max_cameras`` and, with
    ``downsample_cameras``, intrinsics and resolution halved (the images are ``cv2.pyrDown``-ed).
    Changes ``opts`` in place and returns it."""
    from ..core.config import sync_shared_options
    n = num_used_cameras(opts)
    opts.cameras = [c.copy() for c in opts.cameras[:n]]
    opts.max_cameras = n
    if opts.tracker.downsample_cameras:
        for c in opts.cameras:
            c.intrinsics = np.asarray(c.intrinsics, dtype=np.float64) * 0.5
            c.resolution = ((int(c.resolution[0]) + 1) // 2, (int(c.resolution[1]) + 1) // 2)
    return sync_shared_options(opts)


def _transform(data, key, path):
    if key not in data:
        return np.eye(4)
    value = data[key]
    value = value.get("data") if isinstance(value, dict) else value
    try:
        T = np.array(value, dtype=np.float64).reshape(4, 4)
    except (TypeError, ValueError) as exc:
        raise EurocError(f"{path}: key '{key}' must hold 16 numbers, got {value!r}") from exc
    return T


def euroc_truth(ds):
    """``(G, 17)`` true IMU states ``[t, q_GtoI (JPL), p_IinG, v_IinG, bg, ba]`` from the
    dataset's ground truth (None without one), converted from the ground-truth sensor frame to
    the IMU frame when their ``T_BS`` differ."""
    gt = ds.groundtruth
    if gt is None:
        return None
    states = np.column_stack([gt.t, gt.q_xyzw, gt.p, gt.v, gt.bg, gt.ba]).astype(np.float64)
    if getattr(ds, "groundtruth_in_imu_frame", False):   # TUM-VI: converted by its reader
        return states
    gt_yaml = ds.root / "state_groundtruth_estimate0" / "sensor.yaml"
    T_B_S = _transform(read_sensor_yaml(gt_yaml), "T_BS", gt_yaml) if gt_yaml.is_file() else np.eye(4)
    T_B_I = _transform(ds.imu_sensor, "T_BS", ds.root / "imu0" / "sensor.yaml")
    T_S_I = np.linalg.solve(T_B_S, T_B_I)
    if np.allclose(T_S_I, np.eye(4), atol=1e-9):
        return states
    R_SI, p_IinS = T_S_I[:3, :3], T_S_I[:3, 3]
    imu_t, imu_w = ds.imu[:, 0], ds.imu[:, 1:4]
    out = states.copy()
    for k in range(states.shape[0]):
        R_GtoS = quat_2_rot(np.ascontiguousarray(states[k, 1:5]))
        R_GtoI = R_SI.T @ R_GtoS
        out[k, 1:5] = rot_2_quat(np.ascontiguousarray(R_GtoI))
        out[k, 5:8] = states[k, 5:8] + R_GtoS.T @ p_IinS
        j = int(np.clip(np.searchsorted(imu_t, states[k, 0]), 0, imu_t.size - 1))
        w_S = R_SI @ (imu_w[j] - R_SI.T @ states[k, 11:14])
        out[k, 8:11] = states[k, 8:11] + R_GtoS.T @ np.cross(w_S, p_IinS)
        out[k, 11:14] = R_SI.T @ states[k, 11:14]
        out[k, 14:17] = R_SI.T @ states[k, 14:17]
    return out


def truth_function(states):
    """``gt_fn(t_imu)``: interpolated 17-vector, None outside the ground truth's time span."""
    if states is None:
        return None
    interp = interpolated_truth(states)
    t0, t1 = float(states[0, 0]) - GT_TOLERANCE_S, float(states[-1, 0]) + GT_TOLERANCE_S

    def gt_fn(t):
        return interp(t) if t0 <= t <= t1 else None
    return gt_fn


def _frame_list(ds, opts, start, end, gt_span):
    """Frames ``(t_ns, {cam: index})`` to process: within ``[start, end]`` seconds after the
    first image, (for a ground-truth start) inside the ground truth, at ``track_frequency``."""
    n = num_used_cameras(opts)
    stereo = use_stereo(opts)
    frames = ds.frames(list(range(n)), require_all=stereo)
    if not frames:
        raise EurocRunError(f"{ds.root}: no {'stereo ' if stereo else ''}image frames")
    t_all = np.array([f[0] for f in frames], dtype=np.int64) * 1e-9
    t_ref = t_all[0]
    lo = t_ref + (start or 0.0)
    hi = np.inf if end is None else t_ref + end
    dt = opts.calib_camimu_dt
    if gt_span is not None:
        lo_gt, hi_gt = gt_span[0] - dt, gt_span[1] - dt
        if lo < lo_gt - GT_TOLERANCE_S:
            log.info("ground truth starts %.2f s after the first selected image: starting there",
                     lo_gt - lo)
            lo = lo_gt - GT_TOLERANCE_S
        hi = min(hi, hi_gt + GT_TOLERANCE_S)
    # inclusive, with a tolerance for the jitter of the ns stamps (0.05 s may be 0.050000128)
    keep = (t_all >= lo - TIME_TOLERANCE_S) & (t_all <= hi + TIME_TOLERANCE_S)
    if not keep.any():
        span = f"[{lo - t_ref:.3f}, {hi - t_ref:.3f}] s after the first image"
        why = " (within the ground truth)" if gt_span is not None else ""
        raise EurocRunError(f"{ds.root}: no image in {span}{why}; the sequence has "
                            f"{t_all[-1] - t_ref:.3f} s of images")
    period = 1.0 / float(opts.tracker.track_frequency)
    out, last = [], -np.inf
    for f, t, k in zip(frames, t_all, keep):
        # OpenVINS rule: an image closer than 1/track_frequency to the last tracked one is skipped.
        if k and t - last >= period:
            out.append(f)
            last = t
    return out


def euroc_frames(ds, frames, num_cams, stats=None):
    """Generator of ``(t_cam, cam_ids, {cam: image})`` for :func:`merge_stream` (kind
    ``"image"``): every frame's images, read from the dataset; tracking happens in
    :meth:`VioManager.feed_measurement_camera`. ``stats`` (dict) gets the image-reading time
    and the frame count."""
    cam_ids = list(range(num_cams))
    stats = {} if stats is None else stats
    stats.setdefault("image_read_s", 0.0)
    stats.setdefault("frames_tracked", 0)
    for t_ns, entry in frames:
        r0 = time.perf_counter()
        imgs = {c: ds.load_image(c, i) for c, i in entry.items()}
        stats["image_read_s"] += time.perf_counter() - r0
        stats["frames_tracked"] += 1
        yield t_ns * 1e-9, cam_ids, imgs


def euroc_stream(ds, opts, start=None, end=None, gt_span=None, stats=None):
    """The run's measurement stream: IMU readings around the selected frames merged with the
    tracked frames (delivery rule of :func:`merge_stream`)."""
    frames = _frame_list(ds, opts, start, end, gt_span)
    dt = opts.calib_camimu_dt
    t_first, t_last = frames[0][0] * 1e-9 + dt, frames[-1][0] * 1e-9 + dt
    imu = ds.imu_between(t_first - IMU_MARGIN_S, t_last + IMU_MARGIN_S)
    if imu.shape[0] < 2 or imu[0, 0] > t_first or imu[-1, 0] < t_last:
        source = getattr(ds, "imu_source", ds.root / "imu0" / "data.csv")   # bags: their IMU topic
        raise EurocRunError(f"{source}: the IMU does not cover the images "
                            f"[{t_first:.3f}, {t_last:.3f}] s")
    gen = euroc_frames(ds, frames, num_used_cameras(opts), stats)
    # run_stream re-times the frames to the current time-offset estimate (frames_after_imu)
    return merge_stream(imu[:, 0], imu[:, 1:4], imu[:, 4:7], gen, dt, kind="image"), frames


def run_euroc(opts, ds, out_dir, start=None, end=None, init="groundtruth", quiet=True):
    """Track the images of ``ds`` with the configured front-end, run the filter, write the
    outputs of :func:`run_stream` into ``out_dir`` and return its :class:`RunSummary`.

    ``opts`` must come from :func:`prepare_options`. ``init``: ``"groundtruth"`` starts from the
    true state (biases included) at the first processed image; ``"auto"`` lets VioManager
    initialize itself. ``start`` / ``end``: seconds after the first image. ``quiet=False``:
    progress on stderr (frames, frames/s, ETA, initialization status).
    """
    if init not in INIT_MODES:
        raise EurocRunError(f"init must be one of {INIT_MODES}, got {init!r}")
    states = euroc_truth(ds)
    if init == "groundtruth" and states is None:
        raise EurocRunError(f"{ds.root}: --init groundtruth needs state_groundtruth_estimate0/; "
                            "this sequence has none (use --init auto)")
    gt_fn = truth_function(states)
    gt_span = (states[0, 0], states[-1, 0]) if (states is not None and init == "groundtruth") else None
    # The manager owns the tracker (built from opts.tracker on the filter's camera models, so
    # online intrinsics reach it, as in OpenVINS) and tracks in feed_measurement_camera.
    vio = VioManager(opts)
    stats = {}
    stream, frames = euroc_stream(ds, opts, start, end, gt_span, stats)
    init_state = None
    if init == "groundtruth":
        t_imu0 = frames[0][0] * 1e-9 + opts.calib_camimu_dt
        init_state = gt_fn(t_imu0)
    true_calib = (opts.calib_camimu_dt, [c.copy() for c in opts.cameras])
    name = Path(str(getattr(ds, "root", "euroc"))).name
    name = Path(str(getattr(ds, "root", "euroc"))).parent.name if name == "mav0" else name
    progress = Progress(len(frames), desc=name, quiet=quiet)
    summary = run_stream(opts, stream, gt_fn, true_calib, out_dir, init_state=init_state, vio=vio,
                         progress=progress)
    summary.extra.update(
        tracker=type(vio.tracker).__name__, stereo=use_stereo(opts), cameras=num_used_cameras(opts),
        frames_selected=len(frames), frames_tracked=stats.get("frames_tracked", 0),
        image_read_ms=1e3 * stats.get("image_read_s", 0.0) / max(1, stats.get("frames_tracked", 0)),
        has_groundtruth=states is not None, init=init)
    if not summary.error and summary.frames == 0:
        summary.error = (f"the filter never initialized over {len(frames)} frames"
                         + (f"; it was still {init_status(vio)} (a static start waits for the "
                            "take-off jerk above init_imu_thresh, or needs try_zupt at rest)"
                            if init == "auto" else ""))
    return summary
