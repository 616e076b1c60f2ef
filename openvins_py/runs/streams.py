"""Measurement streams: IMU readings and camera frames merged in time order, from the
simulator or a recording (``run_loop.run_stream`` consumes them)."""
import numpy as np


def ns_time(t):
    """Seconds rounded to whole nanoseconds, as recordings store them (``ns * 1e-9``)."""
    return np.round(np.asarray(t, dtype=np.float64) * 1e9).astype(np.int64) * 1e-9


def merge_stream(imu_t, imu_w, imu_a, frames, t_offset_est, kind="cam"):
    """Time-ordered measurement stream from IMU arrays and camera frames.

    ``frames`` is a sequence of ``(t_cam, cam_ids, feats)`` (a 4th item, a dict of extra
    per-frame timings, is passed on as the message's 5th item); the messages are
    ``(kind, t_cam, cam_ids, feats[, extra])``: ``kind="cam"`` for tracks, ``"image"`` when
    ``feats`` is ``{cam_id: image}`` for :meth:`VioManager.feed_measurement_camera`. A frame is delivered right after
    the first IMU reading at or past its (estimated) IMU time ``t_cam + t_offset_est``, so the
    propagator never extrapolates; simulation and recordings use this same rule, which makes
    their estimates identical.
    """
    j, n = 0, len(imu_t)
    for frame in frames:
        t_cam, cam_ids, feats = frame[:3]
        t_need = t_cam + t_offset_est
        while j < n and (j == 0 or imu_t[j - 1] < t_need):
            yield "imu", float(imu_t[j]), imu_w[j], imu_a[j]
            j += 1
        yield (kind, float(t_cam), cam_ids, feats, *frame[3:4])
    while j < n:
        yield "imu", float(imu_t[j]), imu_w[j], imu_a[j]
        j += 1


def frames_after_imu(stream, offset_fn):
    """Re-time ``stream`` to the CURRENT time-offset estimate ``offset_fn()`` (as OpenVINS's
    ROS node): a frame is passed on only once an IMU reading at or past ``t_cam + offset_fn()``
    has been, else it waits. ``merge_stream`` orders with the initial offset; when online
    calibration moves the offset later, frames would otherwise need IMU readings not yet fed.
    With a fixed offset the order is that of ``merge_stream``. Waiting frames are flushed at
    the end of the stream."""
    waiting = []
    last_imu = -np.inf
    for msg in stream:
        if msg[0] == "imu":
            yield msg
            last_imu = msg[1]
            while waiting and last_imu >= waiting[0][1] + offset_fn():
                yield waiting.pop(0)
        elif not waiting and last_imu >= msg[1] + offset_fn():
            yield msg
        else:
            waiting.append(msg)
    yield from waiting


def simulation_stream(sim, t_offset_est):
    """The simulator's measurements (times rounded to ns, as in a recording)."""
    imu_t, imu_w, imu_a = sim.generate_imu()
    imu_t = ns_time(imu_t)
    cam_ids = list(range(sim.num_cameras))

    def frames():
        for k in range(sim.num_frames):
            t_cam, _, per_cam = sim.camera_frame(k)
            feats = [np.column_stack([ids.astype(np.float64), uv]) for ids, uv in per_cam]
            yield float(ns_time(t_cam)), cam_ids, feats
    return merge_stream(imu_t, imu_w, imu_a, frames(), t_offset_est)


def recording_stream(rec, t_offset_est):
    """A recording's measurements, in the same order as :func:`simulation_stream`."""
    cam_ids = list(range(rec.num_cameras))
    tracks = rec.tracks
    times = [tr.timestamps_ns for tr in tracks]
    all_ns = np.unique(np.concatenate(times)) if times else np.zeros(0, np.int64)

    def frames():
        cursors = [0] * len(tracks)
        for ns in all_ns:
            feats = []
            for c, tr in enumerate(tracks):
                k = cursors[c]
                if k < len(tr) and tr.timestamps_ns[k] == ns:
                    _, ids, uv = tr.frame(k)
                    cursors[c] += 1
                    feats.append(np.column_stack([ids.astype(np.float64), uv]))
                else:
                    feats.append(np.zeros((0, 3)))
            yield float(ns * 1e-9), cam_ids, feats
    return merge_stream(rec.imu_t, rec.imu_w, rec.imu_a, frames(), t_offset_est)
