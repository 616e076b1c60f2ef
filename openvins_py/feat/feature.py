"""A tracked feature: its measurements in every camera and its triangulated position.

Storage is a column store (:class:`FeatureStore`): every feature owns a slot of preallocated
arrays (per camera: times, raw pixels, normalized coordinates, grown geometrically), so that a
whole image's measurements go in with one kernel call and the cleaning, the queries and the
stacking read arrays (kernels in :mod:`.store_kernels`). A :class:`Feature` is a view of its slot
(a feature made alone gets a one-slot store of its own; the database's features share the
database's store).
"""
import weakref

import numpy as np

from . import store_kernels as sk

_INF = float("inf")

# Features whose public dicts were edited directly since their last sync (see Feature).
_edited_features = weakref.WeakSet()


def sync_edited_features(features):
    """Adopts the direct dict edits of those features of the ``{id: Feature}`` map that were
    edited (the database calls this before it reads the store)."""
    if _edited_features:
        for feat in list(_edited_features):
            if features.get(feat.featid) is feat:
                feat._sync()


class FeatureStore:
    """Column store of feature measurements, one slot per feature.

    Slot ``s``, camera ``c``: the first ``n[s, c]`` entries of ``T[s, c]`` (float64 times,
    increasing), ``UV[s, c]`` ((K,2) raw pixels) and ``UVN[s, c]`` ((K,2) undistorted normalized)
    are the measurements; ``seq[s, c]`` orders the cameras of a slot as the insertion order of a
    dict (a camera that got its first measurement later comes later, also after it was emptied);
    ``ver[s]`` changes with every change of the slot (the features rebuild their public arrays on
    it). Capacities (slots ``S``, cameras ``C``, measurements per camera ``K``) grow
    geometrically. ``indb[s]``: the slot belongs to a database entry (a slot removed from the
    database stays reserved while a :class:`Feature` view of it is alive).
    """

    __slots__ = ("T", "UV", "UVN", "n", "seq", "ver", "indb", "_free", "next_seq", "__weakref__")

    def __init__(self, slots=1, cams=1, cap=4):
        self.T = np.zeros((slots, cams, cap))
        self.UV = np.zeros((slots, cams, cap, 2))
        self.UVN = np.zeros((slots, cams, cap, 2))
        self.n = np.zeros((slots, cams), dtype=np.int64)
        self.seq = np.zeros((slots, cams), dtype=np.int64)
        self.ver = np.zeros(slots, dtype=np.int64)
        self.indb = np.zeros(slots, dtype=np.bool_)
        self._free = list(range(slots - 1, -1, -1))
        self.next_seq = 1

    # ------------------------------------------------------------------ capacity
    def grow(self, slots=0, cams=0, cap=0):
        """Makes room for at least ``slots`` slots, ``cams`` cameras, ``cap`` measurements per
        camera (each dimension at least doubles when it grows)."""
        S, C, K = self.T.shape
        S2 = max(S, slots if slots <= S else max(slots, 2 * S))
        C2 = max(C, cams)
        K2 = max(K, cap if cap <= K else max(cap, 2 * K))
        if (S2, C2, K2) == (S, C, K):
            return
        T = np.zeros((S2, C2, K2))
        UV = np.zeros((S2, C2, K2, 2))
        UVN = np.zeros((S2, C2, K2, 2))
        T[:S, :C, :K] = self.T
        UV[:S, :C, :K] = self.UV
        UVN[:S, :C, :K] = self.UVN
        self.T, self.UV, self.UVN = T, UV, UVN
        for name in ("n", "seq"):
            a = np.zeros((S2, C2), dtype=np.int64)
            a[:S, :C] = getattr(self, name)
            setattr(self, name, a)
        if S2 > S:
            self.ver = np.concatenate([self.ver, np.zeros(S2 - S, dtype=np.int64)])
            self.indb = np.concatenate([self.indb, np.zeros(S2 - S, dtype=np.bool_)])
            self._free[:0] = range(S2 - 1, S - 1, -1)  # the new slots are taken last

    def alloc(self, m):
        """``m`` free slots (int64 array), emptied."""
        if m > len(self._free):
            self.grow(slots=self.T.shape[0] + m - len(self._free))
        free = self._free
        out = np.array(free[len(free) - m:][::-1], dtype=np.int64)
        del free[len(free) - m:]
        self.n[out] = 0
        self.ver[out] += 1
        return out

    def release(self, slot):
        """Returns ``slot`` (no longer in a database) to the free list (:meth:`alloc` empties
        it)."""
        self._free.append(int(slot))

    # ------------------------------------------------------------------ writing
    def insert(self, slots, cam_id, t, uv, uv_norm, featids):
        """Appends one image's measurements (camera ``cam_id``, time ``t``; ``uv`` /
        ``uv_norm`` (N,2)) to ``slots`` (N,). Measurements older than their camera's last one
        are a ValueError (nothing is written then); ``featids`` name them in the message."""
        cam_id = int(cam_id)
        if cam_id < 0:
            raise ValueError(f"camera id must be >= 0, got {cam_id}")
        if cam_id >= self.n.shape[1]:
            self.grow(cams=cam_id + 1)
        while True:
            status, value = sk.insert(self.T, self.UV, self.UVN, self.n, self.seq, self.ver,
                                      slots, cam_id, t, uv, uv_norm, self.next_seq)
            if status == sk.INSERT_OK:
                self.next_seq = value
                return
            if status == sk.INSERT_OLDER:
                s = slots[value]
                last = float(self.T[s, cam_id, self.n[s, cam_id] - 1])
                raise ValueError(f"Feature {featids[value]} cam {cam_id}: measurement at {t!r} is "
                                 f"older than the last one ({last!r})")
            self.grow(cap=value)

    def set_cam(self, slot, cam_id, ts, uv, uvn):
        """Replaces the measurements of ``cam_id`` in ``slot`` (sorted arrays; empty drops the
        camera). A camera that had measurements keeps its place in the camera order."""
        cam_id = int(cam_id)
        if cam_id < 0:
            raise ValueError(f"camera id must be >= 0, got {cam_id}")
        m = ts.shape[0]
        self.grow(cams=cam_id + 1, cap=m)
        if m and self.n[slot, cam_id] == 0:
            self.seq[slot, cam_id] = self.next_seq
            self.next_seq += 1
        self.T[slot, cam_id, :m] = ts
        self.UV[slot, cam_id, :m] = uv
        self.UVN[slot, cam_id, :m] = uvn
        self.n[slot, cam_id] = m
        self.ver[slot] += 1

    def copy_slot(self, src, slot, dst):
        """Copies slot ``slot`` of store ``src`` into slot ``dst`` of this store (same camera
        order)."""
        self.n[dst] = 0
        for c in src.cams(slot):
            m = src.n[slot, c]
            self.set_cam(dst, c, src.T[slot, c, :m], src.UV[slot, c, :m], src.UVN[slot, c, :m])

    # ------------------------------------------------------------------ reading
    def cams(self, slot):
        """Camera ids of ``slot`` with measurements, in camera order."""
        cams = [c for c, m in enumerate(self.n[slot].tolist()) if m]
        if len(cams) > 1:
            seq = self.seq[slot].tolist()
            cams.sort(key=seq.__getitem__)
        return cams

    def summary(self, slots):
        """``(count, oldest, newest, longest)`` per slot (see :func:`store_kernels.summary`)."""
        return sk.summary(self.T, self.n, slots)


