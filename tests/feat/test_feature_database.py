"""Feature and FeatureDatabase: storage, cleaning and the updater queries."""
import numpy as np
import pytest

from openvins_py.feat import Feature, FeatureDatabase


def _meas(t, k=0.0):
    """Deterministic measurement values for time t: (u, v, u_n, v_n)."""
    return 100.0 + t + k, 200.0 - t + k, 0.01 * t + k, -0.02 * t + k


def _db_with(tracks):
    """tracks: {fid: {cam: [times]}} -> database filled in global time order."""
    events = sorted((t, cam, fid) for fid, cams in tracks.items()
                    for cam, ts in cams.items() for t in ts)
    db = FeatureDatabase()
    for t, cam, fid in events:
        db.update_feature(fid, t, cam, *_meas(t, cam))
    return db


def test_append_grows_and_matches_reference():
    feat = Feature(7)
    ref = {0: [], 1: []}
    for i in range(50):  # well past the initial buffer capacity
        cam = i % 2
        t = 0.05 * i
        feat.add_measurement(cam, t, *_meas(t, cam))
        ref[cam].append((t,) + _meas(t, cam))
    assert feat.num_measurements() == 50
    for cam in (0, 1):
        r = np.array(ref[cam])
        np.testing.assert_array_equal(feat.timestamps[cam], r[:, 0])
        np.testing.assert_array_equal(feat.uvs[cam], r[:, 1:3])
        np.testing.assert_array_equal(feat.uvs_norm[cam], r[:, 3:5])
        assert feat.uvs[cam].shape == (25, 2) and feat.timestamps[cam].dtype == np.float64


def test_views_held_by_callers_do_not_change_on_append():
    feat = Feature(1)
    for t in (0.0, 0.1):
        feat.add_measurement(0, t, *_meas(t))
    held = feat.timestamps[0]
    feat.add_measurement(0, 0.2, *_meas(0.2))
    np.testing.assert_array_equal(held, [0.0, 0.1])
    np.testing.assert_array_equal(feat.timestamps[0], [0.0, 0.1, 0.2])


