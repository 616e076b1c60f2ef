"""IMU gaps in a loaded IMU stream (recordings, EuRoC, rosbags): one rule for every loader.

A step between two readings longer than ``IMU_GAP_PERIODS`` nominal periods is a *gap*. Gaps
up to ``imu_max_gap`` seconds (config key, default :data:`IMU_MAX_GAP`) are accepted with one
WARNING each (the propagator then runs through them with inflated noise,
``state/propagator.py``); a longer one is refused with its file, line and time. An IMU that
simply stops before the camera does is not a gap: its end is not checked here (the run
reports it as the IMU ending early).
"""
import logging

import numpy as np

log = logging.getLogger("openvins_py")

IMU_GAP_PERIODS = 5.0   # a step longer than this many nominal periods is a gap
IMU_MAX_GAP = 0.5       # default imu_max_gap [s]


def check_imu_gaps(path, ns, lines, nominal_period_s, max_gap_s=IMU_MAX_GAP, error=ValueError):
    """Classify the steps of ``ns`` (int nanoseconds, increasing; ``lines`` their file lines).

    Raises ``error`` naming ``path:line`` and the time for the first gap longer than
    ``max_gap_s``; logs a WARNING for each accepted gap; returns ``[(t_before, length)]`` of
    the accepted gaps [s]."""
    d = np.diff(np.asarray(ns, dtype=np.int64))
    if d.size == 0:
        return []
    limit = IMU_GAP_PERIODS * float(nominal_period_s)
    idx = np.flatnonzero(d * 1e-9 > limit)
    if idx.size == 0:
        return []
    length = d[idx] * 1e-9
    too_long = np.flatnonzero(length > float(max_gap_s))
    if too_long.size:
        k = int(idx[too_long[0]]) + 1
        raise error(f"{path}:{lines[k]}: IMU gap of {d[k - 1] * 1e-9:.4f} s before the reading at "
                    f"t={ns[k] * 1e-9:.6f} (longer than imu_max_gap {float(max_gap_s):g} s; "
                    f"{too_long.size} such gap(s))")
    out = []
    for k, T in zip(idx.tolist(), length.tolist()):
        log.warning("%s:%d: IMU gap of %.4f s before the reading at t=%.6f (more than %g "
                    "periods): propagated through with inflated noise (imu_max_gap %g s)",
                    path, int(lines[k + 1]), T, ns[k + 1] * 1e-9, IMU_GAP_PERIODS,
                    float(max_gap_s))
        out.append((ns[k] * 1e-9, T))
    return out
