"""compute_disparity against the direct formula on hand-built tracks."""
import numpy as np
import pytest

from openvins_py.feat.feature_database import FeatureDatabase
from openvins_py.feat.feature_helper import compute_disparity


def _db():
    """Five tracks in cam 0 over six frames (two end after frame 3), three in cam 1."""
    db = FeatureDatabase()
    rng = np.random.default_rng(0)
    times = np.arange(6) * 0.1
    uv = {fid: rng.uniform(0, 500, (6, 2)) for fid in range(8)}
    for k, t in enumerate(times):
        ids = np.arange(5) if k < 4 else np.arange(3)
        db.update_features(t, 0, ids, np.array([uv[i][k] for i in ids]), np.zeros((ids.size, 2)))
        ids1 = np.arange(5, 8)
        db.update_features(t, 1, ids1, np.array([uv[i][k] for i in ids1]),
                           np.zeros((ids1.size, 2)))
    return db, uv, times


def test_window_disparity_against_a_direct_formula():
    db, uv, _ = _db()
    mean, count = compute_disparity(db, 0.45, 0.05)
    # frames 1..4 inside the window; tracks 3, 4 end at frame 3
    expect = [np.linalg.norm(uv[i][4 if i not in (3, 4) else 3] - uv[i][1]) for i in range(8)]
    # a mean of <= 8 positive norms summed in another order: a few ulps apart (~1e-15 relative)
    assert count == 8 and mean == pytest.approx(np.mean(expect), rel=1e-14)
    assert compute_disparity(db, 1.0, 0.55) == (pytest.approx(np.nan, nan_ok=True), 0)


def test_last_frame_disparity_against_a_direct_formula():
    db, uv, times = _db()
    mean, count = compute_disparity(db, times[5])
    expect = [np.linalg.norm(uv[i][5] - uv[i][4]) for i in (0, 1, 2, 5, 6, 7)]
    assert count == 6 and mean == pytest.approx(np.mean(expect), rel=1e-14)
    assert compute_disparity(db, 0.05) == (pytest.approx(np.nan, nan_ok=True), 0)


def test_disparity_sees_direct_edits_of_a_track():
    db, uv, times = _db()
    feat = db.get_feature(0)
    uvs = feat.uvs[0].copy()
    uvs[5] = uvs[4] + [3.0, 4.0]
    feat.uvs = {0: uvs}
    mean, count = compute_disparity(db, times[5])
    expect = [5.0] + [np.linalg.norm(uv[i][5] - uv[i][4]) for i in (1, 2, 5, 6, 7)]
    assert count == 6 and mean == pytest.approx(np.mean(expect), rel=1e-14)
