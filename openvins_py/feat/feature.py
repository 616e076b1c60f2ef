"""A tracked feature: its measurements in every camera and its triangulated position."""
import numpy as np

# Growth of the per-camera measurement buffers.
_INITIAL_CAPACITY = 8


def _as_sorted_times(times):
    """Float64 sorted copy of a collection of timestamps (list, set, array)."""
    if isinstance(times, (set, frozenset)):
        times = list(times)
    arr = np.asarray(times, dtype=np.float64).ravel()
    return np.sort(arr)


def _member_mask(ts, sorted_times):
    """Exact membership of ``ts`` in ``sorted_times`` (same result as ``np.isin``)."""
    if sorted_times.shape[0] == 0:
        return np.zeros(ts.shape[0], dtype=bool)
    idx = np.searchsorted(sorted_times, ts)
    np.minimum(idx, sorted_times.shape[0] - 1, out=idx)
    return sorted_times[idx] == ts


class Feature:
    """Measurements of one feature track and its 3D estimate.

    Per camera ``cam_id`` (keys exist only while the camera has measurements):

    - ``timestamps[cam_id]``: (n,) float64 seconds, increasing (measurements come in time
      order; the queries and :meth:`clean_older_measurements` rely on it);
    - ``uvs[cam_id]``: (n,2) raw pixels; ``uvs_norm[cam_id]``: (n,2) undistorted normalized.

    The three dicts hold NumPy arrays; appending goes through :meth:`add_measurement`, which
    writes into an over-allocated buffer and exposes exact-length views (so appends are O(1)).
    Assigning new arrays to the dicts directly is allowed (assign all three for a camera).

    After triangulation: ``anchor_cam_id``, ``anchor_clone_timestamp`` (the anchor frame ``{A}``
    is that camera at that clone time), ``p_FinA`` (3,) and ``p_FinG`` (3,).
    """

    __slots__ = ("featid", "to_delete", "uvs", "uvs_norm", "timestamps", "anchor_cam_id",
                 "anchor_clone_timestamp", "p_FinA", "p_FinG", "_buf")

    def __init__(self, featid=-1):
        self.featid = int(featid)
        self.to_delete = False
        self.uvs = {}
        self.uvs_norm = {}
        self.timestamps = {}
        self.anchor_cam_id = None
        self.anchor_clone_timestamp = None
        self.p_FinA = None
        self.p_FinG = None
        # cam_id -> [n, t_buf, uv_buf, uvn_buf, t_view, uv_view, uvn_view]
        self._buf = {}

    def __repr__(self):
        return (f"Feature(featid={self.featid}, meas={self.num_measurements()}, "
                f"cams={sorted(self.timestamps)}, to_delete={self.to_delete})")

    # ----------------------------------------------------------------------------------------
    def _live_buffer(self, cam_id):
        """The buffer of ``cam_id`` if the public arrays are still its views, else None."""
        buf = self._buf.get(cam_id)
        if (buf is None or self.timestamps.get(cam_id) is not buf[5]
                or self.uvs.get(cam_id) is not buf[6] or self.uvs_norm.get(cam_id) is not buf[7]):
            return None
        return buf

    def _adopt(self, cam_id, extra):
        """(Re)builds the buffer of ``cam_id`` from the public arrays, room for ``extra`` more."""
        ts = self.timestamps.get(cam_id)
        if ts is None:
            n = 0
            ts = np.empty(0)
            uv = np.empty((0, 2))
            uvn = np.empty((0, 2))
        else:
            ts = np.asarray(ts, dtype=np.float64).reshape(-1)
            uv = np.asarray(self.uvs[cam_id], dtype=np.float64).reshape(-1, 2)
            uvn = np.asarray(self.uvs_norm[cam_id], dtype=np.float64).reshape(-1, 2)
            n = ts.shape[0]
            if uv.shape[0] != n or uvn.shape[0] != n:
                raise ValueError(
                    f"Feature {self.featid} cam {cam_id}: timestamps ({n}), uvs ({uv.shape[0]}) "
                    f"and uvs_norm ({uvn.shape[0]}) differ in length")
        cap = max(_INITIAL_CAPACITY, 2 * (n + extra))
        tb = np.empty(cap)
        uvb = np.empty((cap, 2))
        uvnb = np.empty((cap, 2))
        tb[:n] = ts
        uvb[:n] = uv
        uvnb[:n] = uvn
        # [start, end, t_buf, uv_buf, uvn_buf, t_view, uv_view, uvn_view]
        buf = [0, n, tb, uvb, uvnb, None, None, None]
        self._buf[cam_id] = buf
        return buf

    def _publish(self, cam_id, buf):
        a = buf[0]
        b = buf[1]
        buf[5] = self.timestamps[cam_id] = buf[2][a:b]
        buf[6] = self.uvs[cam_id] = buf[3][a:b]
        buf[7] = self.uvs_norm[cam_id] = buf[4][a:b]

    def add_measurement(self, cam_id, timestamp, u, v, u_n, v_n):
        """Appends one measurement (raw pixel ``(u, v)``, normalized ``(u_n, v_n)``).

        Measurements of a camera must come in time order (equal times allowed): ValueError else.
        """
        buf = self._live_buffer(cam_id)
        if buf is None or buf[1] == buf[2].shape[0]:
            buf = self._adopt(cam_id, 1)
        end = buf[1]
        tb = buf[2]
        if end > buf[0] and timestamp < tb[end - 1]:
            raise ValueError(f"Feature {self.featid} cam {cam_id}: measurement at {timestamp!r} "
                             f"is older than the last one ({tb[end - 1]!r})")
        tb[end] = timestamp
        uvb = buf[3]
        uvb[end, 0] = u
        uvb[end, 1] = v
        uvnb = buf[4]
        uvnb[end, 0] = u_n
        uvnb[end, 1] = v_n
        buf[1] = end + 1
        self._publish(cam_id, buf)

    def set_measurements(self, cam_id, timestamps, uvs, uvs_norm):
        """Replaces all measurements of ``cam_id`` (arrays of length n, (n,2), (n,2)); they are
        sorted by time (stable) if needed."""
        ts = np.array(timestamps, dtype=np.float64).reshape(-1)
        uv = np.array(uvs, dtype=np.float64).reshape(-1, 2)
        uvn = np.array(uvs_norm, dtype=np.float64).reshape(-1, 2)
        if uv.shape[0] != ts.shape[0] or uvn.shape[0] != ts.shape[0]:
            raise ValueError(f"Feature {self.featid} cam {cam_id}: timestamps ({ts.shape[0]}), "
                             f"uvs ({uv.shape[0]}) and uvs_norm ({uvn.shape[0]}) differ in length")
        self._buf.pop(cam_id, None)
        if ts.shape[0] == 0:
            self._drop_cam(cam_id)
            return
        if np.any(ts[1:] < ts[:-1]):
            order = np.argsort(ts, kind="stable")
            ts, uv, uvn = ts[order], uv[order], uvn[order]
        self.timestamps[cam_id] = ts
        self.uvs[cam_id] = uv
        self.uvs_norm[cam_id] = uvn

    def _drop_cam(self, cam_id):
        self.timestamps.pop(cam_id, None)
        self.uvs.pop(cam_id, None)
        self.uvs_norm.pop(cam_id, None)
        self._buf.pop(cam_id, None)

    def _keep(self, cam_id, mask):
        """Keeps the measurements of ``cam_id`` where ``mask`` is True (copies)."""
        if mask.all():
            return
        if not mask.any():
            self._drop_cam(cam_id)
            return
        self._buf.pop(cam_id, None)
        self.timestamps[cam_id] = self.timestamps[cam_id][mask]
        self.uvs[cam_id] = np.asarray(self.uvs[cam_id], dtype=np.float64)[mask]
        self.uvs_norm[cam_id] = np.asarray(self.uvs_norm[cam_id], dtype=np.float64)[mask]

    def _drop_prefix(self, cam_id, k):
        """Removes the ``k`` oldest measurements of ``cam_id`` (O(1) on a live buffer)."""
        buf = self._live_buffer(cam_id)
        if buf is not None:
            buf[0] += k
            self._publish(cam_id, buf)
            return
        self._buf.pop(cam_id, None)
        self.timestamps[cam_id] = np.asarray(self.timestamps[cam_id], dtype=np.float64)[k:]
        self.uvs[cam_id] = np.asarray(self.uvs[cam_id], dtype=np.float64)[k:]
        self.uvs_norm[cam_id] = np.asarray(self.uvs_norm[cam_id], dtype=np.float64)[k:]

    # ----------------------------------------------------------------------------------------
    def clean_old_measurements(self, valid_times):
        """Keeps only the measurements whose time is exactly one of ``valid_times`` (the clone
        times; image and clone times are the same floats, so exact membership is used)."""
        valid = _as_sorted_times(valid_times)
        for cam_id in list(self.timestamps):
            ts = np.asarray(self.timestamps[cam_id], dtype=np.float64)
            self._keep(cam_id, _member_mask(ts, valid))

    def clean_invalid_measurements(self, invalid_times):
        """Removes the measurements whose time is exactly one of ``invalid_times``."""
        invalid = _as_sorted_times(invalid_times)
        for cam_id in list(self.timestamps):
            ts = np.asarray(self.timestamps[cam_id], dtype=np.float64)
            self._keep(cam_id, ~_member_mask(ts, invalid))

    def clean_older_measurements(self, timestamp):
        """Removes the measurements at or before ``timestamp`` (a prefix: times are sorted)."""
        for cam_id in list(self.timestamps):
            ts = np.asarray(self.timestamps[cam_id], dtype=np.float64)
            if ts.shape[0] == 0 or ts[-1] <= timestamp:
                self._drop_cam(cam_id)
            elif ts[0] <= timestamp:
                self._drop_prefix(cam_id, int(np.searchsorted(ts, timestamp, side="right")))

    def num_measurements(self):
        """Total number of measurements over all cameras."""
        return sum(len(ts) for ts in self.timestamps.values())

    def copy(self):
        """Independent copy (arrays copied)."""
        out = Feature(self.featid)
        out.to_delete = self.to_delete
        for cam_id in self.timestamps:
            out.set_measurements(cam_id, self.timestamps[cam_id], self.uvs[cam_id],
                                 self.uvs_norm[cam_id])
        out.anchor_cam_id = self.anchor_cam_id
        out.anchor_clone_timestamp = self.anchor_clone_timestamp
        out.p_FinA = None if self.p_FinA is None else np.array(self.p_FinA, dtype=np.float64)
        out.p_FinG = None if self.p_FinG is None else np.array(self.p_FinG, dtype=np.float64)
        return out
