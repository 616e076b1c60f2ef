"""Feature database: all feature tracks by id, with the queries the updaters need."""
import numpy as np

from .feature import Feature, append_measurements, sync_edited_features


class FeatureDatabase:
    """Features by id (``dict[int, Feature]``). Not thread-safe (single-threaded pipeline).

    Measurements of a feature are appended in time order, so the last timestamp of a camera is
    its newest and the first its oldest; the queries rely on that and read the oldest / newest
    time each feature keeps (so a query costs one comparison per feature).
    """

    def __init__(self):
        self._features = {}

    # ------------------------------------------------------------------ insertion
    def update_feature(self, id, timestamp, cam_id, u, v, u_n, v_n):
        """Appends one measurement to feature ``id`` (created if new)."""
        feat = self._features.get(id)
        if feat is None:
            feat = Feature(id)
            self._features[id] = feat
        feat.add_measurement(cam_id, timestamp, u, v, u_n, v_n)

    def update_features(self, timestamp, cam_id, ids, uv, uv_norm):
        """Appends the measurements of one image: ``ids`` (N,), ``uv`` (N,2) raw pixels and
        ``uv_norm`` (N,2) normalized coordinates, all at ``timestamp`` from camera ``cam_id``."""
        ids = np.asarray(ids).reshape(-1)
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        uv_norm = np.asarray(uv_norm, dtype=np.float64).reshape(-1, 2)
        if uv.shape[0] != ids.shape[0] or uv_norm.shape[0] != ids.shape[0]:
            raise ValueError(f"update_features: ids ({ids.shape[0]}), uv ({uv.shape[0]}) and "
                             f"uv_norm ({uv_norm.shape[0]}) differ in length")
        append_measurements(self._features, float(timestamp), cam_id, ids, uv, uv_norm)

    def append_new_measurements(self, other_db):
        """Merges ``other_db`` into this database: new features are copied, known features get
        the measurements whose (camera, time) they do not have yet (kept in time order)."""
        for fid, other in other_db.get_internal_data().items():
            mine = self._features.get(fid)
            if mine is None:
                self._features[fid] = other.copy()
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
    def _select(self, hits, remove):
        if remove and hits:
            chosen = {id(f) for f in hits}
            for fid in [k for k, f in self._features.items() if id(f) in chosen]:
                del self._features[fid]
        return hits

    def _candidates(self, skip_deleted):
        sync_edited_features(self._features)
        feats = self._features.values()
        if skip_deleted:
            return [f for f in feats if not f.to_delete]
        return feats

    def features_not_containing_newer(self, timestamp, remove=False, skip_deleted=False):
        """Features with no measurement at or after ``timestamp`` (tracks that were lost)."""
        timestamp = float(timestamp)
        hits = [f for f in self._candidates(skip_deleted) if f._newest < timestamp]
        return self._select(hits, remove)

    def features_containing_older(self, timestamp, remove=False, skip_deleted=False):
        """Features with at least one measurement strictly before ``timestamp``."""
        timestamp = float(timestamp)
        hits = [f for f in self._candidates(skip_deleted) if f._oldest < timestamp]
        return self._select(hits, remove)

    def features_containing(self, timestamp, remove=False, skip_deleted=False):
        """Features with a measurement exactly at ``timestamp``."""
        timestamp = float(timestamp)
        hits = [f for f in self._candidates(skip_deleted)
                if f._oldest == timestamp or f._newest == timestamp
                or (f._oldest < timestamp < f._newest
                    and any(timestamp in lt for lt in f._t.values()))]
        return self._select(hits, remove)

    def get_feature(self, id, remove=False):
        """Feature ``id`` or None; ``remove`` also takes it out of the database."""
        if remove:
            return self._features.pop(id, None)
        return self._features.get(id)

    def get_internal_data(self):
        """Shallow copy of the ``{id: Feature}`` map (features are shared, not copied)."""
        return dict(self._features)

    def get_oldest_timestamp(self):
        """Oldest measurement time over all features, or None when there is none."""
        sync_edited_features(self._features)
        oldest = min((f._oldest for f in self._features.values()), default=float("inf"))
        return None if oldest == float("inf") else float(oldest)

    def size(self):
        """Number of features."""
        return len(self._features)

    def __len__(self):
        return len(self._features)

    def __contains__(self, id):
        return id in self._features

    # ------------------------------------------------------------------ removal
    def cleanup(self):
        """Deletes the features flagged ``to_delete``."""
        dead = [fid for fid, feat in self._features.items() if feat.to_delete]
        for fid in dead:
            del self._features[fid]

    def _drop_empty(self):
        dead = [fid for fid, feat in self._features.items() if feat._count == 0]
        for fid in dead:
            del self._features[fid]

    def cleanup_measurements(self, timestamp):
        """Drops measurements at or before ``timestamp``; deletes features left empty."""
        sync_edited_features(self._features)
        timestamp = float(timestamp)
        dead = []
        for fid, feat in self._features.items():
            if feat._oldest <= timestamp:
                feat.clean_older_measurements(timestamp)
            if feat._count == 0:
                dead.append(fid)
        for fid in dead:
            del self._features[fid]

    def cleanup_measurements_exact(self, timestamp):
        """Drops measurements exactly at ``timestamp``; deletes features left empty."""
        sync_edited_features(self._features)
        timestamp = float(timestamp)
        times = [timestamp]
        for feat in self._features.values():
            if feat._oldest <= timestamp <= feat._newest:
                feat.clean_invalid_measurements(times)
        self._drop_empty()
