"""Grid FAST extraction and the spaced-selection kernel against brute-force references."""
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from openvins_py.track import kernels as K
from openvins_py.track.grid import detect_grid_features, refine_subpixel, select_spaced

EUROC_CAM0 = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "euroc_micro" / "mav0" / "cam0"


def _reference_select(existing, cand, order, w, h, gx, gy, budget, max_new, min_dist, dedupe,
                      passes=(True, False)):
    """Plain-Python greedy selection with O(N^2) distance checks (same rules as the kernel);
    ``passes``: the cell-budget flag of each pass."""
    kept = []
    counts = np.zeros(gx * gy, int)

    def cell(u, v):
        return min(max(int(v * gy / h), 0), gy - 1) * gx + min(max(int(u * gx / w), 0), gx - 1)

    def inside(u, v):
        return 0 <= u <= w - 1 and 0 <= v <= h - 1

    def close(u, v, d):
        return d > 0 and any((u - a) ** 2 + (v - b) ** 2 < d * d for a, b in kept)

    keep = np.zeros(len(existing), bool)
    for i, (u, v) in enumerate(existing):
        if inside(u, v) and not close(u, v, dedupe):
            kept.append((u, v))
            keep[i] = True
            counts[cell(u, v)] += 1
    accept = np.zeros(len(cand), bool)
    n_new = 0
    for use_budget in passes:
        for j in order:
            if n_new >= max_new:
                break
            u, v = cand[j]
            if accept[j] or not inside(u, v):
                continue
            if use_budget and counts[cell(u, v)] >= budget:
                continue
            if close(u, v, min_dist):
                continue
            kept.append((u, v))
            accept[j] = True
            counts[cell(u, v)] += 1
            n_new += 1
    return keep, accept


@pytest.mark.parametrize("seed, min_dist", [(0, 10.0), (1, 7.5), (2, 0.0), (3, 25.0)])
def test_select_kernel_matches_bruteforce(seed, min_dist):
    rng = np.random.default_rng(seed)
    w, h = 320.0, 240.0
    existing = rng.uniform([-5, -5], [w + 5, h + 5], size=(60, 2))
    existing[5] = existing[4] + 1.0  # a converged pair: the later one goes
    # clustered candidates stress the cell budget
    cand = np.concatenate([rng.uniform([0, 0], [w, h], size=(300, 2)),
                           rng.normal([50, 50], 8.0, size=(200, 2))])
    order = rng.permutation(cand.shape[0]).astype(np.int64)
    args = (w, h, 4, 3, 6, 120, min_dist, 0.5 * min_dist)
    keep, accept = K.select_spaced_features(existing, cand, order, *args)
    keep_ref, accept_ref = _reference_select(existing, cand, order, *args)
    np.testing.assert_array_equal(keep, keep_ref)
    np.testing.assert_array_equal(accept, accept_ref)
    if min_dist > 0:
        pts = np.concatenate([existing[keep], cand[accept]])
        d = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(len(pts)) * 1e9
        # new points keep min_dist from everything; existing ones only dedupe_dist
        n_old = keep.sum()
        assert d[n_old:].min() >= min_dist
        assert not keep[5]


