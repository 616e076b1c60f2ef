"""Run the estimator on a EuRoC sequence (ASL folder): images -> tracker -> VioManager.

The loop reuses :func:`openvins_py.runs.run_loop.run_stream` (same outputs, same summary as the
simulation runs); this module only builds the measurement stream from the dataset (IMU readings
and front-end tracks, with the tracking time of every frame) and the ground truth.

Ground truth: EuRoC's ``state_groundtruth_estimate0`` is the state of its sensor frame S, given
relative to the body by its ``sensor.yaml`` ``T_BS`` (identity in EuRoC: S is the body, which is
the IMU, ``imu0/sensor.yaml`` ``T_BS`` being identity as well). Both transforms are applied, so
the ground truth is always the IMU pose the filter estimates.
"""
import logging
import time

import cv2
import numpy as np

from ..datasets.euroc import EurocDataset, EurocError, read_sensor_yaml
from ..track import make_tracker
from ..utils.quat_ops import quat_2_rot, rot_2_quat
from ..core.vio_manager import VioManager
from .run_loop import interpolated_truth, run_stream
from .streams import merge_stream

__all__ = ["EurocRunError", "INIT_MODES", "open_euroc", "euroc_truth", "euroc_frames",
           "euroc_stream", "prepare_options", "run_euroc", "auto_init_available"]

log = logging.getLogger("openvins_py")

INIT_MODES = ("groundtruth", "auto")
# IMU kept before the first and after the last image [s] (propagation brackets every image).
IMU_MARGIN_S = 0.1
# Ground truth is used this far [s] outside its first/last sample (clock rounding).
GT_TOLERANCE_S = 1e-3
# --start / --end tolerance [s].
TIME_TOLERANCE_S = 1e-4
# VioManager methods that mean "initializes itself from the measurements".
AUTO_INIT_METHODS = ("try_to_initialize",)


class EurocRunError(ValueError):
    """The run cannot start (dataset/config mismatch, no ground truth for ``groundtruth`` init,
    empty time range, ...); the message says what to change."""


def auto_init_available(vio_cls=VioManager):
    """True when VioManager can initialize itself from IMU and tracks (``--init auto``)."""
    return any(callable(getattr(vio_cls, name, None)) for name in AUTO_INIT_METHODS)


def num_used_cameras(opts):
    return max(1, min(int(opts.max_cameras), len(opts.cameras)))


def use_stereo(opts):
    return bool(opts.use_stereo) and num_used_cameras(opts) >= 2


def open_euroc(root, opts):
    """The :class:`EurocDataset` at ``root`` with the cameras ``opts`` uses, checked against
    the config (resolution). Raises :class:`EurocError` / :class:`EurocRunError`."""
    n = num_used_cameras(opts)
    ds = EurocDataset(root, cameras=list(range(n)))
    for c in range(n):
        have, want = tuple(ds.cameras[c].resolution), tuple(int(v) for v in opts.cameras[c].resolution)
        if have != want:
            raise EurocRunError(f"{ds.cameras[c].folder / 'sensor.yaml'}: resolution {have[0]}x{have[1]} "
                                f"but the config's cam{c} ({opts.config_path}) says {want[0]}x{want[1]}")
    return ds


def prepare_options(opts):
    """Options as the filter needs them for this run: cameras cut to ``max_cameras`` and, with
    ``downsample_cameras``, intrinsics and resolution halved (the images are ``cv2.pyrDown``-ed).
    Changes ``opts`` in place and returns it."""
    from ..core.options import sync_shared_options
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


