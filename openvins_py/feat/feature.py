"""A tracked feature: its measurements in every camera and its triangulated position."""
import bisect
import weakref

import numpy as np

_INF = float("inf")

# Features whose public dicts were edited directly since their last sync (see Feature).
_edited_features = weakref.WeakSet()


def sync_edited_features(features):
    """Adopts the direct dict edits of those features of the ``{id: Feature}`` map that were
    edited (the database calls this before it reads the per-feature summaries)."""
    if _edited_features:
        for feat in list(_edited_features):
            if features.get(feat.featid) is feat:
                feat._sync()


def _as_time_set(times):
    """Exact-membership set of float times (list, set, array; a frozenset is used as is)."""
    if isinstance(times, frozenset):
        return times
    if isinstance(times, set):
        return {float(t) for t in times}
    return set(np.asarray(times, dtype=np.float64).ravel().tolist())


class _MeasDict(dict):
    """Per-camera dict of one measurement kind; direct edits are reported to the owner."""

    __slots__ = ("_owner",)

    def _edited(self):
        ref = getattr(self, "_owner", None)  # weak: no reference cycle with the feature
        owner = ref() if ref is not None else None
        if owner is not None:
            owner._mark_edited()

    def __setitem__(self, key, value):
        dict.__setitem__(self, key, value)
        self._edited()

    def __delitem__(self, key):
        dict.__delitem__(self, key)
        self._edited()

    def pop(self, *args):
        out = dict.pop(self, *args)
        self._edited()
        return out

    def popitem(self):
        out = dict.popitem(self)
        self._edited()
        return out

    def clear(self):
        dict.clear(self)
        self._edited()

    def update(self, *args, **kwargs):
        dict.update(self, *args, **kwargs)
        self._edited()

    def setdefault(self, key, default=None):
        out = dict.setdefault(self, key, default)
        self._edited()
        return out


