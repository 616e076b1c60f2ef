"""Feature-track helpers on the database (as OpenVINS's ``FeatureHelper``): the one image
disparity function of the package, used by the zero-velocity detector and the initializer."""
import math

from . import store_kernels


def compute_disparity(featdb, newest_time, oldest_time=None):
    """Mean raw-pixel disparity of the feature tracks of ``featdb``: ``(mean, count)`` over
    all (feature, camera) tracks that count, ``(nan, 0)`` when none does.

    - ``oldest_time`` None (the zero-velocity test): tracks whose newest measurement is at
      exactly ``newest_time``; the distance from the measurement before it (the previous frame
      kept in the database) to that one.
    - ``oldest_time`` given (the initializer's window test): tracks with at least two
      measurements in ``[oldest_time, newest_time]``; the distance from the first to the last
      measurement in that interval.

    Times are camera-clock seconds; pixel distances are ``hypot(du, dv)``.
    """
    slots = featdb._live_slots()
    st = featdb._store
    newest_time = float(newest_time)
    last_two = oldest_time is None
    oldest_time = newest_time if last_two else float(oldest_time)
    du, dv = store_kernels.disparity_steps(st.T, st.UV, st.n, st.seq, slots, oldest_time,
                                           newest_time, last_two)
    total = 0.0
    for step in map(math.hypot, du.tolist(), dv.tolist()):  # sequential, as in OpenVINS
        total += step
    count = du.shape[0]
    return (total / count if count else float("nan")), count
