"""TrackKLT on synthetic shifts (known motion) and on the real EuRoC snippet (static platform)."""
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from openvins_py.cam import make_camera
from openvins_py.feat import FeatureDatabase
from openvins_py.track import TrackerOptions, TrackKLT, make_tracker

EUROC = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "euroc_micro"
N_FRAMES = 30
NUM_PTS = 200


# ------------------------------------------------------------------------------ synthetic
def _texture(h=240, w=320, seed=0):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)), (0, 0), 2.0)
    img = (img - img.min()) / (img.max() - img.min()) * 255
    return img


def _shift(img, dx, dy):
    M = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])
    return cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_CUBIC,
                          borderMode=cv2.BORDER_REFLECT).clip(0, 255).astype(np.uint8)


def _pinhole(w=320, h=240):
    return make_camera("radtan", [300.0, 300.0, w / 2, h / 2], [0, 0, 0, 0], [w, h])


@pytest.mark.parametrize("method", ["NONE", "HISTOGRAM", "CLAHE"])
def test_klt_follows_known_subpixel_shift(method):
    base = _texture()
    opts = TrackerOptions(num_pts=80, grid_x=4, grid_y=3, fast_threshold=10, min_px_dist=10,
                          histogram_method=method)
    db = FeatureDatabase()
    tr = TrackKLT({0: _pinhole()}, opts, database=db)
    shifts = [(0.0, 0.0), (1.3, -0.7), (4.1, 2.2), (9.6, 5.3)]
    tr.feed_monocular(0.0, _shift(base, *shifts[0]), 0)
    ids0, uv0 = tr.get_last_obs()[0]
    assert ids0.shape[0] >= 60
    for k, (dx, dy) in enumerate(shifts[1:], start=1):
        tr.feed_monocular(0.1 * k, _shift(base, dx, dy), 0)
    ids, uv = tr.get_last_obs()[0]
    common, i0, i1 = np.intersect1d(ids0, ids, return_indices=True)
    assert common.size >= 0.8 * ids0.size
    err = uv[i1] - uv0[i0] - np.array(shifts[-1])
    inner = np.all((uv0[i0] > 20) & (uv0[i0] < [300, 220]), axis=1)  # away from the reflected border
    # CLAHE tiles are fixed in the image, so the equalized texture changes a little as it moves
    tol = 0.1 if method == "CLAHE" else 0.05
    assert np.median(np.linalg.norm(err[inner], axis=1)) < tol
    assert np.percentile(np.linalg.norm(err[inner], axis=1), 90) < 4 * tol
    # database received every frame of the surviving tracks
    feat = db.get_feature(int(common[0]))
    assert len(feat.timestamps[0]) == len(shifts)


def _top_ups_sliding(min_missing):
    """Frames with new ids while a texture slides 3 px per frame out of the image."""
    big = _texture(h=240, w=620, seed=3)
    opts = TrackerOptions(num_pts=60, grid_x=4, grid_y=3, fast_threshold=10, min_px_dist=10,
                          detect_min_missing=min_missing)
    tr = TrackKLT({0: _pinhole()}, opts)
    seen, top_ups = set(), 0
    for k in range(60):
        img = np.ascontiguousarray(big[:, 3 * k:3 * k + 320]).clip(0, 255).astype(np.uint8)
        tr.feed_monocular(0.05 * k, img, 0)
        ids = tr.get_last_obs()[0][0]
        if k and set(ids.tolist()) - seen:
            top_ups += 1
        elif k:
            # no detection: fewer than min(min_missing, 30) were missing (at least 1 with 0)
            assert ids.size > 60 - max(min(min_missing, 30), 1)
        seen |= set(ids.tolist())
    return top_ups


def test_klt_detect_min_missing():
    every, rare = _top_ups_sliding(0), _top_ups_sliding(20)
    assert every >= 15
    assert 1 <= rare <= every / 3