class Feature:
    """Measurements of one feature track and its 3D estimate.

    Per camera ``cam_id`` (keys exist only while the camera has measurements):

    - ``timestamps[cam_id]``: (n,) float64 seconds, increasing (measurements come in time
      order; the queries and :meth:`clean_older_measurements` rely on it);
    - ``uvs[cam_id]``: (n,2) raw pixels; ``uvs_norm[cam_id]``: (n,2) undistorted normalized.

    Storage: Python lists per camera (appends and prefix drops are cheap); the three dicts of
    NumPy arrays are built on read and rebuilt after a change, so arrays held by callers never
    change. Assigning new arrays to the dicts directly is allowed (assign all three for a
    camera): the edit is adopted by the next method call or database query. Do not modify the
    returned arrays in place (they are snapshots).

    After triangulation: ``anchor_cam_id``, ``anchor_clone_timestamp`` (the anchor frame ``{A}``
    is that camera at that clone time), ``p_FinA`` (3,) and ``p_FinG`` (3,).
    """

    __slots__ = ("featid", "to_delete", "anchor_cam_id", "anchor_clone_timestamp", "p_FinA",
                 "p_FinG", "_t", "_uv", "_uvn", "_ts_d", "_uv_d", "_uvn_d", "_fresh", "_edited",
                 "_count", "_oldest", "_newest", "__weakref__")

    def __init__(self, featid=-1):
        self.featid = int(featid)
        self.to_delete = False
        self.anchor_cam_id = None
        self.anchor_clone_timestamp = None
        self.p_FinA = None
        self.p_FinG = None
        # cam_id -> list of times / flat [u0, v0, u1, v1, ...] lists (the truth)
        self._t = {}
        self._uv = {}
        self._uvn = {}
        # cam_id -> arrays (built on first read; they point back weakly)
        self._ts_d = self._uv_d = self._uvn_d = None
        self._fresh = False    # the dicts exist and reflect the lists
        self._edited = False   # the dicts were edited directly: they are the truth
        self._count = 0
        self._oldest = _INF    # oldest / newest time over all cameras (inf / -inf if none)
        self._newest = -_INF

    def _new_dict(self, ref=None):
        d = _MeasDict()
        d._owner = weakref.ref(self) if ref is None else ref
        return d

    def __repr__(self):
        return (f"Feature(featid={self.featid}, meas={self.num_measurements()}, "
                f"cams={sorted(self.timestamps)}, to_delete={self.to_delete})")

    # ------------------------------------------------------------------ public dicts
    def _cleared_public_dicts(self):
        """The three public dicts (made on first use), emptied for a rebuild."""
        if self._ts_d is None:
            ref = weakref.ref(self)
            self._ts_d = self._new_dict(ref)
            self._uv_d = self._new_dict(ref)
            self._uvn_d = self._new_dict(ref)
        for d in (self._ts_d, self._uv_d, self._uvn_d):
            dict.clear(d)
        return self._ts_d, self._uv_d, self._uvn_d

    def _materialize(self):
        ts_d, uv_d, uvn_d = self._cleared_public_dicts()
        uvl, uvnl = self._uv, self._uvn
        for cam_id, lt in self._t.items():
            dict.__setitem__(ts_d, cam_id, np.array(lt, dtype=np.float64))
            dict.__setitem__(uv_d, cam_id, np.array(uvl[cam_id], dtype=np.float64).reshape(-1, 2))
            dict.__setitem__(uvn_d, cam_id,
                             np.array(uvnl[cam_id], dtype=np.float64).reshape(-1, 2))
        self._fresh = True

    @property
    def timestamps(self):
        """``{cam_id: (n,) float64}`` measurement times."""
        if not self._fresh:
            self._materialize()
        return self._ts_d

    @property
    def uvs(self):
        """``{cam_id: (n,2)}`` raw pixels."""
        if not self._fresh:
            self._materialize()
        return self._uv_d

    @property
    def uvs_norm(self):
        """``{cam_id: (n,2)}`` undistorted normalized coordinates."""
        if not self._fresh:
            self._materialize()
        return self._uvn_d

    def _replace_dict(self, name, value):
        if not self._fresh:
            self._materialize()
        d = self._new_dict()
        dict.update(d, value)
        setattr(self, name, d)
        self._mark_edited()

    @timestamps.setter
    def timestamps(self, value):
        self._replace_dict("_ts_d", value)

    @uvs.setter
    def uvs(self, value):
        self._replace_dict("_uv_d", value)

    @uvs_norm.setter
    def uvs_norm(self, value):
        self._replace_dict("_uvn_d", value)

    def _mark_edited(self):
        self._edited = True
        self._fresh = True
        _edited_features.add(self)

    def _sync(self):
        """Adopts direct dict edits into the lists (ValueError on inconsistent lengths)."""
        if not self._edited:
            return
        ts_d, uv_d, uvn_d = self._ts_d, self._uv_d, self._uvn_d
        t_l, uv_l, uvn_l = {}, {}, {}
        for cam_id, ts in ts_d.items():
            ts = np.asarray(ts, dtype=np.float64).reshape(-1)
            if cam_id not in uv_d or cam_id not in uvn_d:
                raise ValueError(f"Feature {self.featid} cam {cam_id}: timestamps set but uvs or "
                                 "uvs_norm missing")
            uv = np.asarray(uv_d[cam_id], dtype=np.float64).reshape(-1, 2)
            uvn = np.asarray(uvn_d[cam_id], dtype=np.float64).reshape(-1, 2)
            n = ts.shape[0]
            if uv.shape[0] != n or uvn.shape[0] != n:
                raise ValueError(
                    f"Feature {self.featid} cam {cam_id}: timestamps ({n}), uvs ({uv.shape[0]}) "
                    f"and uvs_norm ({uvn.shape[0]}) differ in length")
            if n == 0:
                continue
            t_l[cam_id] = ts.tolist()
            uv_l[cam_id] = uv.ravel().tolist()
            uvn_l[cam_id] = uvn.ravel().tolist()
        self._t, self._uv, self._uvn = t_l, uv_l, uvn_l
        self._edited = False
        _edited_features.discard(self)
        self._fresh = False
        self._refresh_summary()

    def _refresh_summary(self):
        count = 0
        oldest = _INF
        newest = -_INF
        for lt in self._t.values():
            count += len(lt)
            if lt[0] < oldest:
                oldest = lt[0]
            if lt[-1] > newest:
                newest = lt[-1]
        self._count = count
        self._oldest = oldest
        self._newest = newest

    # ------------------------------------------------------------------ appending
    def add_measurement(self, cam_id, timestamp, u, v, u_n, v_n):
        """Appends one measurement (raw pixel ``(u, v)``, normalized ``(u_n, v_n)``).

        Measurements of a camera must come in time order (equal times allowed): ValueError else.
        """
        append_measurements({self.featid: self}, float(timestamp), cam_id,
                            np.array([self.featid]), np.array([[u, v]], dtype=np.float64),
                            np.array([[u_n, v_n]], dtype=np.float64))

    def set_measurements(self, cam_id, timestamps, uvs, uvs_norm):
        """Replaces all measurements of ``cam_id`` (arrays of length n, (n,2), (n,2)); they are
        sorted by time (stable) if needed."""
        ts = np.array(timestamps, dtype=np.float64).reshape(-1)
        uv = np.array(uvs, dtype=np.float64).reshape(-1, 2)
        uvn = np.array(uvs_norm, dtype=np.float64).reshape(-1, 2)
        if uv.shape[0] != ts.shape[0] or uvn.shape[0] != ts.shape[0]:
            raise ValueError(f"Feature {self.featid} cam {cam_id}: timestamps ({ts.shape[0]}), "
                             f"uvs ({uv.shape[0]}) and uvs_norm ({uvn.shape[0]}) differ in length")
        if self._edited:
            self._sync()
        if ts.shape[0] == 0:
            self._drop_cam(cam_id)
            self._refresh_summary()
            return
        if np.any(ts[1:] < ts[:-1]):
            order = np.argsort(ts, kind="stable")
            ts, uv, uvn = ts[order], uv[order], uvn[order]
        self._t[cam_id] = ts.tolist()
        self._uv[cam_id] = uv.ravel().tolist()
        self._uvn[cam_id] = uvn.ravel().tolist()
        self._fresh = False
        self._refresh_summary()

    def _drop_cam(self, cam_id):
        self._t.pop(cam_id, None)
        self._uv.pop(cam_id, None)
        self._uvn.pop(cam_id, None)
        self._fresh = False

    def _keep_where(self, keep_fn):
        """Keeps, per camera, the measurements whose time satisfies ``keep_fn``."""
        if self._edited:
            self._sync()
        changed = False
        for cam_id in list(self._t):
            lt = self._t[cam_id]
            idx = [i for i, t in enumerate(lt) if keep_fn(t)]
            if len(idx) == len(lt):
                continue
            changed = True
            if not idx:
                self._drop_cam(cam_id)
                continue
            luv, luvn = self._uv[cam_id], self._uvn[cam_id]
            self._t[cam_id] = [lt[i] for i in idx]
            self._uv[cam_id] = [x for i in idx for x in (luv[2 * i], luv[2 * i + 1])]
            self._uvn[cam_id] = [x for i in idx for x in (luvn[2 * i], luvn[2 * i + 1])]
        if changed:
            self._fresh = False
            self._refresh_summary()

    # ------------------------------------------------------------------ cleaning
    def clean_old_measurements(self, valid_times):
        """Keeps only the measurements whose time is exactly one of ``valid_times`` (the clone
        times; image and clone times are the same floats, so exact membership is used)."""
        valid = _as_time_set(valid_times)
        if self._edited:
            self._sync()
        if all(valid.issuperset(lt) for lt in self._t.values()):
            return
        self._keep_where(valid.__contains__)

    def clean_invalid_measurements(self, invalid_times):
        """Removes the measurements whose time is exactly one of ``invalid_times``."""
        invalid = _as_time_set(invalid_times)
        if self._edited:
            self._sync()
        if all(invalid.isdisjoint(lt) for lt in self._t.values()):
            return
        self._keep_where(lambda t: t not in invalid)

    def clean_older_measurements(self, timestamp):
        """Removes the measurements at or before ``timestamp`` (a prefix: times are sorted)."""
        if self._edited:
            self._sync()
        if self._oldest > timestamp:
            return
        for cam_id in list(self._t):
            lt = self._t[cam_id]
            if lt[-1] <= timestamp:
                self._drop_cam(cam_id)
            elif lt[0] <= timestamp:
                k = bisect.bisect_right(lt, timestamp)
                del lt[:k]
                del self._uv[cam_id][:2 * k]
                del self._uvn[cam_id][:2 * k]
        self._fresh = False
        self._refresh_summary()

    def num_measurements(self):
        """Total number of measurements over all cameras."""
        if self._edited:
            self._sync()
        return self._count

    def newest_timestamp(self):
        """Time of the newest measurement over all cameras (-inf if none)."""
        if self._edited:
            self._sync()
        return self._newest

    def max_track_length(self):
        """Largest number of measurements of one camera."""
        if self._edited:
            self._sync()
        return max((len(lt) for lt in self._t.values()), default=0)

    # copy / pickle through the lists (the dicts point back weakly and are rebuilt)
    def __getstate__(self):
        if self._edited:
            self._sync()
        return {"featid": self.featid, "to_delete": self.to_delete,
                "anchor_cam_id": self.anchor_cam_id,
                "anchor_clone_timestamp": self.anchor_clone_timestamp,
                "p_FinA": self.p_FinA, "p_FinG": self.p_FinG,
                "t": self._t, "uv": self._uv, "uvn": self._uvn}

    def __setstate__(self, state):
        Feature.__init__(self, state["featid"])
        for key in ("to_delete", "anchor_cam_id", "anchor_clone_timestamp", "p_FinA", "p_FinG"):
            setattr(self, key, state[key])
        self._t = {c: list(v) for c, v in state["t"].items()}
        self._uv = {c: list(v) for c, v in state["uv"].items()}
        self._uvn = {c: list(v) for c, v in state["uvn"].items()}
        self._refresh_summary()

    def __deepcopy__(self, memo):
        return self.copy()

    def copy(self):
        """Independent copy (arrays copied)."""
        if self._edited:
            self._sync()
        out = Feature(self.featid)
        out.to_delete = self.to_delete
        for cam_id, lt in self._t.items():
            out._t[cam_id] = list(lt)
            out._uv[cam_id] = list(self._uv[cam_id])
            out._uvn[cam_id] = list(self._uvn[cam_id])
        out._refresh_summary()
        out.anchor_cam_id = self.anchor_cam_id
        out.anchor_clone_timestamp = self.anchor_clone_timestamp
        out.p_FinA = None if self.p_FinA is None else np.array(self.p_FinA, dtype=np.float64)
        out.p_FinG = None if self.p_FinG is None else np.array(self.p_FinG, dtype=np.float64)
        return out


