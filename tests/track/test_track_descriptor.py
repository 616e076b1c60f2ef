"""TrackDescriptor: Hamming k-NN kernel vs OpenCV, robust matching, real EuRoC tracking."""
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from openvins_py.cam import make_camera
from openvins_py.track import TrackDescriptor, TrackerOptions, knn_ratio_mutual_matches
from openvins_py.track import kernels as K

EUROC = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "euroc_micro"
N_FRAMES = 30


def test_hamming_knn2_matches_bfmatcher():
    rng = np.random.default_rng(0)
    d0 = rng.integers(0, 256, (57, 32), dtype=np.uint8)
    d1 = rng.integers(0, 256, (83, 32), dtype=np.uint8)
    d1[:20] = d0[:20] ^ (rng.random((20, 32)) < 0.05).astype(np.uint8)  # near copies
    idx, dist = K.hamming_knn2(d0.view(np.uint64), d1.view(np.uint64))
    ref = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(d0, d1, k=2)
    ref_dist = np.array([[m.distance for m in r] for r in ref])
    np.testing.assert_array_equal(dist, ref_dist)
    # indices agree where distances are not tied
    untied = ref_dist[:, 0] < ref_dist[:, 1]
    np.testing.assert_array_equal(idx[untied, 0], [r[0].trainIdx for r, u in zip(ref, untied) if u])
    # explicit popcount reference
    bits = np.unpackbits(d0[:, None, :] ^ d1[None, :, :], axis=2).sum(axis=2)
    np.testing.assert_array_equal(dist[:, 0], bits.min(axis=1))
    # one candidate only: no second neighbour
    idx1, dist1 = K.hamming_knn2(d0.view(np.uint64), d1[:1].view(np.uint64))
    assert np.all(idx1[:, 1] == -1) and np.all(dist1[:, 1] == 257)


def test_ratio_mutual_matches_reference():
    rng = np.random.default_rng(1)
    d0 = rng.integers(0, 256, (40, 32), dtype=np.uint8)
    d1 = np.concatenate([d0[:25] ^ (rng.random((25, 32)) < 0.03).astype(np.uint8),
                         rng.integers(0, 256, (30, 32), dtype=np.uint8)])
    d1[30] = d1[3]   # an ambiguous twin: fails the ratio test from d0[3]'s side
    i0, i1 = knn_ratio_mutual_matches(d0, d1, 0.7)
    bits = np.unpackbits(d0[:, None, :] ^ d1[None, :, :], axis=2).sum(axis=2).astype(float)

    def ratio_best(D):
        s = np.sort(D, axis=1)
        return np.argmin(D, axis=1), s[:, 0] < 0.7 * s[:, 1]
    b01, ok01 = ratio_best(bits)
    b10, ok10 = ratio_best(bits.T)
    ref = [(i, b01[i]) for i in range(40) if ok01[i] and ok10[b01[i]] and b10[b01[i]] == i]
    assert sorted(zip(i0.tolist(), i1.tolist())) == sorted(ref)
    assert 3 not in i0.tolist()
    assert len(ref) >= 20


def test_descriptor_tracks_synthetic_shift():
    rng = np.random.default_rng(2)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (240, 320)), (0, 0), 1.5)
    img = ((img - img.min()) / np.ptp(img) * 255).astype(np.uint8)
    cam = make_camera("radtan", [300.0, 300.0, 160, 120], [0, 0, 0, 0], [320, 240])
    tr = TrackDescriptor({0: cam}, TrackerOptions(num_pts=100, fast_threshold=10, grid_x=4, grid_y=3))
    tr.feed_monocular(0.0, img, 0)
    ids0, uv0 = tr.get_last_obs()[0]
    shifted = np.roll(img, (3, 5), axis=(0, 1))     # integer shift: the same corners re-appear
    tr.feed_monocular(0.1, shifted, 0)
    ids1, uv1 = tr.get_last_obs()[0]
    common, a, b = np.intersect1d(ids0, ids1, return_indices=True)
    assert common.size >= 0.5 * ids0.size
    err = uv1[b] - uv0[a] - [5.0, 3.0]
    assert np.mean(np.linalg.norm(err, axis=1) < 0.5) > 0.9   # inherited ids are the right points


@pytest.fixture(scope="module")
def euroc_run():
    if not (EUROC / "mav0").is_dir():
        pytest.skip(f"EuRoC snippet not found at {EUROC}")
    from openvins_py.datasets.euroc import EurocDataset
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = EurocDataset(EUROC)
    cams = {c: ds.make_camera(c) for c in (0, 1)}
    t, i0, i1 = ds.stereo_pairs()
    out = {}
    for stereo in (False, True):
        tr = TrackDescriptor(cams, TrackerOptions(num_pts=200, use_klt=False))
        frames = []
        for k in range(N_FRAMES):
            im0 = ds.load_image(0, i0[k])
            if stereo:
                tr.feed_stereo(t[k] * 1e-9, im0, ds.load_image(1, i1[k]), 0, 1)
            else:
                tr.feed_monocular(t[k] * 1e-9, im0, 0)
            frames.append(tr.get_last_obs_full())
        out[stereo] = frames
    return ds, cams, out