def euroc_frames(ds, frames, tracker, num_cams, stereo, downsample=False, stats=None):
    """Generator of ``(t_cam, cam_ids, feats, {"tracking": s})`` for :func:`merge_stream`:
    every frame's images are read, tracked (stereo: cam0 + cam1 together, else each camera
    alone) and turned into ``(N, 3)`` ``[id, u, v]`` arrays per camera. ``stats`` (dict) gets
    the image-reading time and the frame count."""
    cam_ids = list(range(num_cams))
    stats = {} if stats is None else stats
    stats.setdefault("image_read_s", 0.0)
    stats.setdefault("frames_tracked", 0)
    for t_ns, entry in frames:
        t = t_ns * 1e-9
        r0 = time.perf_counter()
        imgs = {c: ds.load_image(c, i) for c, i in entry.items()}
        if downsample:
            imgs = {c: cv2.pyrDown(im) for c, im in imgs.items()}
        t0 = time.perf_counter()
        stats["image_read_s"] += t0 - r0
        if stereo:
            tracker.feed_stereo(t, imgs[0], imgs[1], 0, 1)
            obs = tracker.get_last_obs()
        else:
            obs = {}
            for c in sorted(imgs):
                tracker.feed_monocular(t, imgs[c], c)
                obs.update(tracker.get_last_obs())
        feats = []
        for c in cam_ids:
            ids, uv = obs.get(c, (np.zeros(0, np.int64), np.zeros((0, 2))))
            feats.append(np.column_stack([ids.astype(np.float64), uv]))
        dt_track = time.perf_counter() - t0
        stats["frames_tracked"] += 1
        yield t, cam_ids, feats, {"tracking": dt_track}


def euroc_stream(ds, opts, tracker, start=None, end=None, gt_span=None, stats=None):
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
    gen = euroc_frames(ds, frames, tracker, num_used_cameras(opts), use_stereo(opts),
                       opts.tracker.downsample_cameras, stats)
    # run_stream re-times the frames to the current time-offset estimate (frames_after_imu)
    return merge_stream(imu[:, 0], imu[:, 1:4], imu[:, 4:7], gen, dt), frames


def run_euroc(opts, ds, out_dir, start=None, end=None, init="groundtruth"):
    """Track the images of ``ds`` with the configured front-end, run the filter, write the
    outputs of :func:`run_stream` into ``out_dir`` and return its :class:`RunSummary`.

    ``opts`` must come from :func:`prepare_options`. ``init``: ``"groundtruth"`` starts from the
    true state (biases included) at the first processed image; ``"auto"`` lets VioManager
    initialize itself. ``start`` / ``end``: seconds after the first image.
    """
    if init not in INIT_MODES:
        raise EurocRunError(f"init must be one of {INIT_MODES}, got {init!r}")
    states = euroc_truth(ds)
    if init == "groundtruth" and states is None:
        raise EurocRunError(f"{ds.root}: --init groundtruth needs state_groundtruth_estimate0/; "
                            "this sequence has none (use --init auto)")
    if init == "auto" and not auto_init_available():
        raise EurocRunError("--init auto: this VioManager cannot initialize itself yet (no "
                            f"{' / '.join(AUTO_INIT_METHODS)}); use --init groundtruth")
    gt_fn = truth_function(states)
    gt_span = (states[0, 0], states[-1, 0]) if (states is not None and init == "groundtruth") else None
    vio = VioManager(opts)
    # The tracker shares the filter's camera models: online intrinsics reach it (as in OpenVINS).
    tracker = make_tracker(vio.state.cam_intrinsics_cameras, opts.tracker)
    stats = {}
    stream, frames = euroc_stream(ds, opts, tracker, start, end, gt_span, stats)
    init_state = None
    if init == "groundtruth":
        t_imu0 = frames[0][0] * 1e-9 + opts.calib_camimu_dt
        init_state = gt_fn(t_imu0)
    true_calib = (opts.calib_camimu_dt, [c.copy() for c in opts.cameras])
    summary = run_stream(opts, stream, gt_fn, true_calib, out_dir, init_state=init_state, vio=vio)
    summary.extra.update(
        tracker=type(tracker).__name__, stereo=use_stereo(opts), cameras=num_used_cameras(opts),
        frames_selected=len(frames), frames_tracked=stats.get("frames_tracked", 0),
        image_read_ms=1e3 * stats.get("image_read_s", 0.0) / max(1, stats.get("frames_tracked", 0)),
        has_groundtruth=states is not None, init=init)
    if not summary.error and summary.frames == 0:
        summary.error = (f"the filter never initialized over {len(frames)} frames"
                         + (" (a static start needs try_zupt or a jerk above init_imu_thresh)"
                            if init == "auto" else ""))
    return summary