def append_measurements(features, timestamp, cam_id, ids, uv, uv_norm):
    """Appends one image's measurements to the ``{id: Feature}`` map ``features`` (new ids get
    a new Feature): ``ids`` (N,) ints, ``uv`` / ``uv_norm`` (N,2) float64, all at float
    ``timestamp`` from ``cam_id``. The one append path (:meth:`Feature.add_measurement` is the
    one-measurement call), with the per-measurement work inlined; a
    measurement older than the camera's last one is a ValueError, as there."""
    it_uv = iter(uv.ravel().tolist())      # u0, v0, u1, v1, ...: zip takes them in pairs
    it_uvn = iter(uv_norm.ravel().tolist())
    get = features.get
    for fid, u, v, un, vn in zip(ids.tolist(), it_uv, it_uv, it_uvn, it_uvn):
        feat = get(fid)
        if feat is None:
            feat = features[fid] = Feature(fid)
        elif feat._edited:
            feat._sync()
        lt = feat._t.get(cam_id)
        if lt is None:
            feat._t[cam_id] = [timestamp]
            feat._uv[cam_id] = [u, v]
            feat._uvn[cam_id] = [un, vn]
        else:
            if timestamp < lt[-1]:
                raise ValueError(f"Feature {feat.featid} cam {cam_id}: measurement at "
                                 f"{timestamp!r} is older than the last one ({lt[-1]!r})")
            lt.append(timestamp)
            luv = feat._uv[cam_id]
            luv.append(u)
            luv.append(v)
            luv = feat._uvn[cam_id]
            luv.append(un)
            luv.append(vn)
        feat._count += 1
        if timestamp > feat._newest:
            feat._newest = timestamp
        if timestamp < feat._oldest:
            feat._oldest = timestamp
        feat._fresh = False