def _multiscale_texture(h, w, seed=0):
    """Value noise with 64, 24, 8 and 3 px cells: texture at every pyramid level."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for cell, amp in ((64, 1.0), (24, 0.6), (8, 0.4), (3, 0.25)):
        grid = rng.random((h // cell + 2, w // cell + 2)).astype(np.float32)
        img += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def test_klt_default_pyramid_follows_60px_frame_motion():
    """A 60 px image motion between two frames (fast rotation at 10 Hz: 0.13 rad on a 458 px
    focal) stays in the LK basin of the default pyramid (OpenVINS: 5 levels above the image):
    ~99 % of the tracks follow it to 0.5 px; with 3 levels ~20 % are lost or left behind (a
    track left behind passes the epipolar RANSAC of a mostly translational motion)."""
    H, W, shift, pad = 480, 752, 60, 100
    cam = make_camera("radtan", [458.0, 458.0, W / 2, H / 2], [0, 0, 0, 0], [W, H])
    followed = trackable = 0
    for seed in range(3):
        big = _multiscale_texture(H + 2 * pad, W + 2 * pad, seed)
        tr = TrackKLT({0: cam}, TrackerOptions())
        assert tr.pyr_levels == 5
        tr.feed(0.0, {0: big[pad:pad + H, pad:pad + W].copy()}, stereo=False)
        ids0, uv0, _ = (np.array(a) for a in tr.last_observations()[0])
        tr.feed(0.1, {0: big[pad:pad + H, pad - shift:pad - shift + W].copy()}, stereo=False)
        ids1, uv1, _ = (np.array(a) for a in tr.last_observations()[0])
        _, i0, i1 = np.intersect1d(ids0, ids1, return_indices=True)
        err = np.linalg.norm(uv1[i1] - uv0[i0] - [shift, 0.0], axis=1)
        followed += np.count_nonzero(err < 0.5)
        trackable += np.count_nonzero(uv0[:, 0] + shift < W - 8)
    assert trackable >= 300
    assert followed >= 0.93 * trackable


def test_klt_residual_and_forward_backward_gates_drop_occluded_tracks():
    """Frame 2 is frame 1 shifted by (1.5, -1) px with its right half covered by another
    texture (an occluder): LK still reports many of the covered tracks as found; the residual
    gate ``klt_max_err`` and the forward-backward gate ``klt_fb_px`` drop them and keep the
    visible ones. The epipolar RANSAC is switched off to see the gates alone (it catches
    random jumps like these, but not the ones along epipolar lines: docs/renderer.md)."""
    base = _texture(seed=3)
    img0 = base.clip(0, 255).astype(np.uint8)
    img1 = _shift(base, 1.5, -1.0)
    other = _shift(_texture(seed=4), 0.0, 0.0)
    img1[:, 180:] = other[:, 180:]
    out = {}
    for name, kw in (("off", {"klt_max_err": 0.0}), ("err", {"klt_max_err": 15.0}),
                     ("fb", {"klt_max_err": 0.0, "klt_fb_px": 0.5})):
        opts = TrackerOptions(num_pts=120, grid_x=4, grid_y=3, fast_threshold=10, min_px_dist=10,
                              histogram_method="NONE", **kw)
        tr = TrackKLT({0: _pinhole()}, opts)
        tr._ransac_inliers = lambda p0, p1, *a, **k: np.ones(p0.shape[0], dtype=bool)
        tr.feed_monocular(0.0, img0, 0)
        ids0, uv0 = tr.get_last_obs()[0]
        # the same tracker state, the occluded frame: which of the first frame's ids survive
        tracked_ids, tracked_uv, _ = tr._track_temporal(0, tr._pyramid(img1))
        start = dict(zip(ids0.tolist(), uv0))
        u_start = np.array([start[i][0] for i in tracked_ids.tolist()])
        err = tracked_uv - np.array([start[i] for i in tracked_ids.tolist()]) - [1.5, -1.0]
        visible0 = uv0[:, 0] < 165          # windows (15 px) fully left of the occluder
        covered0 = uv0[:, 0] > 195
        out[name] = dict(
            visible=np.count_nonzero(u_start < 165) / np.count_nonzero(visible0),
            covered=np.count_nonzero(u_start > 195) / np.count_nonzero(covered0),
            visible_err=np.abs(err[u_start < 165]).max() if np.any(u_start < 165) else np.inf)
    assert out["off"]["covered"] > 0.3          # the failure the gates are for
    for name in ("err", "fb"):
        assert out[name]["covered"] < 0.1, (name, out[name])
        assert out[name]["visible"] > 0.9 and out[name]["visible_err"] < 0.2, (name, out[name])


def test_klt_mono_rejects_bad_input():
    tr = TrackKLT({0: _pinhole()}, TrackerOptions(num_pts=50))
    img = _shift(_texture(), 0, 0)
    with pytest.raises(ValueError, match="320x240"):
        tr.feed_monocular(0.0, img[:200], 0)
    with pytest.raises(ValueError, match="uint8"):
        tr.feed_monocular(0.0, img.astype(np.float32), 0)
    with pytest.raises(KeyError, match="unknown camera"):
        tr.feed_monocular(0.0, img, 3)
    tr.feed_monocular(1.0, img, 0)
    with pytest.raises(ValueError, match="not after"):
        tr.feed_monocular(1.0, img, 0)
    with pytest.raises(ValueError, match="histogram_method"):
        TrackKLT({0: _pinhole()}, TrackerOptions(histogram_method="EQ"))
    with pytest.raises(ValueError, match="num_aruco"):
        TrackKLT({0: _pinhole()}, TrackerOptions(use_aruco=True, num_aruco=0))


def test_klt_mask_keeps_features_off_masked_region(tmp_path):
    mask = np.zeros((240, 320), np.uint8)
    mask[:, 200:] = 255
    path = tmp_path / "mask0.png"
    cv2.imwrite(str(path), mask)
    opts = TrackerOptions(num_pts=60, fast_threshold=10, use_mask=True, masks={0: str(path)})
    tr = TrackKLT({0: _pinhole()}, opts)
    base = _texture(seed=3)
    for k in range(3):
        tr.feed_monocular(0.1 * k, _shift(base, 15.0 * k, 0.0), 0)  # features drift into the mask
        _, uv = tr.get_last_obs()[0]
        assert uv.shape[0] > 20 and np.all(uv[:, 0] < 199.5)
    opts.masks = {0: str(tmp_path / "absent.png")}
    with pytest.raises(FileNotFoundError, match="absent.png"):
        TrackKLT({0: _pinhole()}, opts)


def test_make_tracker_picks_class():
    from openvins_py.track import TrackDescriptor
    assert isinstance(make_tracker({0: _pinhole()}, TrackerOptions(use_klt=True)), TrackKLT)
    assert isinstance(make_tracker({0: _pinhole()}, TrackerOptions(use_klt=False)), TrackDescriptor)


# ------------------------------------------------------------------------------ real data
@pytest.fixture(scope="module")
def euroc():
    if not (EUROC / "mav0").is_dir():
        pytest.skip(f"EuRoC snippet not found at {EUROC}")
    from openvins_py.datasets.euroc import EurocDataset
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")     # cam1/data.csv lists 4 images past the snippet
        ds = EurocDataset(EUROC)
    t, i0, i1 = ds.stereo_pairs(0, 1)
    frames = [(t[k] * 1e-9, ds.load_image(0, i0[k]), ds.load_image(1, i1[k])) for k in range(N_FRAMES)]
    cams = {c: ds.make_camera(c) for c in (0, 1)}
    return ds, cams, frames


def _global_shifts(frames, cam):
    """Whole-image shift of every frame w.r.t. the first (phase correlation): the reference
    for the small real motion of the 'static' platform (it reaches ~1 px)."""
    first = frames[0][1 + cam].astype(np.float64)
    win = cv2.createHanningWindow(first.shape[::-1], cv2.CV_64F)
    return np.array([cv2.phaseCorrelate(first, f[1 + cam].astype(np.float64), win)[0] for f in frames])


def _run(cls, cams, frames, stereo):
    tr = cls(cams, TrackerOptions(num_pts=NUM_PTS))
    per_frame = []
    for t, im0, im1 in frames:
        if stereo:
            tr.feed_stereo(t, im0, im1, 0, 1)
        else:
            tr.feed_monocular(t, im0, 0)
        per_frame.append(tr.get_last_obs_full())
    return tr, per_frame


@pytest.fixture(scope="module")
def klt_mono(euroc):
    return _run(TrackKLT, euroc[1], euroc[2], stereo=False)


@pytest.fixture(scope="module")
def klt_stereo(euroc):
    return _run(TrackKLT, euroc[1], euroc[2], stereo=True)


def _tracks(per_frame, cam):
    tracks = {}
    for k, obs in enumerate(per_frame):
        for fid, p in zip(obs[cam][0].tolist(), obs[cam][1]):
            tracks.setdefault(fid, []).append((k, p))
    return tracks


def _check_ids(per_frame):
    seen = np.zeros(0, np.int64)
    for obs in per_frame:
        for cam, (ids, uv, uvn) in obs.items():
            assert np.unique(ids).size == ids.size, "ids repeat within one camera frame"
            assert ids.dtype == np.int64 and uv.shape == (ids.size, 2) and uvn.shape == (ids.size, 2)
            assert np.isfinite(uv).all() and np.isfinite(uvn).all()
        ids = np.unique(np.concatenate([o[0] for o in obs.values()]))
        new = ids[~np.isin(ids, seen)]
        if seen.size and new.size:
            assert new.min() > seen.max()   # ids only grow: a new feature never reuses an id
        seen = np.union1d(seen, ids)


@pytest.mark.parametrize("which", ["klt_mono", "klt_stereo"])
def test_klt_real_counts_lengths_ids(which, request, euroc):
    tr, per_frame = request.getfixturevalue(which)
    _check_ids(per_frame)
    for obs in per_frame:
        for cam, (ids, _, _) in obs.items():
            assert 0.8 * NUM_PTS <= ids.size <= NUM_PTS
    tracks = _tracks(per_frame, 0)
    lengths = np.array([len(v) for v in tracks.values()])
    assert np.median(lengths) >= N_FRAMES - 2
    # most of the first frame's features survive all frames
    first = per_frame[0][0][0]
    assert np.mean([len(tracks[f]) == N_FRAMES for f in first.tolist()]) > 0.8


@pytest.mark.parametrize("which", ["klt_mono", "klt_stereo"])
def test_klt_real_static_positions(which, request, euroc):
    _, per_frame = request.getfixturevalue(which)
    frames = euroc[2]
    shift = _global_shifts(frames, 0)
    assert np.abs(shift).max() < 1.5   # the platform is (nearly) at rest
    full = [np.array([p for _, p in v]) for v in _tracks(per_frame, 0).values() if len(v) == N_FRAMES]
    A = np.array(full) - np.array(full)[:, :1]           # displacement from the first frame
    raw = np.linalg.norm(A, axis=2).max(axis=1)
    res = np.linalg.norm(A - shift[None], axis=2).max(axis=1)
    assert np.mean(raw < 1.5) > 0.9
    assert np.mean(res < 1.0) > 0.95 and np.median(res) < 0.5


def _epipolar_px(ds, cams, obs):
    """Distance [px] of right points to the calibrated epipolar lines of their left partners."""
    T = np.linalg.inv(ds.cameras[1].T_BS) @ ds.cameras[0].T_BS   # cam0 -> cam1
    t = T[:3, 3]
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ T[:3, :3]
    _, i0, i1 = np.intersect1d(obs[0][0], obs[1][0], return_indices=True)
    x0 = np.c_[obs[0][2][i0], np.ones(i0.size)]
    x1 = np.c_[obs[1][2][i1], np.ones(i1.size)]
    lines = x0 @ E.T
    return np.abs((x1 * lines).sum(1)) / np.linalg.norm(lines[:, :2], axis=1) * cams[1].fx


def test_klt_real_stereo_matches(klt_stereo, euroc):
    ds, cams, _ = euroc
    _, per_frame = klt_stereo
    errs = []
    for obs in per_frame:
        common = np.intersect1d(obs[0][0], obs[1][0])
        assert common.size >= 0.55 * obs[0][0].size
        errs.append(_epipolar_px(ds, cams, obs))
    errs = np.concatenate(errs)
    assert np.mean(errs < 2.0) > 0.95   # against the calibrated extrinsics (independent)
    assert np.median(errs) < 0.5


def test_klt_real_deterministic(euroc, klt_stereo):
    _, per_frame = _run(TrackKLT, euroc[1], euroc[2][:5], stereo=True)
    for a, b in zip(per_frame, klt_stereo[1][:5]):
        for cam in (0, 1):
            np.testing.assert_array_equal(a[cam][0], b[cam][0])
            np.testing.assert_array_equal(a[cam][1], b[cam][1])


def test_klt_stereo_parallel_temporal_equals_serial(euroc, klt_stereo):
    # With OpenCV threads (the fixture: 4) the two cameras' temporal tracking runs in two
    # threads; with one OpenCV thread it runs serially. The results must be the same arrays.
    before = cv2.getNumThreads()
    tr = TrackKLT(euroc[1], TrackerOptions(num_pts=NUM_PTS, num_opencv_threads=1))
    try:
        for (t, im0, im1), ref in zip(euroc[2][:12], klt_stereo[1][:12]):
            tr.feed_stereo(t, im0, im1, 0, 1)
            obs = tr.get_last_obs_full()
            for cam in (0, 1):
                for a, b in zip(obs[cam], ref[cam]):
                    np.testing.assert_array_equal(a, b)
    finally:
        cv2.setNumThreads(before)
    assert klt_stereo[0]._worker is not None and tr._worker is None


def test_feed_dict_mono_cameras_share_id_counter():
    cams = {0: _pinhole(), 2: _pinhole()}
    tr = TrackKLT(cams, TrackerOptions(num_pts=40, fast_threshold=10))
    a, b = _shift(_texture(seed=5), 0, 0), _shift(_texture(seed=6), 0, 0)
    tr.feed_monocular(0.0, a, 0)
    tr.feed_monocular(0.0, b, 2)
    ids0 = tr.get_last_obs()
    assert set(ids0) == {2}            # last call only
    assert tr.camera_state(0).ids.max() < ids0[2][0].min()   # one counter, ids never shared
    tr.feed(0.1, {0: a})
    assert set(tr.get_last_obs()) == {0}
    tr.feed(0.2, {0: a, 2: b})         # two cameras: stereo (0 left, 2 right)
    obs = tr.get_last_obs()
    assert set(obs) == {0, 2}