def _sorted_times(times):
    """Sorted float64 array of the distinct ``times`` (list, set, array)."""
    if isinstance(times, (set, frozenset)):
        arr = np.fromiter(times, dtype=np.float64, count=len(times))
    else:
        arr = np.asarray(times, dtype=np.float64).ravel()
    return np.unique(arr)


_TIMES_CACHE = {}


def _time_array(times):
    """:func:`_sorted_times`, remembered for the last few sets (the updaters pass the same
    clone times, as a frozenset or an array, to every feature of a frame)."""
    if isinstance(times, frozenset):
        key = times
    elif isinstance(times, np.ndarray) and times.dtype == np.float64:
        key = times.tobytes()
    else:
        return _sorted_times(times)
    arr = _TIMES_CACHE.get(key)
    if arr is None:
        if len(_TIMES_CACHE) > 8:
            _TIMES_CACHE.clear()
        arr = _TIMES_CACHE[key] = _sorted_times(times)
    return arr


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

    Storage: a slot of a :class:`FeatureStore`; the three dicts of NumPy arrays are built on
    read and rebuilt after a change, so arrays held by callers never change. Assigning new
    arrays to the dicts directly is allowed (assign all three for a camera): the edit is
    adopted by the next method call or database query. Do not modify the returned arrays in
    place (they are snapshots).

    After triangulation: ``anchor_cam_id``, ``anchor_clone_timestamp`` (the anchor frame ``{A}``
    is that camera at that clone time), ``p_FinA`` (3,) and ``p_FinG`` (3,).
    """

    __slots__ = ("featid", "to_delete", "anchor_cam_id", "anchor_clone_timestamp", "p_FinA",
                 "p_FinG", "_store", "_slot", "_sl", "_ts_d", "_uv_d", "_uvn_d", "_ver",
                 "_edited", "__weakref__")

    def __init__(self, featid=-1):
        store = FeatureStore()
        self._attach(int(featid), store, int(store.alloc(1)[0]))

    def _attach(self, featid, store, slot):
        self.featid = featid
        self.to_delete = False
        self.anchor_cam_id = None
        self.anchor_clone_timestamp = None
        self.p_FinA = None
        self.p_FinG = None
        self._store = store
        self._slot = slot
        self._sl = None        # the slot as the kernels take it (made on first use)
        self._ts_d = self._uv_d = self._uvn_d = None
        self._ver = -1         # store version the dicts were built at (-1: not built)
        self._edited = False   # the dicts were edited directly: they are the truth

    @classmethod
    def _view(cls, featid, store, slot):
        """The feature of slot ``slot`` of ``store`` (the database's features)."""
        f = cls.__new__(cls)
        f._attach(featid, store, slot)
        return f

    def __del__(self):
        store = getattr(self, "_store", None)
        try:
            if store is not None and not store.indb[self._slot]:
                store.release(self._slot)
        except (AttributeError, TypeError, IndexError):  # interpreter shutdown
            pass

    def __repr__(self):
        return (f"Feature(featid={self.featid}, meas={self.num_measurements()}, "
                f"cams={sorted(self.timestamps)}, to_delete={self.to_delete})")

    # ------------------------------------------------------------------ public dicts
    def _new_dict(self, ref=None):
        d = _MeasDict()
        d._owner = weakref.ref(self) if ref is None else ref
        return d

    def _materialize(self):
        if self._ts_d is None:
            ref = weakref.ref(self)
            self._ts_d = self._new_dict(ref)
            self._uv_d = self._new_dict(ref)
            self._uvn_d = self._new_dict(ref)
        ts_d, uv_d, uvn_d = self._ts_d, self._uv_d, self._uvn_d
        for d in (ts_d, uv_d, uvn_d):
            dict.clear(d)
        st, s = self._store, self._slot
        setitem = dict.__setitem__
        for c in st.cams(s):
            m = st.n[s, c]
            setitem(ts_d, c, st.T[s, c, :m].copy())
            setitem(uv_d, c, st.UV[s, c, :m].copy())
            setitem(uvn_d, c, st.UVN[s, c, :m].copy())
        self._ver = int(st.ver[s])

    def _fresh_dicts(self):
        if not self._edited and self._ver != self._store.ver[self._slot]:
            self._materialize()

    @property
    def timestamps(self):
        """``{cam_id: (n,) float64}`` measurement times."""
        self._fresh_dicts()
        return self._ts_d

    @property
    def uvs(self):
        """``{cam_id: (n,2)}`` raw pixels."""
        self._fresh_dicts()
        return self._uv_d

    @property
    def uvs_norm(self):
        """``{cam_id: (n,2)}`` undistorted normalized coordinates."""
        self._fresh_dicts()
        return self._uvn_d

    def _replace_dict(self, name, value):
        self._fresh_dicts()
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
        _edited_features.add(self)

    def _sync(self):
        """Adopts direct dict edits into the store (ValueError on inconsistent lengths)."""
        if not self._edited:
            return
        ts_d, uv_d, uvn_d = self._ts_d, self._uv_d, self._uvn_d
        rows = []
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
            if n:
                rows.append((cam_id, ts, uv, uvn))
        st, s = self._store, self._slot
        st.n[s] = 0
        for row in rows:
            st.set_cam(s, *row)
        st.ver[s] += 1
        self._edited = False
        _edited_features.discard(self)

    def _slots(self):
        if self._edited:
            self._sync()
        sl = self._sl
        if sl is None:
            sl = self._sl = np.array([self._slot], dtype=np.int64)
        return sl

    # ------------------------------------------------------------------ appending
    def add_measurement(self, cam_id, timestamp, u, v, u_n, v_n):
        """Appends one measurement (raw pixel ``(u, v)``, normalized ``(u_n, v_n)``).

        Measurements of a camera must come in time order (equal times allowed): ValueError else.
        """
        self._store.insert(self._slots(), cam_id, float(timestamp),
                           np.array([[u, v]], dtype=np.float64),
                           np.array([[u_n, v_n]], dtype=np.float64), [self.featid])

    def set_measurements(self, cam_id, timestamps, uvs, uvs_norm):
        """Replaces all measurements of ``cam_id`` (arrays of length n, (n,2), (n,2)); they are
        sorted by time (stable) if needed."""
        ts = np.array(timestamps, dtype=np.float64).reshape(-1)
        uv = np.array(uvs, dtype=np.float64).reshape(-1, 2)
        uvn = np.array(uvs_norm, dtype=np.float64).reshape(-1, 2)
        if uv.shape[0] != ts.shape[0] or uvn.shape[0] != ts.shape[0]:
            raise ValueError(f"Feature {self.featid} cam {cam_id}: timestamps ({ts.shape[0]}), "
                             f"uvs ({uv.shape[0]}) and uvs_norm ({uvn.shape[0]}) differ in length")
        self._slots()
        if np.any(ts[1:] < ts[:-1]):
            order = np.argsort(ts, kind="stable")
            ts, uv, uvn = ts[order], uv[order], uvn[order]
        self._store.set_cam(self._slot, cam_id, ts, uv, uvn)

    # ------------------------------------------------------------------ cleaning
    def _keep(self, times, mode):
        st = self._store
        sk.keep(st.T, st.UV, st.UVN, st.n, st.ver, self._slots(), times, mode)

    def clean_old_measurements(self, valid_times):
        """Keeps only the measurements whose time is exactly one of ``valid_times`` (the clone
        times; image and clone times are the same floats, so exact membership is used)."""
        self._keep(_time_array(valid_times), sk.KEEP_MEMBERS)

    def clean_invalid_measurements(self, invalid_times):
        """Removes the measurements whose time is exactly one of ``invalid_times``."""
        self._keep(_time_array(invalid_times), sk.KEEP_OTHERS)

    def clean_older_measurements(self, timestamp):
        """Removes the measurements at or before ``timestamp`` (a prefix: times are sorted)."""
        self._keep(np.array([float(timestamp)]), sk.KEEP_AFTER)

    def _counts(self):
        if self._edited:
            self._sync()
        return self._store.n[self._slot].tolist()

    def num_measurements(self):
        """Total number of measurements over all cameras."""
        return sum(self._counts())

    def newest_timestamp(self):
        """Time of the newest measurement over all cameras (-inf if none)."""
        T = self._store.T[self._slot]
        return max((float(T[c, m - 1]) for c, m in enumerate(self._counts()) if m),
                   default=-_INF)

    def max_track_length(self):
        """Largest number of measurements of one camera."""
        return max(self._counts())

    # copy / pickle through per-camera lists (the dicts point back weakly and are rebuilt)
    def _rows(self):
        st, s = self._store, self._slot
        return [(c, st.T[s, c, :st.n[s, c]], st.UV[s, c, :st.n[s, c]], st.UVN[s, c, :st.n[s, c]])
                for c in st.cams(s)]

    def __getstate__(self):
        if self._edited:
            self._sync()
        rows = self._rows()
        return {"featid": self.featid, "to_delete": self.to_delete,
                "anchor_cam_id": self.anchor_cam_id,
                "anchor_clone_timestamp": self.anchor_clone_timestamp,
                "p_FinA": self.p_FinA, "p_FinG": self.p_FinG,
                "t": {c: t.tolist() for c, t, _, _ in rows},
                "uv": {c: uv.ravel().tolist() for c, _, uv, _ in rows},
                "uvn": {c: uvn.ravel().tolist() for c, _, _, uvn in rows}}

    def __setstate__(self, state):
        Feature.__init__(self, state["featid"])
        for key in ("to_delete", "anchor_cam_id", "anchor_clone_timestamp", "p_FinA", "p_FinG"):
            setattr(self, key, state[key])
        for c, t in state["t"].items():
            self._store.set_cam(self._slot, c, np.array(t, dtype=np.float64),
                                np.array(state["uv"][c], dtype=np.float64).reshape(-1, 2),
                                np.array(state["uvn"][c], dtype=np.float64).reshape(-1, 2))

    def __deepcopy__(self, memo):
        return self.copy()

    def _copy_into(self, out):
        """Copies measurements and estimate into the (empty) feature ``out``."""
        if self._edited:
            self._sync()
        out.to_delete = self.to_delete
        out._store.copy_slot(self._store, self._slot, out._slot)
        out.anchor_cam_id = self.anchor_cam_id
        out.anchor_clone_timestamp = self.anchor_clone_timestamp
        out.p_FinA = None if self.p_FinA is None else np.array(self.p_FinA, dtype=np.float64)
        out.p_FinG = None if self.p_FinG is None else np.array(self.p_FinG, dtype=np.float64)
        return out

    def copy(self):
        """Independent copy (arrays copied)."""
        return self._copy_into(Feature(self.featid))


def _common_store(features):
    """``(store, slots)`` when all ``features`` share one store (edits adopted), else None."""
    if _edited_features:
        for f in features:
            if f._edited:
                f._sync()
    if not features:
        return None
    store = features[0]._store
    for f in features:
        if f._store is not store:
            return None
    return store, np.fromiter((f._slot for f in features), dtype=np.int64, count=len(features))


def clean_old_measurements_many(features, valid_times):
    """:meth:`Feature.clean_old_measurements` of several features with one kernel call when they
    share a store (the database's): for the updaters, which clean every feature of a frame to
    the same clone times (one call per feature costs a kernel dispatch each)."""
    features = list(features)
    common = _common_store(features)
    if common is None:
        for f in features:
            f.clean_old_measurements(valid_times)
        return
    st, slots = common
    sk.keep(st.T, st.UV, st.UVN, st.n, st.ver, slots, _time_array(valid_times), sk.KEEP_MEMBERS)


def feature_summaries(features):
    """``(count, oldest, newest, longest)`` arrays (F,) of ``features``: measurements over all
    cameras, oldest and newest time (inf / -inf without any), largest per-camera count; one
    kernel call when they share a store (the database's)."""
    features = list(features)
    common = _common_store(features)
    if common is not None:
        return common[0].summary(common[1])
    if not features:
        z = np.zeros(0, dtype=np.int64)
        return z, np.zeros(0), np.zeros(0), z.copy()
    parts = [f._store.summary(f._slots()) for f in features]
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(4))