def stack_measurements(features, normalized=False):
    """Measurements of several features stacked, per feature camera by camera in the order of
    ``feat.timestamps``: ``(counts (F,) int64, cam_ids (N,) int64, times (N,), uv (N,2))`` with
    raw pixels, or undistorted normalized coordinates with ``normalized``."""
    counts = []
    cams = []
    cam_counts = []
    times = []
    uvs = []
    for feat in features:
        if feat._edited:
            feat._sync()
        src = feat._uvn if normalized else feat._uv
        c = 0
        for cam_id, lt in feat._t.items():
            times += lt
            uvs += src[cam_id]
            cams.append(cam_id)
            cam_counts.append(len(lt))
            c += len(lt)
        counts.append(c)
    cam_ids = np.repeat(np.array(cams, dtype=np.int64), np.array(cam_counts, dtype=np.int64))
    return (np.array(counts, dtype=np.int64), cam_ids, np.array(times, dtype=np.float64),
            np.array(uvs, dtype=np.float64).reshape(-1, 2))


def materialize_features(features):
    """Builds the public arrays of several features at once (slices of three shared arrays:
    one NumPy conversion for all instead of three per feature). Same contents as the
    per-feature build; call it before handing many features to array-reading code."""
    todo = []
    big_t, big_uv, big_uvn = [], [], []
    for feat in features:
        if feat._edited:
            feat._sync()
        if feat._fresh:
            continue
        todo.append(feat)
        uvl, uvnl = feat._uv, feat._uvn
        for cam_id, lt in feat._t.items():
            big_t += lt
            big_uv += uvl[cam_id]
            big_uvn += uvnl[cam_id]
    if not todo:
        return
    T = np.array(big_t, dtype=np.float64)
    UV = np.array(big_uv, dtype=np.float64).reshape(-1, 2)
    UVN = np.array(big_uvn, dtype=np.float64).reshape(-1, 2)
    pos = 0
    setitem = dict.__setitem__
    for feat in todo:
        ts_d, uv_d, uvn_d = feat._cleared_public_dicts()
        for cam_id, lt in feat._t.items():
            end = pos + len(lt)
            setitem(ts_d, cam_id, T[pos:end])
            setitem(uv_d, cam_id, UV[pos:end])
            setitem(uvn_d, cam_id, UVN[pos:end])
            pos = end
        feat._fresh = True
