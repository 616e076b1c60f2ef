"""Feature-track helpers on the database (as OpenVINS's ``FeatureHelper``): the one image
disparity function of the package, used by the zero-velocity detector and the initializer."""
import bisect
import math

from .feature import sync_edited_features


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
    feats = featdb.get_internal_data()
    sync_edited_features(feats)
    total = 0.0
    count = 0
    newest_time = float(newest_time)
    if oldest_time is None:
        for feat in feats.values():
            uvs = feat._uv
            for cam_id, lt in feat._t.items():
                n = len(lt)
                if n < 2 or lt[-1] != newest_time:
                    continue
                uv = uvs[cam_id]
                total += math.hypot(uv[2 * n - 2] - uv[2 * n - 4], uv[2 * n - 1] - uv[2 * n - 3])
                count += 1
    else:
        oldest_time = float(oldest_time)
        for feat in feats.values():
            if feat._newest < oldest_time or feat._oldest > newest_time:
                continue
            uvs = feat._uv
            for cam_id, lt in feat._t.items():
                if len(lt) < 2:
                    continue
                i0 = bisect.bisect_left(lt, oldest_time)
                i1 = bisect.bisect_right(lt, newest_time) - 1
                if i1 <= i0:
                    continue
                uv = uvs[cam_id]
                total += math.hypot(uv[2 * i1] - uv[2 * i0], uv[2 * i1 + 1] - uv[2 * i0 + 1])
                count += 1
    return (total / count if count else float("nan")), count
