"""The column store behind FeatureDatabase against a plain Python model of the old list
semantics: random interleaved bulk inserts, cleanings, removals and edits from a seed; the
measurements, camera order, queries, stacking and disparity must be exactly the model's."""
import math

import numpy as np
import pytest

from openvins_py.feat import FeatureDatabase
from openvins_py.feat.feature import stack_measurements
from openvins_py.feat.feature_helper import compute_disparity


class _Model:
    """{fid: {cam: [(t, u, v, un, vn), ...]}} with dict insertion order (the old storage)."""

    def __init__(self):
        self.f = {}

    def insert(self, t, cam, ids, uv, uvn):
        for cams in (self.f.get(i) for i in ids):
            if cams is not None and cam in cams and cams[cam][-1][0] > t:
                raise ValueError("older than the last")
        for i, (u, v), (un, vn) in zip(ids, uv.tolist(), uvn.tolist()):
            self.f.setdefault(i, {}).setdefault(cam, []).append((t, u, v, un, vn))

    def keep(self, fid, pred):
        cams = self.f[fid]
        for c in list(cams):
            cams[c] = [m for m in cams[c] if pred(m[0])]
            if not cams[c]:
                del cams[c]

    def drop_empty(self):
        for fid in [k for k, c in self.f.items() if not c]:
            del self.f[fid]

    def stack(self, fids, col):
        rows = [(c, m[0], m[col], m[col + 1]) for i in fids for c, ms in self.f[i].items()
                for m in ms]
        return rows


def _check(db, model):
    assert list(db.get_internal_data()) == list(model.f)
    for fid, cams in model.f.items():
        feat = db.get_feature(fid)
        assert list(feat.timestamps) == list(cams)  # camera order as the dict's
        for c, ms in cams.items():
            a = np.array(ms)
            np.testing.assert_array_equal(feat.timestamps[c], a[:, 0])
            np.testing.assert_array_equal(feat.uvs[c], a[:, 1:3])
            np.testing.assert_array_equal(feat.uvs_norm[c], a[:, 3:5])
        assert feat.num_measurements() == sum(len(ms) for ms in cams.values())


