"""KLT anchor refinement (``track_anchor_px``): the affine-photometric alignment of a track's
first-frame patch against OpenCV-warped images of known motion, its bounded drift on a rotating
and zooming sequence, and the drop of occluded tracks."""
import cv2
import numpy as np

from openvins_py.cam import make_camera
from openvins_py.track import TrackerOptions, TrackKLT, make_tracker
from openvins_py.track.anchor_kernels import align_affine, extract_templates
from openvins_py.track.klt_anchor import AnchorRefiner

W, H = 320, 240


def _texture(seed=0, blur=2.0):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (H, W)), (0, 0), blur)
    return (img - img.min()) / (img.max() - img.min()) * 255


def _warp(img, M, gain=1.0, bias=0.0):
    """``img`` moved by the 2x3 affine ``M`` (a point x of ``img`` appears at M [x, 1]), cubic
    interpolation by OpenCV (the reference the kernel is checked against)."""
    out = cv2.warpAffine(img, M, (W, H), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    return (gain * out + bias).clip(0, 255).astype(np.uint8)


def _motion(k, rot_deg=2.0, zoom=0.01, shift=(1.7, -0.9)):
    """Affine of frame k: rotation and zoom about the image centre and a shift, per frame."""
    a = np.radians(rot_deg * k)
    s = 1.0 + zoom * k
    c = np.array([W / 2, H / 2])
    A = s * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    t = c - A @ c + k * np.asarray(shift)
    return np.column_stack([A, t])


def _pinhole():
    return make_camera("radtan", [300.0, 300.0, W / 2, H / 2], [0, 0, 0, 0], [W, H])


def test_align_affine_recovers_opencv_affine_motion_and_gain():
    base = _texture(seed=1)
    img0 = base.clip(0, 255).astype(np.uint8)
    M = _motion(4)                                  # 8 deg, 4 % zoom, (6.8, -3.6) px
    img1 = _warp(base, M, gain=0.85, bias=12.0)
    rng = np.random.default_rng(5)
    uv0 = rng.uniform([60, 60], [W - 60, H - 60], (40, 2))
    truth = uv0 @ M[:, :2].T + M[:, 2]
    half = 7
    tmpl = extract_templates(img0, uv0, half)
    start = truth + rng.uniform(-0.8, 0.8, truth.shape)      # a KLT result off by < 1 px
    imf = img1.astype(np.float32)
    gx = cv2.Scharr(imf, cv2.CV_32F, 1, 0, scale=1 / 32)
    gy = cv2.Scharr(imf, cv2.CV_32F, 0, 1, scale=1 / 32)
    uv, aff, res, status = align_affine(imf, gx, gy, tmpl, half, start, np.zeros((40, 4)), 30, 0.005)
    assert np.all(status == 0)
    err = np.linalg.norm(uv - truth, axis=1)
    # Texture blurred with sigma 2 px, 8-bit quantization and bilinear sampling in the kernel
    # against cubic in the warp: a few hundredths of a pixel; translation-only LK is off by
    # tenths here (8 deg rotation of a 15 px window).
    assert np.median(err) < 0.05 and err.max() < 0.2, (np.median(err), err.max())
    A = M[:, :2] - np.eye(2)
    assert np.median(np.abs(aff - A.ravel()), axis=0).max() < 0.02
    assert np.median(res) < 3.0


def _track_sequence(anchor_px, frames=11, **kw):
    base = _texture(seed=2)
    opts = TrackerOptions(num_pts=100, grid_x=4, grid_y=3, fast_threshold=10, min_px_dist=12,
                          histogram_method="NONE", track_anchor_px=anchor_px, **kw)
    tr = TrackKLT({0: _pinhole()}, opts)
    start = None
    for k in range(frames):
        tr.feed_monocular(0.1 * k, _warp(base, _motion(k, rot_deg=1.5, zoom=0.008)), 0)
        ids, uv = tr.get_last_obs()[0]
        if start is None:
            start = dict(zip(ids.tolist(), uv))
    M = _motion(frames - 1, rot_deg=1.5, zoom=0.008)
    # points of the first frame back in the base image, then to the last frame
    M0 = _motion(0)
    keep = [j for j, i in enumerate(ids.tolist()) if i in start]
    p0 = np.array([start[i] for i in ids[keep].tolist()]) - M0[:, 2]
    truth = p0 @ M[:, :2].T + M[:, 2]
    inner = np.all((truth > 25) & (truth < [W - 25, H - 25]), axis=1)   # off the reflected border
    return np.linalg.norm(uv[keep] - truth, axis=1)[inner], len(start)


def test_anchor_refinement_bounds_the_drift_of_rotating_zooming_tracks():
    """10 frames of 1.5 deg rotation and 0.8 % zoom per frame: frame-to-frame KLT accumulates
    its per-step error; refined against the first patch the tracks stay at the first frame's
    surface point."""
    e_off, n = _track_sequence(0.0)
    e_on, _ = _track_sequence(2.0)
    assert e_on.size >= 0.45 * n and e_off.size >= 0.45 * n     # the rest left the image
    assert np.median(e_on) < 0.05, np.median(e_on)
    assert np.median(e_on) < 0.5 * np.median(e_off), (np.median(e_on), np.median(e_off))


def test_anchor_refinement_drops_occluded_tracks_keeps_visible():
    """Frame 1 is frame 0 shifted with its right part covered by another texture: with the
    residual gate of KLT and RANSAC off, LK keeps many covered tracks; the anchor alignment's
    residual gate drops them, the visible ones stay (and on the shift)."""
    base = _texture(seed=3)
    img0 = base.clip(0, 255).astype(np.uint8)
    M = np.array([[1.0, 0.0, 1.5], [0.0, 1.0, -1.0]])
    img1 = _warp(base, M)
    img1[:, 180:] = _warp(_texture(seed=4), np.array([[1.0, 0, 0], [0, 1.0, 0]]))[:, 180:]
    out = {}
    for name, kw in (("off", {}), ("anchor", {"track_anchor_px": 1.0, "track_anchor_max_err": 15.0})):
        opts = TrackerOptions(num_pts=120, grid_x=4, grid_y=3, fast_threshold=10, min_px_dist=10,
                              histogram_method="NONE", klt_max_err=0.0, **kw)
        tr = TrackKLT({0: _pinhole()}, opts)
        tr._ransac_inliers = lambda p0, p1, *a, **k: np.ones(p0.shape[0], dtype=bool)
        tr.feed_monocular(0.0, img0, 0)
        ids0, uv0 = tr.get_last_obs()[0]
        tr.feed_monocular(0.1, img1, 0)
        ids1, uv1 = tr.get_last_obs()[0]
        start = dict(zip(ids0.tolist(), uv0))
        surv = [j for j, i in enumerate(ids1.tolist()) if i in start]
        u0 = np.array([start[i][0] for i in ids1[surv].tolist()])
        err = uv1[surv] - np.array([start[i] for i in ids1[surv].tolist()]) - [1.5, -1.0]
        vis = u0 < 165
        out[name] = dict(visible=vis.sum() / np.count_nonzero(uv0[:, 0] < 165),
                         covered=np.count_nonzero(u0 > 195) / np.count_nonzero(uv0[:, 0] > 195),
                         visible_err=np.abs(err[vis]).max())
    assert out["off"]["covered"] > 0.3, out            # the failure the gate is for
    assert out["anchor"]["covered"] < 0.1, out
    assert out["anchor"]["visible"] > 0.9 and out["anchor"]["visible_err"] < 0.1, out


def test_anchor_refiner_tables_follow_the_live_tracks():
    img = _texture(seed=6).clip(0, 255).astype(np.uint8)
    ref = AnchorRefiner(half=5, max_px=1.0)
    ref.register(0, img, np.array([7, 3, 9]), np.array([[50.0, 60], [2.0, 2.0], [100, 100]]))
    ids, tmpl, _ = ref._cams[0]
    assert ids.tolist() == [3, 7, 9]
    assert not np.isfinite(tmpl[0, 0]) and np.isfinite(tmpl[1:, 0]).all()   # id 3: patch off the image
    uv, keep = ref.refine(0, img, np.array([9, 3, 11]), np.array([[100.3, 99.8], [2.0, 2.0], [10, 10]]))
    assert keep.tolist() == [True, True, True]         # 3 and 11 have no usable template: kept as they are
    assert np.allclose(uv[0], [100, 100], atol=0.05) and np.allclose(uv[1:], [[2, 2], [10, 10]])
    ref.register(0, img, np.array([9, 11]), uv[[0, 2]])
    assert ref._cams[0][0].tolist() == [9, 11]


def test_anchor_refinement_of_orb_matches():
    """ORB (``use_klt: false``) re-detects its corners every frame; with ``track_anchor_px`` the
    matched corners are moved to where their first-frame patch aligns: on a rotating, zooming
    texture the surviving tracks follow their first surface point more closely."""
    base = _texture(seed=7, blur=1.5)
    errs = {}
    for a in (0.0, 2.0):
        opts = TrackerOptions(use_klt=False, num_pts=150, grid_x=4, grid_y=3, fast_threshold=10,
                              min_px_dist=8, histogram_method="NONE", track_anchor_px=a)
        tr = make_tracker({0: _pinhole()}, opts)
        first, e = {}, []
        for k in range(6):
            M = _motion(k, rot_deg=1.0, zoom=0.005, shift=(1.3, 0.6))
            tr.feed_monocular(0.1 * k, _warp(base, M), 0)
            ids, uv = tr.get_last_obs()[0]
            for i, p in zip(ids.tolist(), uv):
                if i not in first:
                    first[i] = (k, p)
                    continue
                k0, p0 = first[i]
                M0 = _motion(k0, rot_deg=1.0, zoom=0.005, shift=(1.3, 0.6))
                x = np.linalg.solve(M0[:, :2], p0 - M0[:, 2])       # the point in the base image
                if np.all((p > 25) & (p < [W - 25, H - 25])):
                    e.append(np.linalg.norm(M[:, :2] @ x + M[:, 2] - p))
        errs[a] = np.array(e)
    assert errs[2.0].size >= 100 and errs[0.0].size >= 100, (errs[2.0].size, errs[0.0].size)
    assert np.median(errs[2.0]) < 0.05, np.median(errs[2.0])
    assert np.median(errs[2.0]) < 0.5 * np.median(errs[0.0]), (np.median(errs[2.0]), np.median(errs[0.0]))


def test_anchor_refinement_stereo_runs_and_keeps_stereo_links():
    """Stereo KLT and ORB with the refinement on: tracks are refined in both cameras and the
    right camera keeps stereo-linked (left) ids."""
    base = _texture(seed=8)
    for use_klt in (True, False):
        tr = make_tracker({0: _pinhole(), 1: _pinhole()},
                          TrackerOptions(use_klt=use_klt, num_pts=100, grid_x=4, grid_y=3, fast_threshold=10,
                                         min_px_dist=10, histogram_method="NONE", track_anchor_px=2.0))
        for k in range(4):
            sh = np.array([[1.0, 0, 1.1 * k], [0, 1.0, 0.4 * k]])
            right = sh.copy()
            right[0, 2] -= 6.0                                      # constant disparity
            tr.feed(0.1 * k, {0: _warp(base, sh), 1: _warp(base, right)})
        obs = tr.last_observations()
        ids0, ids1 = np.asarray(obs[0][0]), np.asarray(obs[1][0])
        linked = np.isin(ids1, ids0)
        assert linked.sum() >= 20, (use_klt, linked.sum())
        assert tr._anchor.stats["refined"] > 0, use_klt


def test_template_sampling_and_solver_against_opencv_and_numpy():
    """``extract_templates`` against ``cv2.getRectSubPix`` (bilinear patch at a sub-pixel centre,
    float input: no rounding); ``_solve`` against ``np.linalg.solve`` on well-conditioned systems
    (condition < 1e3: 1e-9 relative is far above the rounding)."""
    from openvins_py.track.anchor_kernels import _solve
    img = _texture(seed=9).astype(np.float32)
    rng = np.random.default_rng(11)
    uv = rng.uniform(20, [W - 20, H - 20], (10, 2))
    half = 7
    ours = extract_templates(img, uv, half)
    for i, (u, v) in enumerate(uv):
        ref = cv2.getRectSubPix(img, (2 * half + 1, 2 * half + 1), (float(u), float(v)))
        assert np.allclose(ours[i], ref.ravel(), atol=1e-2)       # float32 interpolation weights
    for _ in range(5):
        A = rng.standard_normal((8, 8))
        Hm = A @ A.T + 8 * np.eye(8)
        g = rng.standard_normal(8)
        x = _solve(Hm.copy(), g.copy(), 8)
        assert np.allclose(x, np.linalg.solve(Hm, g), rtol=1e-9, atol=1e-12)
