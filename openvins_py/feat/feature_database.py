"""Feature database: all feature tracks by id, with the queries the updaters need."""
import numpy as np

from . import store_kernels as sk
from .feature import Feature, FeatureStore, _edited_features, sync_edited_features


class FeatureDatabase:
    """Features by id. Not thread-safe (single-threaded pipeline).

    The measurements live in one :class:`~.feature.FeatureStore` (a slot per feature): an
    image's measurements are inserted with one kernel call (:meth:`update_features`), and the
    queries, the cleaning and the stacking are kernels over the slots. :class:`Feature` objects
    are views of the slots, made when first asked for (queries, :meth:`get_feature`) and kept
    while the feature is in the database (so the flags and estimates set on them stay).
    Features are iterated in the order they entered the database.

    Measurements of a feature are appended in time order, so the last timestamp of a camera is
    its newest and the first its oldest; the queries rely on that.
    """

    def __init__(self):
        self._store = FeatureStore(slots=64, cams=1, cap=8)
        self._slot_of = {}   # featid -> slot, in insertion order
        self._objs = {}      # featid -> Feature view (those made so far)
        self._ord = None     # cached _order() (reset when features come or go)

    # copy / pickle as the features (each pickles its own measurements), adopted on load
    def __getstate__(self):
        return {"features": self.get_internal_data()}

    def __setstate__(self, state):
        FeatureDatabase.__init__(self)
        for feat in state["features"].values():
            self._adopt(feat)

    # ------------------------------------------------------------------ internals
    def _feature(self, fid, slot):
        f = self._objs.get(fid)
        if f is None:
            f = self._objs[fid] = Feature._view(fid, self._store, slot)
        return f

    def _sync(self):
        if _edited_features:
            sync_edited_features(self._objs)

    def _order(self):
        """``(featids list, slots (F,))`` in database order."""
        if self._ord is None:
            so = self._slot_of
            self._ord = list(so), np.fromiter(so.values(), dtype=np.int64, count=len(so))
        return self._ord

    def _remove(self, fid):
        slot = self._slot_of.pop(fid)
        self._ord = None
        st = self._store
        st.indb[slot] = False
        if self._objs.pop(fid, None) is None:
            st.release(slot)
        # else the view releases the slot when it is no longer used

    def _live_slots(self):
        """Slots of the features in database order (after adopting direct edits)."""
        self._sync()
        return self._order()[1]

    # ------------------------------------------------------------------ insertion
    def update_feature(self, id, timestamp, cam_id, u, v, u_n, v_n):
        """Appends one measurement to feature ``id`` (created if new)."""
        self.update_features(timestamp, cam_id, [id], [[u, v]], [[u_n, v_n]])

    def update_features(self, timestamp, cam_id, ids, uv, uv_norm):
        """Appends the measurements of one image: ``ids`` (N,), ``uv`` (N,2) raw pixels and
        ``uv_norm`` (N,2) normalized coordinates, all at ``timestamp`` from camera ``cam_id``.
        New ids make new features. Nothing is inserted when a measurement is older than its
        feature's last one of that camera (ValueError)."""
        ids = np.asarray(ids).reshape(-1)
        uv = np.ascontiguousarray(uv, dtype=np.float64).reshape(-1, 2)
        uv_norm = np.ascontiguousarray(uv_norm, dtype=np.float64).reshape(-1, 2)
        if uv.shape[0] != ids.shape[0] or uv_norm.shape[0] != ids.shape[0]:
            raise ValueError(f"update_features: ids ({ids.shape[0]}), uv ({uv.shape[0]}) and "
                             f"uv_norm ({uv_norm.shape[0]}) differ in length")
        if ids.shape[0] == 0:
            return
        self._sync()
        idl = ids.tolist()
        get = self._slot_of.get
        slots = np.fromiter(map(get, idl, (-1,) * len(idl)), dtype=np.int64, count=len(idl))
        new = slots < 0
        fresh = []
        if new.any():
            fresh = list(dict.fromkeys(ids[new].tolist()))  # first-seen order, no repeats
            got = self._store.alloc(len(fresh))
            self._slot_of.update(zip(fresh, got.tolist()))
            self._ord = None
            self._store.indb[got] = True
            slots[new] = np.fromiter(map(self._slot_of.__getitem__, ids[new].tolist()),
                                     dtype=np.int64, count=int(new.sum()))
        try:
            self._store.insert(slots, cam_id, float(timestamp), uv, uv_norm, idl)
        except ValueError:
            for fid in fresh:  # nothing inserted: the new features go again
                self._remove(fid)
            raise

    def _adopt(self, other):
        """Copies the feature ``other`` (of another store) in as a new entry."""
        slot = int(self._store.alloc(1)[0])
        self._store.indb[slot] = True
        self._slot_of[other.featid] = slot
        self._ord = None
        other._copy_into(self._feature(other.featid, slot))

    def append_new_measurements(self, other_db):
        """Merges ``other_db`` into this database: new features are copied, known features get
        the measurements whose (camera, time) they do not have yet (kept in time order)."""
        for fid, other in other_db.get_internal_data().items():
            mine = self.get_feature(fid)
            if mine is None:
                self._adopt(other)
                continue
            for cam_id, ts_other in other.timestamps.items():
                ts_other = np.asarray(ts_other, dtype=np.float64)
                if cam_id not in mine.timestamps:
                    mine.set_measurements(cam_id, ts_other, other.uvs[cam_id],
                                          other.uvs_norm[cam_id])
                    continue
                ts_mine = np.asarray(mine.timestamps[cam_id], dtype=np.float64)
                new = ~np.isin(ts_other, ts_mine)
                if not new.any():
                    continue
                ts = np.concatenate([ts_mine, ts_other[new]])
                uv = np.concatenate([np.asarray(mine.uvs[cam_id]).reshape(-1, 2),
                                     np.asarray(other.uvs[cam_id]).reshape(-1, 2)[new]])
                uvn = np.concatenate([np.asarray(mine.uvs_norm[cam_id]).reshape(-1, 2),
                                      np.asarray(other.uvs_norm[cam_id]).reshape(-1, 2)[new]])
                order = np.argsort(ts, kind="stable")
                mine.set_measurements(cam_id, ts[order], uv[order], uvn[order])

    # ------------------------------------------------------------------ queries
    def _query(self, select, remove, skip_deleted):
        """Features (database order) of the slots where ``select(slots)`` is True."""
        self._sync()
        fids, slots = self._order()
        idx = np.flatnonzero(select(slots))
        hit = [fids[i] for i in idx.tolist()]
        hits = list(map(self._objs.get, hit))  # the views made before (C-level lookups)
        if None in hits:
            sl = slots[idx].tolist()
            hits = [f if f is not None else self._feature(fid, s)
                    for f, fid, s in zip(hits, hit, sl)]
        if skip_deleted:
            hits = [f for f in hits if not f.to_delete]
        if remove:
            for f in hits:
                self._remove(f.featid)
        return hits

    def features_not_containing_newer(self, timestamp, remove=False, skip_deleted=False):
        """Features with no measurement at or after ``timestamp`` (tracks that were lost)."""
        t = float(timestamp)
        st = self._store
        return self._query(lambda s: st.summary(s)[2] < t, remove, skip_deleted)

    def features_containing_older(self, timestamp, remove=False, skip_deleted=False):
        """Features with at least one measurement strictly before ``timestamp``."""
        t = float(timestamp)
        st = self._store
        return self._query(lambda s: st.summary(s)[1] < t, remove, skip_deleted)

    def features_containing(self, timestamp, remove=False, skip_deleted=False):
        """Features with a measurement exactly at ``timestamp``."""
        t = float(timestamp)
        st = self._store
        return self._query(lambda s: sk.containing(st.T, st.n, s, t), remove, skip_deleted)

    def get_feature(self, id, remove=False):
        """Feature ``id`` or None; ``remove`` also takes it out of the database."""
        slot = self._slot_of.get(id)
        if slot is None:
            return None
        f = self._feature(id, slot)
        if remove:
            self._remove(id)
        return f

    def get_internal_data(self):
        """Copy of the ``{id: Feature}`` map (features are shared, not copied)."""
        return {fid: self._feature(fid, s) for fid, s in self._slot_of.items()}

    def get_oldest_timestamp(self):
        """Oldest measurement time over all features, or None when there is none."""
        slots = self._live_slots()
        oldest = float(self._store.summary(slots)[1].min()) if slots.shape[0] else np.inf
        return None if oldest == np.inf else oldest

    def size(self):
        """Number of features."""
        return len(self._slot_of)

    def __len__(self):
        return len(self._slot_of)

    def __contains__(self, id):
        return id in self._slot_of

    # ------------------------------------------------------------------ removal
    def cleanup(self):
        """Deletes the features flagged ``to_delete``."""
        for fid in [fid for fid, f in self._objs.items() if f.to_delete]:
            self._remove(fid)

    def _keep(self, timestamp, mode):
        """Keeps the measurements passing ``mode`` against ``timestamp`` (see
        :func:`store_kernels.keep`); deletes the features left empty."""
        self._sync()
        fids, slots = self._order()
        st = self._store
        left = sk.keep(st.T, st.UV, st.UVN, st.n, st.ver, slots,
                       np.array([float(timestamp)]), mode)
        for i in np.flatnonzero(left == 0).tolist():
            self._remove(fids[i])

    def cleanup_measurements(self, timestamp):
        """Drops measurements at or before ``timestamp``; deletes features left empty."""
        self._keep(timestamp, sk.KEEP_AFTER)

    def cleanup_measurements_exact(self, timestamp):
        """Drops measurements exactly at ``timestamp``; deletes features left empty."""
        self._keep(timestamp, sk.KEEP_OTHERS)