def _ref_disparity(model, newest, oldest=None):
    total, count = 0.0, 0
    for cams in model.f.values():
        for ms in cams.values():
            ts = [m[0] for m in ms]
            if oldest is None:
                if len(ms) < 2 or ts[-1] != newest:
                    continue
                a, b = ms[-2], ms[-1]
            else:
                inside = [m for m in ms if oldest <= m[0] <= newest]
                if len(ms) < 2 or len(inside) < 2:
                    continue
                a, b = inside[0], inside[-1]
            total += math.hypot(b[1] - a[1], b[2] - a[2])
            count += 1
    return (total / count if count else float("nan")), count


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_random_sequences_match_list_model(seed):
    rng = np.random.default_rng(seed)
    db, model = FeatureDatabase(), _Model()
    next_id = 0
    live = []
    times = []
    held = {}
    for k in range(60):
        t = 100.0 + 0.05 * k
        times.append(t)
        for cam in rng.permutation(3)[:int(rng.integers(1, 4))].tolist():
            keep = [i for i in live if rng.uniform() < 0.8]
            n_new = int(rng.integers(0, 25))
            ids = keep + list(range(next_id, next_id + n_new))
            next_id += n_new
            if ids and rng.uniform() < 0.1:
                ids.append(ids[0])  # a repeated id within one image is two measurements
            ids = [ids[j] for j in rng.permutation(len(ids))]
            uv = rng.uniform(0, 640, (len(ids), 2))
            uvn = rng.normal(size=(len(ids), 2))
            db.update_features(t, cam, np.array(ids, dtype=np.int64), uv, uvn)
            model.insert(t, cam, ids, uv, uvn)
            live = list(dict.fromkeys(ids))
        op = rng.integers(0, 6)
        if op == 0 and k > 5:  # marginalization: drop the oldest times
            cut = times[int(rng.integers(0, k))]
            db.cleanup_measurements(cut)
            for fid in model.f:
                model.keep(fid, lambda x: x > cut)
            model.drop_empty()
        elif op == 1 and k > 2:
            cut = times[int(rng.integers(0, k))]
            db.cleanup_measurements_exact(cut)
            for fid in model.f:
                model.keep(fid, lambda x: x != cut)
            model.drop_empty()
        elif op == 2 and model.f:  # clean to a window of clone times, some features
            window = frozenset(times[-int(rng.integers(1, 12)):])
            for fid in rng.choice(list(model.f), size=min(5, len(model.f)), replace=False):
                db.get_feature(int(fid)).clean_old_measurements(window)
                model.keep(int(fid), window.__contains__)
        elif op == 3:  # lost tracks removed (and held by the caller for a while)
            lost = db.features_not_containing_newer(t, remove=True)
            ref = [fid for fid, c in model.f.items() if all(ms[-1][0] < t for ms in c.values())]
            assert [f.featid for f in lost] == ref
            for f in lost:
                held[f.featid] = (f, {c: a.copy() for c, a in f.timestamps.items()})
                del model.f[f.featid]
        elif op == 4 and model.f:  # flagged and cleaned up
            for fid in rng.choice(list(model.f), size=min(3, len(model.f)), replace=False):
                db.get_feature(int(fid)).to_delete = True
                del model.f[int(fid)]
            db.cleanup()
        elif op == 5 and model.f:  # a direct edit of the public dicts
            fid = int(rng.choice(list(model.f)))
            f = db.get_feature(fid)
            c = next(iter(f.timestamps))
            m = len(f.timestamps[c])
            f.timestamps[c] = f.timestamps[c][m // 2:]
            f.uvs[c] = f.uvs[c][m // 2:]
            f.uvs_norm[c] = f.uvs_norm[c][m // 2:]
            model.f[fid][c] = model.f[fid][c][m // 2:]
            if not model.f[fid][c]:
                del model.f[fid][c]
        model.drop_empty()
        db.cleanup_measurements(-np.inf)  # drops the features emptied by the cleanings
        _check(db, model)
        # queries, in database order
        for q in (t, times[len(times) // 2]):
            got = [f.featid for f in db.features_containing(q)]
            assert got == [i for i, c in model.f.items()
                           if any(m[0] == q for ms in c.values() for m in ms)]
            got = [f.featid for f in db.features_containing_older(q)]
            assert got == [i for i, c in model.f.items() if any(ms[0][0] < q for ms in c.values())]
        if model.f:
            assert db.get_oldest_timestamp() == min(ms[0][0] for c in model.f.values()
                                                    for ms in c.values())
        # stacking of a random subset, raw and normalized
        fids = [int(i) for i in rng.permutation(list(model.f))[:10]] if model.f else []
        feats = [db.get_feature(i) for i in fids]
        for normalized, col in ((False, 1), (True, 3)):
            counts, cams, ts, uv, anchor, acam = stack_measurements(feats, normalized, True)
            rows = model.stack(fids, col)
            assert counts.tolist() == [sum(len(ms) for ms in model.f[i].values()) for i in fids]
            assert cams.tolist() == [r[0] for r in rows]
            assert ts.tolist() == [r[1] for r in rows]
            assert uv.tolist() == [[r[2], r[3]] for r in rows]
            pos = 0
            for i, fid in enumerate(fids):  # anchor: camera with most, ties lowest id, last one
                lens = {c: len(ms) for c, ms in model.f[fid].items()}
                best = min(lens, key=lambda c: (-lens[c], c))
                end = pos
                for c, m in lens.items():
                    end += m
                    if c == best:
                        break
                assert acam[i] == best and anchor[i] == end - 1
                pos += counts[i]
        # disparity as the old per-track Python sum
        for args in ((t,), (t, times[max(0, k - 5)])):
            got, ref = compute_disparity(db, *args), _ref_disparity(model, *args)
            assert got[1] == ref[1]
            assert (math.isnan(got[0]) and math.isnan(ref[0])) or got[0] == ref[0]
    # removed features held by a caller keep their measurements (their slots stay reserved)
    for f, ts in held.values():
        assert list(f.timestamps) == list(ts)
        for c in ts:
            np.testing.assert_array_equal(f.timestamps[c], ts[c])


def test_failed_insert_changes_nothing():
    db = FeatureDatabase()
    db.update_features(1.0, 0, [1, 2], np.ones((2, 2)), np.ones((2, 2)))
    with pytest.raises(ValueError, match="Feature 1 cam 0: measurement at 0.5 is older"):
        db.update_features(0.5, 0, [3, 1, 2], np.zeros((3, 2)), np.zeros((3, 2)))
    assert sorted(db.get_internal_data()) == [1, 2]
    assert db.get_feature(1).timestamps[0].tolist() == [1.0]


def test_slots_are_reused_after_removal():
    db = FeatureDatabase()
    for k in range(200):  # 10 live features at a time, 2000 over the run
        ids = np.arange(10 * k, 10 * k + 10)
        db.update_features(float(k), 0, ids, np.full((10, 2), k), np.zeros((10, 2)))
        db.cleanup_measurements(k - 0.5)
    assert db.size() == 10 and db._store.T.shape[0] <= 64
    np.testing.assert_array_equal(db.get_feature(1995).uvs[0], [[199.0, 199.0]])


def test_repeated_id_in_a_reused_slot_ignores_stale_contents():
    db = FeatureDatabase()
    db.update_features(5.0, 0, [1, 1, 1], np.ones((3, 2)), np.ones((3, 2)))
    db.cleanup_measurements(6.0)  # slot of 1 freed with times 5.0 left behind in its arrays
    db.update_features(1.0, 0, [2, 2], [[1.0, 2.0], [3.0, 4.0]], np.zeros((2, 2)))
    np.testing.assert_array_equal(db.get_feature(2).timestamps[0], [1.0, 1.0])
    np.testing.assert_array_equal(db.get_feature(2).uvs[0], [[1.0, 2.0], [3.0, 4.0]])


def test_database_copy_and_pickle_are_independent():
    import copy
    import pickle
    rng = np.random.default_rng(7)
    db = FeatureDatabase()
    for k in range(6):
        ids = rng.choice(20, size=12, replace=False)
        db.update_features(float(k), k % 2, ids, rng.uniform(0, 9, (12, 2)), rng.normal(size=(12, 2)))
    db.get_feature(int(ids[0])).p_FinG = np.ones(3)
    for other in (copy.deepcopy(db), pickle.loads(pickle.dumps(db))):
        assert list(other.get_internal_data()) == list(db.get_internal_data())
        for fid, f in db.get_internal_data().items():
            g = other.get_feature(fid)
            assert list(g.timestamps) == list(f.timestamps)
            for c in f.timestamps:
                np.testing.assert_array_equal(g.uvs_norm[c], f.uvs_norm[c])
        np.testing.assert_array_equal(other.get_feature(int(ids[0])).p_FinG, np.ones(3))
        other.cleanup_measurements(10.0)
        assert other.size() == 0 and db.size() > 0


def test_clean_old_measurements_many_equals_one_by_one():
    from openvins_py.feat.feature import clean_old_measurements_many
    rng = np.random.default_rng(11)
    dbs = [FeatureDatabase(), FeatureDatabase()]
    for k in range(15):
        ids = rng.choice(30, size=20, replace=False)
        uv, uvn = rng.uniform(0, 9, (20, 2)), rng.normal(size=(20, 2))
        for db in dbs:
            db.update_features(float(k), k % 2, ids, uv, uvn)
    window = np.array([3.0, 5.0, 8.0, 9.0, 14.0])
    a, b = (list(db.get_internal_data().values()) for db in dbs)
    clean_old_measurements_many(a[::2], window)
    for f in b[::2]:
        f.clean_old_measurements(window)
    clean_old_measurements_many(a[1::2], frozenset(window))
    for f in b[1::2]:
        f.clean_old_measurements(frozenset(window))
    for f, g in zip(a, b):
        assert list(f.timestamps) == list(g.timestamps)
        for c in f.timestamps:
            np.testing.assert_array_equal(f.timestamps[c], g.timestamps[c])
            np.testing.assert_array_equal(f.uvs[c], g.uvs[c])
    loose = a[0].copy()  # features of several stores go one by one
    clean_old_measurements_many([loose, a[1]], [14.0])
    assert all(t == 14.0 for ts in loose.timestamps.values() for t in ts)