def stack_measurements(features, normalized=False, anchors=False):
    """Measurements of several features stacked, per feature camera by camera in the order of
    ``feat.timestamps``: ``(counts (F,) int64, cam_ids (N,) int64, times (N,), uv (N,2))`` with
    raw pixels, or undistorted normalized coordinates with ``normalized``. ``anchors`` adds
    ``anchor (F,)`` (the row of the last measurement of the camera with the most measurements,
    ties to the lowest camera id; -1 without measurements) and ``anchor_cam (F,)`` (-1 there).
    """
    features = list(features)
    common = _common_store(features)
    if common is not None:
        st, slots = common
        out = sk.stack(st.T, st.UVN if normalized else st.UV, st.n, st.seq, slots)
    elif not features:
        z = np.zeros(0, dtype=np.int64)
        out = (z, z.copy(), np.zeros(0), np.zeros((0, 2)), z.copy(), z.copy())
    else:  # features of several stores: one by one
        parts = [stack_measurements([f], normalized, True) for f in features]
        base = np.cumsum([0] + [p[1].shape[0] for p in parts[:-1]])
        anchor = np.concatenate([np.where(p[4] >= 0, p[4] + b, -1) for p, b in zip(parts, base)])
        out = tuple(np.concatenate([p[i] for p in parts]) for i in range(4)) + (
            anchor, np.concatenate([p[5] for p in parts]))
    return out if anchors else out[:4]


def materialize_features(features):
    """Builds the public arrays of several features (their ``timestamps`` / ``uvs`` /
    ``uvs_norm`` dicts). Optional: the dicts are built on first read anyway, and the batched
    readers (:func:`stack_measurements`, the triangulation) read the store."""
    for feat in features:
        feat._fresh_dicts()