def test_select_spaced_budget_spreads_features():
    # Strong corners all in one corner of the image, weak ones everywhere else: the cell
    # budget must still give every cell its share.
    rng = np.random.default_rng(4)
    w, h = 500, 400
    strong = rng.uniform([0, 0], [100, 80], size=(400, 2))
    weak = rng.uniform([0, 0], [w, h], size=(2000, 2))
    cand = np.concatenate([strong, weak])
    resp = np.concatenate([np.full(400, 100.0), np.full(2000, 10.0)])
    keep, accept = select_spaced(np.zeros((0, 2)), cand, resp, w, h, 100, 5, 5, 5)
    sel = cand[accept]
    assert sel.shape[0] == 100
    cells = (np.minimum(sel[:, 1] * 5 // h, 4) * 5 + np.minimum(sel[:, 0] * 5 // w, 4)).astype(int)
    counts = np.bincount(cells, minlength=25)
    assert counts.max() == 4 and counts.min() == 4   # ceil(100 / 25)


def test_select_spaced_second_pass_fills_textureless_cells():
    # Only the left half has corners: the budget pass gives 13 cells x 4; the second pass fills
    # the rest of the quota from the textured half.
    rng = np.random.default_rng(5)
    cand = rng.uniform([0, 0], [250, 400], size=(3000, 2))
    keep, accept = select_spaced(np.zeros((0, 2)), cand, rng.random(3000), 500, 400, 100, 5, 5, 5)
    assert accept.sum() == 100


def _corner_image(h=240, w=320, seed=0):
    """Black image with white squares at known positions (sub-pixel corners)."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.uint8)
    corners = []
    for y in range(20, h - 40, 40):
        for x in range(20, w - 40, 40):
            x0, y0 = x + rng.integers(0, 10), y + rng.integers(0, 10)
            img[y0:y0 + 20, x0:x0 + 20] = 220
            corners.append((x0, y0))
    img = cv2.GaussianBlur(img, (5, 5), 1.0)
    return img, np.array(corners, float)


def test_detect_grid_features_properties():
    img, _ = _corner_image()
    uv, keep = detect_grid_features(img, 60, 4, 3, 20, 10)
    assert keep.shape == (0,)
    assert 30 <= uv.shape[0] <= 60
    d = np.linalg.norm(uv[:, None] - uv[None], axis=2) + np.eye(len(uv)) * 1e9
    assert d.min() >= 10 - 1.0   # sub-pixel refinement may move a corner by < 1 px
    # existing points count against the quota and are not duplicated
    uv2, keep2 = detect_grid_features(img, 60, 4, 3, 20, 10, existing_uv=uv[:20])
    assert keep2.all() and uv2.shape[0] + 20 <= 60
    d2 = np.linalg.norm(uv2[:, None] - uv[None, :20], axis=2)
    assert d2.min() >= 9.0
    # a full set needs no detection
    uv3, keep3 = detect_grid_features(img, 20, 4, 3, 20, 10, existing_uv=uv[:20])
    assert uv3.shape[0] == 0 and keep3.all()


def test_detect_grid_features_mask():
    img, _ = _corner_image()
    mask = np.zeros_like(img)
    mask[:, :160] = 255          # > 127: excluded (OpenVINS convention)
    existing = np.array([[50.0, 50.0], [200.0, 100.0]])
    uv, keep = detect_grid_features(img, 80, 4, 3, 20, 10, existing_uv=existing, mask=mask)
    assert uv.shape[0] > 5
    assert np.all(uv[:, 0] >= 160 - 3)
    np.testing.assert_array_equal(keep, [False, True])


def test_refine_subpixel_recovers_true_corner():
    # Anti-aliased square with its corner at a known sub-pixel location, rendered 8x super-sampled.
    s = 8
    big = np.zeros((80 * s, 80 * s), np.float64)
    cx, cy = 30.37, 41.62
    big[int(round(cy * s)):, int(round(cx * s)):] = 200.0
    img = cv2.resize(big, (80, 80), interpolation=cv2.INTER_AREA).astype(np.uint8)
    # pixel centres are integers: the edge sits at (c*s)/s - 0.5 in pixel coordinates
    truth = np.array([[round(cx * s) / s - 0.5, round(cy * s) / s - 0.5]])
    start = np.round(truth) + [[1.0, -1.0]]
    refined = refine_subpixel(img, start)
    assert np.abs(refined - truth).max() < 0.25 < np.abs(start - truth).max()


def test_detect_rejects_bad_image():
    with pytest.raises(ValueError, match="uint8"):
        detect_grid_features(np.zeros((10, 10)), 10, 2, 2, 20, 5)
    with pytest.raises(ValueError, match="mask shape"):
        detect_grid_features(np.zeros((10, 10), np.uint8), 10, 2, 2, 20, 5, mask=np.zeros((5, 5), np.uint8))


def _fast_test_images():
    rng = np.random.default_rng(7)
    noise = rng.integers(0, 256, (90, 120)).astype(np.uint8)
    smooth = cv2.GaussianBlur(noise, (7, 7), 2.0)
    smooth = cv2.normalize(smooth, None, 0, 255, cv2.NORM_MINMAX)
    imgs = [noise, smooth, _corner_image()[0], np.full((40, 40), 128, np.uint8)]
    if (EUROC_CAM0 / "data.csv").is_file():
        names = [ln.split(",")[1].strip() for ln in (EUROC_CAM0 / "data.csv").read_text().splitlines()
                 if ln and not ln.startswith("#")]
        imgs.append(cv2.equalizeHist(cv2.imread(str(EUROC_CAM0 / "data" / names[0]), cv2.IMREAD_GRAYSCALE)))
    return imgs


@pytest.mark.parametrize("threshold", [1, 10, 20, 60])
def test_fast_responses_equal_opencv_keypoint_responses(threshold):
    # OpenCV's KeyPoint.response is the reference; the kernel must give the same integers.
    for img in _fast_test_images():
        kps = cv2.FastFeatureDetector_create(threshold, True).detect(img)
        uv = np.array([kp.pt for kp in kps], dtype=np.float64).reshape(-1, 2)
        ref = np.array([kp.response for kp in kps])
        got = K.fast_responses(img, uv)
        assert got.dtype == np.int16
        np.testing.assert_array_equal(got.astype(np.float64), ref)


def test_fast_corners_order_and_values_match_opencv():
    from openvins_py.track.grid import _fast_corners
    for img in _fast_test_images():
        mask = np.zeros_like(img)
        mask[:, : img.shape[1] // 3] = 255
        for m in (None, mask):
            kps = cv2.FastFeatureDetector_create(20, True).detect(
                img, None if m is None else np.where(m > 127, 0, 255).astype(np.uint8))
            uv, resp = _fast_corners(img, 20, m)
            np.testing.assert_array_equal(uv, np.array([kp.pt for kp in kps], np.float64).reshape(-1, 2))
            np.testing.assert_array_equal(resp, [kp.response for kp in kps])


def test_detect_min_missing_skips_small_top_ups():
    img, _ = _corner_image()
    uv, _ = detect_grid_features(img, 40, 4, 3, 20, 10)
    assert uv.shape[0] == 40
    few = uv[:35]     # 5 missing
    new, keep = detect_grid_features(img, 40, 4, 3, 20, 10, existing_uv=few, min_missing=6)
    assert new.shape[0] == 0 and keep.all()
    new, keep = detect_grid_features(img, 40, 4, 3, 20, 10, existing_uv=few, min_missing=5)
    assert new.shape[0] > 0 and keep.all()
    # capped at half of num_features: 5 missing of 10 is enough whatever min_missing says
    new, _ = detect_grid_features(img, 10, 4, 3, 20, 10, existing_uv=uv[:5], min_missing=20)
    assert new.shape[0] > 0
    # 0 (and 1): top up whenever one feature is missing, as before the option
    new, _ = detect_grid_features(img, 40, 4, 3, 20, 10, existing_uv=uv[:39], min_missing=0)
    assert new.shape[0] == 1


def _textured_image(h=240, w=320, seed=0):
    """Smoothed noise: thousands of FAST corners, unevenly spread."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.integers(0, 256, (h, w)).astype(np.uint8), (3, 3), 0.8)
    img[:, : w // 4] //= 8        # a low-texture band: cells there stay under budget
    return img


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fast_in_open_cells_equals_whole_image_corners(seed):
    # Reference: OpenCV FAST on the whole image, KeyPoint order, cell of each corner in NumPy.
    from openvins_py.track.grid import _fast_corners_cells
    img = _textured_image(seed=seed)
    h, w = img.shape
    gx, gy = 5, 4
    rng = np.random.default_rng(seed)
    cell_open = rng.random(gx * gy) < 0.5
    kps = cv2.FastFeatureDetector_create(20, True).detect(img, None)
    ref = np.array([kp.pt for kp in kps])
    ref_resp = np.array([kp.response for kp in kps])
    cell = (np.minimum((ref[:, 1] * gy / h).astype(int), gy - 1) * gx
            + np.minimum((ref[:, 0] * gx / w).astype(int), gx - 1))
    sel = cell_open[cell]
    uv, resp = _fast_corners_cells(img, 20, None, cell_open, gx, gy)
    np.testing.assert_array_equal(uv, ref[sel])
    np.testing.assert_array_equal(resp, ref_resp[sel])


@pytest.mark.parametrize("seed, n_exist", [(0, 150), (1, 195), (2, 60), (3, 199), (4, 120)])
def test_detect_grid_features_open_cells_equal_whole_image_selection(seed, n_exist):
    # Reference: whole-image FAST (OpenCV KeyPoints) and the two-pass selection, as before
    # detection was restricted to the cells under budget. The cases cover the three paths:
    # cells under budget fill the quota, they do not (whole-image fallback), no cell is full.
    img = _textured_image(480, 752, seed=seed)
    h, w = img.shape
    kps = cv2.FastFeatureDetector_create(20, True).detect(img, None)
    pts = np.array([kp.pt for kp in kps])
    rng = np.random.default_rng(seed)
    existing = pts[rng.choice(len(pts), n_exist, replace=False)] + rng.uniform(-0.4, 0.4, (n_exist, 2))
    keep_ref, accept = select_spaced(existing, pts, np.array([kp.response for kp in kps]), w, h,
                                     200, 5, 5, 10)
    new_ref = refine_subpixel(img, pts[accept])
    new_uv, keep = detect_grid_features(img, 200, 5, 5, 20, 10, existing_uv=existing)
    np.testing.assert_array_equal(keep, keep_ref)
    np.testing.assert_array_equal(new_uv, new_ref)


def test_merge_cell_corners_against_plain_sort():
    rng = np.random.default_rng(4)
    w, h, gx, gy = 100.0, 80.0, 4, 2
    # two sub-images of grid row 0: cells 0-1 at offset (0, 0), cell 3 at offset (70, 0); their
    # margins make both see points of cell 2, which neither keeps
    a = np.stack(np.divmod(rng.choice(55 * 55, 40, replace=False), 55), axis=1)[:, ::-1].astype(float)
    b = np.stack(np.divmod(rng.choice(30 * 30, 30, replace=False), 30), axis=1)[:, ::-1].astype(float)
    # each sub-image lists its corners in raster order, as FAST does
    a, b = (p[np.lexsort((p[:, 0], p[:, 1]))] for p in (a, b))
    runs = np.array([[0, 0, 0, 1, 40], [70, 0, 3, 3, 30]], dtype=np.int64)
    out = K.merge_cell_corners(np.concatenate([a, b]), runs, w, h, gx, gy)
    allp = np.concatenate([a, b + [70, 0]])
    cell = (allp[:, 1] * gy / h).astype(int) * gx + (allp[:, 0] * gx / w).astype(int)
    own = np.concatenate([np.isin(cell[:40], [0, 1]), cell[40:] == 3])
    ref = allp[own]
    ref = ref[np.lexsort((ref[:, 0], ref[:, 1]))]    # raster order: by row, then column
    np.testing.assert_array_equal(out, ref)


@pytest.mark.parametrize("budget_pass_only", [False, True])
def test_select_spaced_with_given_keep_and_first_pass_only(budget_pass_only):
    # Reference: the plain-Python selection (both passes or the budget pass alone), with the
    # quota from its own dedupe; select_spaced gets keep_existing from a dedupe-only call.
    rng = np.random.default_rng(9)
    w, h, num, gx, gy, mind = 320.0, 240.0, 120, 4, 3, 10.0
    existing = rng.uniform([0, 0], [w, h], size=(90, 2))
    cand = np.concatenate([rng.uniform([0, 0], [w, h], size=(20, 2)),
                           rng.normal([60, 60], 10.0, size=(300, 2))])
    resp = rng.integers(0, 200, cand.shape[0]).astype(np.int16)
    order = np.argsort(-resp, kind="stable")
    budget = math.ceil(num / (gx * gy))
    keep0, _ = _reference_select(existing, cand[:0], order[:0], w, h, gx, gy, budget, 0, mind, mind / 2)
    max_new = num - int(keep0.sum())
    passes = (True,) if budget_pass_only else (True, False)
    keep_ref, acc_ref = _reference_select(existing, cand, order, w, h, gx, gy, budget, max_new,
                                          mind, mind / 2, passes)
    keep, _ = select_spaced(existing, cand[:0], resp[:0], w, h, num, gx, gy, mind)
    keep, acc = select_spaced(existing, cand, resp, w, h, num, gx, gy, mind,
                              budget_pass_only=budget_pass_only, keep_existing=keep)
    np.testing.assert_array_equal(keep, keep_ref)
    np.testing.assert_array_equal(acc, acc_ref)
    if budget_pass_only:
        assert acc.sum() < max_new   # the clustered candidates cannot fill the quota in pass 1