@pytest.mark.parametrize("stereo", [False, True])
def test_descriptor_real_tracks(euroc_run, stereo):
    _, _, out = euroc_run
    frames = out[stereo]
    lengths = {}
    for k, obs in enumerate(frames):
        for cam, (ids, uv, uvn) in obs.items():
            assert np.unique(ids).size == ids.size
            assert ids.size >= 100 and np.isfinite(uvn).all()
        for fid in obs[0][0].tolist():
            lengths[fid] = lengths.get(fid, 0) + 1
    # Fresh FAST detections on a jittering image repeat only partly (~60% within 1 px), so
    # about half of a frame's features continue from the previous one, some for all frames.
    kept = [np.isin(frames[k][0][0], frames[k - 1][0][0]).mean() for k in range(1, N_FRAMES)]
    assert np.mean(kept) > 0.45 and min(kept) > 0.35
    long_tracks = sum(v >= N_FRAMES - 2 for v in lengths.values())
    assert long_tracks >= 10
    # static scene: a continued feature stays where it was (within the ~1 px platform jitter)
    for k in range(1, N_FRAMES):
        a, b = frames[k - 1][0], frames[k][0]
        _, i, j = np.intersect1d(a[0], b[0], return_indices=True)
        assert np.mean(np.linalg.norm(a[1][i] - b[1][j], axis=1) < 2.0) > 0.95


def test_descriptor_real_stereo_epipolar(euroc_run):
    ds, cams, out = euroc_run
    T = np.linalg.inv(ds.cameras[1].T_BS) @ ds.cameras[0].T_BS
    t = T[:3, 3]
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ T[:3, :3]
    errs = []
    for obs in out[True]:
        _, i0, i1 = np.intersect1d(obs[0][0], obs[1][0], return_indices=True)
        assert i0.size >= 0.25 * obs[0][0].size
        x0 = np.c_[obs[0][2][i0], np.ones(i0.size)]
        x1 = np.c_[obs[1][2][i1], np.ones(i1.size)]
        lines = x0 @ E.T
        errs.append(np.abs((x1 * lines).sum(1)) / np.linalg.norm(lines[:, :2], axis=1) * cams[1].fx)
    errs = np.concatenate(errs)
    assert np.mean(errs < 2.0) > 0.95 and np.median(errs) < 0.6


# ------------------------------------------------------------------------------ rendered motion
def _rendered_sequence(duration):
    """``duration`` s of the rendered handheld walk, cam0 of the EuRoC config (752x480, 10 Hz,
    seed 0): ``(camera model, renderer, camera times, IMU times, images)``."""
    from openvins_py.runs.simulation_run import build_simulation
    from openvins_py.sim.render import Renderer
    repo = Path(__file__).resolve().parents[2]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, sim = build_simulation(repo / "configs" / "euroc_mav" / "estimator_config.yaml",
                                  repo / "data" / "trajectories" / "handheld_walk.txt", 0, duration,
                                  {"max_cameras": 1})
    rend = Renderer(sim)
    t_imu = sim.cam_times + sim.true_calib_dt
    c = sim.true_cameras[0]
    cam = make_camera(c.model, c.intrinsics, c.distortion, c.resolution)
    return cam, rend, sim.cam_times, t_imu, [rend.image(0, t) for t in t_imu]


def _track_stats(frames, rend, t_imu, after):
    """Median track length over observations (the length of the track an observation belongs
    to) and the errors of tracks ``after`` frames after their first observation against the
    true projection of the surface point seen there (the renderer's depth)."""
    count, first = {}, {}
    for k, (ids, uv) in enumerate(frames):
        for i, u in zip(ids.tolist(), uv):
            count[i] = count.get(i, 0) + 1
            first.setdefault(i, (k, u))
    L = np.array(list(count.values()))
    errs = []
    for k in range(len(frames) - after):
        later = dict(zip(frames[k + after][0].tolist(), frames[k + after][1]))
        born = [(i, u) for i, (k0, u) in first.items() if k0 == k and i in later]
        if born:
            p = rend.surface_points(0, t_imu[k], np.array([u for _, u in born]))
            e = np.linalg.norm(rend.project(0, t_imu[k + after], p) - [later[i] for i, _ in born], axis=1)
            errs.extend(e[np.isfinite(e)].tolist())
    return float(np.median(np.repeat(L, L))), len(L), np.array(errs)


def test_descriptor_tracks_persist_and_follow_a_rendered_motion():
    """2 s of a rendered walk (features move ~5-20 px per frame): with the default pool
    (``desc_pool_factor`` 3) a typical observation belongs to a track of >= 5 frames, twice
    the OpenVINS scheme's (a fresh num_pts detection per frame keeps only ~60 % of the corners:
    FAST's own frame-to-frame repeatability), with fewer tracks, and the tracks follow the true
    motion to a fraction of a pixel 5 frames on."""
    cam, rend, t_cam, t_imu, images = _rendered_sequence(2.0)
    stats = {}
    for factor in (1, 3):
        tr = TrackDescriptor({0: cam}, TrackerOptions(num_pts=200, use_klt=False, desc_pool_factor=factor))
        frames = []
        for t, img in zip(t_cam, images):
            tr.feed_monocular(t, img, 0)
            ids, uv = tr.get_last_obs()[0]
            assert np.unique(ids).size == ids.size and ids.size >= 150
            frames.append((ids, uv))
        stats[factor] = _track_stats(frames, rend, t_imu, 5)
    (len1, n1, _), (len3, n3, err3) = stats[1], stats[3]
    assert len3 >= 5 and len3 >= 1.5 * len1
    assert n3 < 0.85 * n1                       # fewer, longer tracks
    assert err3.size >= 100
    # ORB corners are re-detected at integer FAST maxima + sub-pixel refinement: ~0.3 px
    assert np.median(err3) < 0.5 and np.mean(err3 < 2.0) > 0.9
