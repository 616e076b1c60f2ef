"""Feature list storage and the database's summary-based queries vs brute force on the
public arrays (several cameras, direct dict edits, cleaning)."""
import copy
import gc
import pickle
import weakref

import numpy as np
import pytest

from openvins_py.feat import Feature, FeatureDatabase
from openvins_py.feat.feature import materialize_features, stack_measurements


def _random_db(rng, n_feats=40, n_frames=30, n_cams=2):
    db = FeatureDatabase()
    times = np.round(1e9 + 0.05 * np.arange(n_frames) + rng.uniform(0, 1e-3), 9)
    for t in times:
        for cam in range(n_cams):
            ids = rng.choice(n_feats, size=int(rng.integers(5, n_feats)), replace=False)
            uv = rng.uniform(0, 640, (ids.size, 2))
            db.update_features(t, cam, ids, uv, uv / 500.0 - 0.5)
    return db, times


def _brute(db):
    """{fid: {cam: times}} from the public arrays."""
    return {fid: {c: np.asarray(ts) for c, ts in f.timestamps.items()}
            for fid, f in db.get_internal_data().items()}


def _queries(db, t):
    return (sorted(f.featid for f in db.features_not_containing_newer(t)),
            sorted(f.featid for f in db.features_containing_older(t)),
            sorted(f.featid for f in db.features_containing(t)))


def _queries_ref(ref, t):
    lost = sorted(fid for fid, c in ref.items() if all(ts[-1] < t for ts in c.values()))
    older = sorted(fid for fid, c in ref.items() if any(ts[0] < t for ts in c.values()))
    has = sorted(fid for fid, c in ref.items() if any(t in ts for ts in c.values()))
    return lost, older, has


@pytest.mark.parametrize("seed", [0, 1])
def test_queries_and_cleanup_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    db, times = _random_db(rng)
    # a direct edit (no method call afterwards) must show in the queries
    f = db.get_feature(3)
    f.timestamps[0] = np.array([times[0], times[20]])
    f.uvs[0] = np.zeros((2, 2))
    f.uvs_norm[0] = np.zeros((2, 2))
    f.timestamps.pop(1, None)
    f.uvs.pop(1, None)
    f.uvs_norm.pop(1, None)
    for t in (times[0], times[5], times[20], times[-1], times[-1] + 1.0, times[7] + 1e-4):
        assert _queries(db, t) == _queries_ref(_brute(db), t)
    assert db.get_oldest_timestamp() == min(ts[0] for c in _brute(db).values() for ts in c.values())
    # cleaning keeps the queries exact
    db.cleanup_measurements(times[4])
    db.cleanup_measurements_exact(times[9])
    ref = _brute(db)
    for fid, cams in ref.items():
        for ts in cams.values():
            assert ts.size and ts[0] > times[4] and times[9] not in ts
            assert np.all(np.diff(ts) > 0)
    for t in (times[5], times[10], times[-1]):
        assert _queries(db, t) == _queries_ref(ref, t)
    removed = db.features_containing(times[-1], remove=True)
    assert removed and all(db.get_feature(x.featid) is None for x in removed)


def test_stack_measurements_matches_public_arrays():
    rng = np.random.default_rng(2)
    db, _ = _random_db(rng, n_feats=15, n_frames=8)
    feats = list(db.get_internal_data().values())[:9]
    for normalized in (False, True):
        counts, cams, ts, uv = stack_measurements(feats, normalized=normalized)
        ref_t, ref_c, ref_uv, ref_n = [], [], [], []
        for f in feats:
            n = 0
            for c, t in f.timestamps.items():
                ref_t.append(t)
                ref_c.append(np.full(len(t), c))
                ref_uv.append((f.uvs_norm if normalized else f.uvs)[c])
                n += len(t)
            ref_n.append(n)
        np.testing.assert_array_equal(counts, ref_n)
        np.testing.assert_array_equal(cams, np.concatenate(ref_c))
        np.testing.assert_array_equal(ts, np.concatenate(ref_t))
        np.testing.assert_array_equal(uv, np.concatenate(ref_uv))
    assert stack_measurements([])[2].shape == (0,)