def test_direct_assignment_is_adopted_on_append():
    feat = Feature(2)
    feat.timestamps[0] = np.array([1.0, 2.0])
    feat.uvs[0] = np.array([[1.0, 2.0], [3.0, 4.0]])
    feat.uvs_norm[0] = np.array([[0.1, 0.2], [0.3, 0.4]])
    feat.add_measurement(0, 3.0, 5.0, 6.0, 0.5, 0.6)
    np.testing.assert_array_equal(feat.timestamps[0], [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(feat.uvs_norm[0], [[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]])
    feat.uvs[0] = np.zeros((2, 2))  # inconsistent lengths must be reported
    with pytest.raises(ValueError, match="differ in length"):
        feat.add_measurement(0, 4.0, 0, 0, 0, 0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_clean_methods_match_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    times = np.round(np.sort(rng.choice(200, size=40, replace=False)) * 0.05 + 1e9, 6)
    feat = Feature(3)
    cams = rng.integers(0, 3, size=times.size)
    for t, c in zip(times, cams):
        feat.add_measurement(int(c), t, *_meas(t, c))
    valid = rng.choice(times, size=10, replace=False).tolist() + [12345.0]  # list, unsorted

    f1 = feat.copy()
    f1.clean_old_measurements(valid)
    f2 = feat.copy()
    f2.clean_invalid_measurements(set(valid))
    cut = float(np.median(times))
    f3 = feat.copy()
    f3.clean_older_measurements(cut)
    for cam in range(3):
        ts = times[cams == cam]
        for f, keep in ((f1, np.isin(ts, valid)), (f2, ~np.isin(ts, valid)), (f3, ts > cut)):
            if keep.any():
                np.testing.assert_array_equal(f.timestamps[cam], ts[keep])
                expected_uv = np.array([_meas(t, cam)[:2] for t in ts[keep]])
                np.testing.assert_array_equal(f.uvs[cam], expected_uv)
                np.testing.assert_array_equal(f.uvs_norm[cam][:, 0], 0.01 * ts[keep] + cam)
            else:  # emptied cameras disappear from all three dicts
                assert cam not in f.timestamps and cam not in f.uvs and cam not in f.uvs_norm
    assert f1.num_measurements() == 10
    assert f2.num_measurements() == 30
    # The original is untouched by the cleaning of its copies.
    assert feat.num_measurements() == 40
    # Appending after a clean keeps working.
    f1.add_measurement(0, 2e9, *_meas(0.0))
    assert f1.timestamps[0][-1] == 2e9


def test_clean_is_exact_not_tolerant():
    feat = Feature(4)
    feat.add_measurement(0, 1.0, *_meas(1.0))
    feat.add_measurement(0, 1.1, *_meas(1.1))
    feat.clean_old_measurements([1.0 + 1e-12, 1.1])
    np.testing.assert_array_equal(feat.timestamps[0], [1.1])


def test_lost_and_containing_queries():
    db = _db_with({
        1: {0: [0.0, 0.1, 0.2]},            # lost after 0.2
        2: {0: [0.1, 0.2, 0.3, 0.4]},       # still tracked at 0.4
        3: {1: [0.3, 0.4], 0: [0.3]},       # tracked in cam 1 at 0.4
        4: {0: [0.2, 0.3]},                 # lost after 0.3
    })
    lost = db.features_not_containing_newer(0.4)
    assert sorted(f.featid for f in lost) == [1, 4]
    assert sorted(f.featid for f in db.features_not_containing_newer(0.3)) == [1]
    assert sorted(f.featid for f in db.features_containing(0.3)) == [2, 3, 4]
    assert sorted(f.featid for f in db.features_containing(0.25)) == []
    assert sorted(f.featid for f in db.features_containing_older(0.2)) == [1, 2]
    assert sorted(f.featid for f in db.features_containing_older(0.3)) == [1, 2, 4]

    db.get_feature(4).to_delete = True
    assert [f.featid for f in db.features_not_containing_newer(0.4, skip_deleted=True)] == [1]
    assert db.size() == 4
    removed = db.features_not_containing_newer(0.4, remove=True)
    assert sorted(f.featid for f in removed) == [1, 4]
    assert db.size() == 2 and db.get_feature(1) is None
    got = db.features_containing(0.4, remove=True)
    assert sorted(f.featid for f in got) == [2, 3] and db.size() == 0


def test_cleanup_semantics():
    db = _db_with({
        1: {0: [0.0, 0.1]},
        2: {0: [0.1, 0.2], 1: [0.2]},
        3: {0: [0.2, 0.3]},
    })
    assert db.get_oldest_timestamp() == 0.0
    db.get_feature(3).to_delete = True
    db.cleanup()
    assert sorted(db.get_internal_data()) == [1, 2]

    db = _db_with({1: {0: [0.0, 0.1]}, 2: {0: [0.1, 0.2], 1: [0.2]}, 3: {0: [0.2, 0.3]}})
    db.cleanup_measurements(0.1)  # drops times <= 0.1: feature 1 empties
    assert sorted(db.get_internal_data()) == [2, 3]
    np.testing.assert_array_equal(db.get_feature(2).timestamps[0], [0.2])
    assert db.get_oldest_timestamp() == 0.2

    db = _db_with({1: {0: [0.0, 0.1]}, 2: {0: [0.1, 0.2], 1: [0.2]}, 3: {0: [0.2]}})
    db.cleanup_measurements_exact(0.2)
    assert sorted(db.get_internal_data()) == [1, 2]
    f2 = db.get_feature(2)
    np.testing.assert_array_equal(f2.timestamps[0], [0.1])
    assert 1 not in f2.timestamps
    assert FeatureDatabase().get_oldest_timestamp() is None


def test_get_feature_and_internal_data():
    db = _db_with({5: {0: [0.0]}, 6: {0: [0.0]}})
    data = db.get_internal_data()
    data.pop(5)  # a copy of the map: the database keeps its features
    assert db.size() == 2
    assert data[6] is db.get_feature(6)  # features are shared
    f = db.get_feature(5, remove=True)
    assert f.featid == 5 and db.size() == 1 and db.get_feature(5) is None
    assert db.get_feature(99) is None


def test_update_features_batch_equals_single():
    rng = np.random.default_rng(3)
    db1, db2 = FeatureDatabase(), FeatureDatabase()
    for k in range(5):
        t = 10.0 + 0.05 * k
        ids = rng.choice(30, size=20, replace=False)
        uv = rng.uniform(0, 640, (20, 2))
        uvn = rng.normal(size=(20, 2))
        db1.update_features(t, k % 2, ids, uv, uvn)
        for i in range(20):
            db2.update_feature(int(ids[i]), t, k % 2, uv[i, 0], uv[i, 1], uvn[i, 0], uvn[i, 1])
    assert db1.size() == db2.size()
    for fid, f1 in db1.get_internal_data().items():
        f2 = db2.get_feature(fid)
        assert sorted(f1.timestamps) == sorted(f2.timestamps)
        for cam in f1.timestamps:
            np.testing.assert_array_equal(f1.timestamps[cam], f2.timestamps[cam])
            np.testing.assert_array_equal(f1.uvs[cam], f2.uvs[cam])
            np.testing.assert_array_equal(f1.uvs_norm[cam], f2.uvs_norm[cam])
    with pytest.raises(ValueError, match="differ in length"):
        db1.update_features(11.0, 0, [1, 2], np.zeros((3, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="older than the last"):
        db1.update_features(9.0, 0, ids, uv, uvn)
    # A direct edit of a feature is adopted before the bulk append, with its summary.
    fid = int(ids[0])
    f1 = db1.get_feature(fid)
    cam = sorted(f1.timestamps)[0]
    f1.timestamps = {cam: np.array([20.0])}
    f1.uvs = {cam: np.array([[1.0, 2.0]])}
    f1.uvs_norm = {cam: np.array([[0.1, 0.2]])}
    db1.update_features(21.0, cam, [fid], [[3.0, 4.0]], [[0.3, 0.4]])
    np.testing.assert_array_equal(f1.timestamps[cam], [20.0, 21.0])
    np.testing.assert_array_equal(f1.uvs[cam], [[1.0, 2.0], [3.0, 4.0]])
    np.testing.assert_array_equal(f1.uvs_norm[cam], [[0.1, 0.2], [0.3, 0.4]])
    assert f1.num_measurements() == 2 and f1.newest_timestamp() == 21.0


def test_append_new_measurements():
    a = _db_with({1: {0: [0.0, 0.2]}, 2: {0: [0.0]}})
    b = _db_with({1: {0: [0.1, 0.2, 0.3], 1: [0.1]}, 3: {1: [0.3]}})
    a.append_new_measurements(b)
    assert sorted(a.get_internal_data()) == [1, 2, 3]
    f1 = a.get_feature(1)
    np.testing.assert_array_equal(f1.timestamps[0], [0.0, 0.1, 0.2, 0.3])  # no duplicate 0.2
    np.testing.assert_array_equal(f1.uvs[0][:, 0], [100.0 + t for t in (0.0, 0.1, 0.2, 0.3)])
    np.testing.assert_array_equal(f1.timestamps[1], [0.1])
    f3 = a.get_feature(3)
    assert f3 is not b.get_feature(3)  # copied, not shared
    f3.add_measurement(1, 0.4, *_meas(0.4))
    assert b.get_feature(3).num_measurements() == 1


def test_sliding_window_cleanup_keeps_contents_exact():
    """Many frames of append + drop-oldest (buffer compaction) against a plain list model."""
    feat = Feature(8)
    ref = []
    for k in range(200):
        t = 0.05 * k
        feat.add_measurement(0, t, *_meas(t))
        ref.append((t,) + _meas(t))
        cut = 0.05 * (k - 11)
        feat.clean_older_measurements(cut)
        ref = [r for r in ref if r[0] > cut]
        r = np.array(ref)
        np.testing.assert_array_equal(feat.timestamps[0], r[:, 0])
        np.testing.assert_array_equal(feat.uvs[0], r[:, 1:3])
        np.testing.assert_array_equal(feat.uvs_norm[0], r[:, 3:5])
    assert len(feat.timestamps[0]) == 11
    feat.clean_older_measurements(1e9)
    assert feat.num_measurements() == 0 and not feat.timestamps


def test_time_order_is_enforced_and_restored():
    feat = Feature(9)
    feat.add_measurement(0, 1.0, 0, 0, 0, 0)
    feat.add_measurement(0, 1.0, 0, 0, 0, 0)  # equal time is fine
    with pytest.raises(ValueError, match="older than the last"):
        feat.add_measurement(0, 0.5, 0, 0, 0, 0)
    feat.add_measurement(1, 0.5, 0, 0, 0, 0)  # other cameras are independent
    feat.set_measurements(2, [3.0, 1.0, 2.0], [[3, 3], [1, 1], [2, 2]], [[3, 3], [1, 1], [2, 2]])
    np.testing.assert_array_equal(feat.timestamps[2], [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(feat.uvs[2][:, 0], [1.0, 2.0, 3.0])