def test_arrays_are_snapshots_and_summaries_follow_edits():
    f = Feature(5)
    for k, t in enumerate([0.0, 0.1, 0.2, 0.3, 0.4, 0.5]):
        f.add_measurement(k % 2, t, k, -k, 0.01 * k, -0.01 * k)
    held = f.timestamps[0]
    f.clean_older_measurements(0.15)
    f.clean_invalid_measurements([0.4])
    np.testing.assert_array_equal(held, [0.0, 0.2, 0.4])
    np.testing.assert_array_equal(f.timestamps[0], [0.2])
    np.testing.assert_array_equal(f.timestamps[1], [0.3, 0.5])
    np.testing.assert_array_equal(f.uvs[1], [[3, -3], [5, -5]])
    assert f.num_measurements() == 3 and f.max_track_length() == 2
    f.timestamps[1] = np.array([0.3, 0.5, 0.7])
    f.uvs[1] = np.zeros((3, 2))
    f.uvs_norm[1] = np.zeros((3, 2))
    assert f.num_measurements() == 4 and f.max_track_length() == 3
    with pytest.raises(ValueError, match="older than the last"):
        f.add_measurement(1, 0.6, 0, 0, 0, 0)
    f.add_measurement(1, 0.7, 1, 1, 1, 1)  # equal time is fine
    np.testing.assert_array_equal(f.timestamps[1], [0.3, 0.5, 0.7, 0.7])


def test_features_are_freed_without_the_cycle_collector():
    gc.disable()
    try:
        db = FeatureDatabase()
        db.update_features(1.0, 0, [7], np.ones((1, 2)), np.ones((1, 2)))
        f = db.get_feature(7)
        _ = f.timestamps  # builds the dicts (which point back weakly)
        ref = weakref.ref(f)
        del f
        db.get_feature(7, remove=True)
        assert ref() is None
    finally:
        gc.enable()


def test_materialize_features_equals_per_feature_arrays():
    rng = np.random.default_rng(4)
    db, times = _random_db(rng, n_feats=12, n_frames=10)
    feats = list(db.get_internal_data().values())
    copies = [f.copy() for f in feats]
    feats[0].timestamps  # already built: left as is
    materialize_features(feats + feats[:2])  # duplicates are harmless
    for f, g in zip(feats, copies):
        assert list(f.timestamps) == list(g.timestamps)
        for c in g.timestamps:
            for a, b in ((f.timestamps, g.timestamps), (f.uvs, g.uvs), (f.uvs_norm, g.uvs_norm)):
                assert a[c].dtype == np.float64 and a[c].flags.c_contiguous
                np.testing.assert_array_equal(a[c], b[c])
    # appending after the shared build rebuilds that feature only
    f = feats[1]
    cam = next(iter(f.timestamps))
    f.add_measurement(cam, times[-1] + 1.0, 1.0, 2.0, 3.0, 4.0)
    assert f.timestamps[cam][-1] == times[-1] + 1.0 and f.uvs_norm[cam][-1].tolist() == [3.0, 4.0]
    np.testing.assert_array_equal(feats[2].timestamps[next(iter(feats[2].timestamps))],
                                  copies[2].timestamps[next(iter(copies[2].timestamps))])


def test_copy_deepcopy_and_pickle_are_independent():
    f = Feature(9)
    for t in (0.1, 0.2, 0.3):
        f.add_measurement(0, t, t, -t, 0.5 * t, -0.5 * t)
    f.p_FinG = np.array([1.0, 2.0, 3.0])
    _ = f.uvs
    for g in (copy.copy(f), copy.deepcopy(f), pickle.loads(pickle.dumps(f)), f.copy()):
        assert g.featid == 9 and g.num_measurements() == 3
        np.testing.assert_array_equal(g.timestamps[0], [0.1, 0.2, 0.3])
        np.testing.assert_array_equal(g.uvs_norm[0], f.uvs_norm[0])
        np.testing.assert_array_equal(g.p_FinG, f.p_FinG)
        g.add_measurement(0, 0.4, 0, 0, 0, 0)
        g.timestamps[0] = np.array([5.0])  # an edit of the copy must not touch the original
        g.uvs[0] = np.zeros((1, 2))
        g.uvs_norm[0] = np.zeros((1, 2))
        assert g.num_measurements() == 1
        assert f.num_measurements() == 3 and f.timestamps[0].tolist() == [0.1, 0.2, 0.3]


def test_newest_timestamp_tracks_all_cameras_and_edits():
    f = Feature(3)
    assert f.newest_timestamp() == -np.inf
    f.add_measurement(0, 1.0, 1.0, 2.0, 0.1, 0.2)
    f.add_measurement(1, 2.5, 1.0, 2.0, 0.1, 0.2)
    f.add_measurement(0, 2.0, 1.0, 2.0, 0.1, 0.2)
    assert f.newest_timestamp() == 2.5
    f.clean_old_measurements([1.0, 2.0])
    assert f.newest_timestamp() == 2.0
