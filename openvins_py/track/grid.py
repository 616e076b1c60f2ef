"""Grid-based FAST extraction: features spread over a ``grid_x`` x ``grid_y`` grid.

FAST runs once on the whole image (with non-maximum suppression); corners are then taken in
order of response with a per-cell budget (existing features count against it), at least
``min_px_dist`` pixels from every existing or accepted feature, and refined to sub-pixel
accuracy with ``cv2.cornerSubPix``. Masks follow OpenVINS: pixels > 127 are excluded.
"""
import math

import cv2
import numpy as np

from . import kernels as _k

__all__ = ["detect_grid_features", "select_spaced", "refine_subpixel", "mask_lookup"]

_SUBPIX_WIN = (5, 5)
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 20, 0.001)


def mask_lookup(mask, uv):
    """Bool (N,): True where ``uv`` lies on an excluded mask pixel (> 127) or off the image."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    h, w = mask.shape[:2]
    x = np.rint(uv[:, 0])
    y = np.rint(uv[:, 1])
    inside = (x >= 0) & (y >= 0) & (x <= w - 1) & (y <= h - 1) & np.isfinite(x) & np.isfinite(y)
    out = np.ones(uv.shape[0], dtype=bool)
    xi = x[inside].astype(np.intp)
    yi = y[inside].astype(np.intp)
    out[inside] = mask[yi, xi] > 127
    return out


def _cell_budget(num_features, grid_x, grid_y):
    """Features per grid cell of the selection's first pass."""
    return int(math.ceil(num_features / (grid_x * grid_y)))


def select_spaced(existing_uv, cand_uv, cand_response, width, height, num_features, grid_x,
                  grid_y, min_px_dist, dedupe_px=None, budget_pass_only=False, keep_existing=None):
    """Choose which existing features to keep and which candidates to add.

    Returns ``(keep_existing (N,) bool, accept (M,) bool)`` with at most
    ``num_features - keep_existing.sum()`` accepted candidates, visited by decreasing
    ``cand_response``. ``dedupe_px`` (default ``min_px_dist / 2``) is the distance under which
    a converged existing track is dropped (the one listed later loses: pass existing features
    oldest first). ``budget_pass_only``: only the first pass (cell budgets enforced; no
    refill from textured cells). ``keep_existing``: the ``keep_existing`` of an earlier call
    with the same existing features (it does not depend on the candidates), which saves the
    selection's dedupe-only run.
    """
    existing_uv = np.ascontiguousarray(np.asarray(existing_uv, dtype=np.float64).reshape(-1, 2))
    cand_uv = np.ascontiguousarray(np.asarray(cand_uv, dtype=np.float64).reshape(-1, 2))
    if dedupe_px is None:
        dedupe_px = 0.5 * min_px_dist
    budget = _cell_budget(num_features, grid_x, grid_y)
    cand_response = np.asarray(cand_response)
    if cand_response.dtype != np.int16:
        cand_response = cand_response.astype(np.float64)
    # Stable: equal responses keep the detector's order (int16 FAST responses: a radix sort).
    order = np.argsort(-cand_response, kind="stable").astype(np.int64)
    # The quota of new features depends on how many existing ones survive: first dedupe alone.
    if keep_existing is None:
        keep, _ = _k.select_spaced_features(existing_uv, cand_uv[:0], order[:0], float(width),
                                            float(height), int(grid_x), int(grid_y), budget, 0,
                                            float(min_px_dist), float(dedupe_px))
    else:
        keep = keep_existing
    max_new = int(num_features) - int(keep.sum())
    if max_new <= 0 or cand_uv.shape[0] == 0:
        return keep, np.zeros(cand_uv.shape[0], dtype=bool)
    return _k.select_spaced_features(existing_uv, cand_uv, order, float(width), float(height),
                                     int(grid_x), int(grid_y), budget, max_new,
                                     float(min_px_dist), float(dedupe_px), bool(budget_pass_only))


def refine_subpixel(img, uv):
    """Sub-pixel corner refinement (5x5 window); points that jump more than the window are
    left where they were."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if uv.shape[0] == 0:
        return uv.copy()
    pts = np.ascontiguousarray(uv.astype(np.float32).reshape(-1, 1, 2))
    refined = cv2.cornerSubPix(img, pts, _SUBPIX_WIN, (-1, -1), _SUBPIX_CRITERIA)
    refined = refined.reshape(-1, 2).astype(np.float64)
    h, w = img.shape[:2]
    bad = (np.abs(refined - uv).max(axis=1) > _SUBPIX_WIN[0]) | ~np.isfinite(refined).all(axis=1)
    refined[bad] = uv[bad]
    refined[:, 0] = np.clip(refined[:, 0], 0.0, w - 1.0)
    refined[:, 1] = np.clip(refined[:, 1], 0.0, h - 1.0)
    return refined


_FAST_DETECTORS = {}


def _fast_detect(img, fast_threshold, mask):
    """FAST corner positions (M,2) float64 of ``img`` (a view is fine) in OpenCV's raster order."""
    detector = _FAST_DETECTORS.get(int(fast_threshold))
    if detector is None:
        detector = _FAST_DETECTORS[int(fast_threshold)] = cv2.FastFeatureDetector_create(int(fast_threshold), True)
    cv_mask = None if mask is None else np.where(mask > 127, 0, 255).astype(np.uint8)
    kps = detector.detect(img, cv_mask)
    if not kps:
        return np.zeros((0, 2))
    return cv2.KeyPoint_convert(kps).reshape(-1, 2).astype(np.float64)


def _fast_corners(img, fast_threshold, mask):
    """FAST corners ``(uv (M,2) float64, response (M,) int16)`` in OpenCV's (raster) order.
    OpenCV finds them; the responses come from a kernel instead of M Python ``KeyPoint``
    reads (which cost more than the detection)."""
    uv = _fast_detect(img, fast_threshold, mask)
    return uv, _k.fast_responses(np.ascontiguousarray(img), uv)


# A FAST corner depends on the pixels within 3 px and non-maximum suppression on its 8
# neighbours' scores: a corner at least 4 px inside a sub-image is found there as in the whole.
_ROI_MARGIN = 5


def _fast_corners_cells(img, fast_threshold, mask, cell_open, grid_x, grid_y):
    """The FAST corners of the whole image that lie in the open grid cells (``cell_open``,
    row-major), as :func:`_fast_corners` (whole-image raster order): FAST runs on one
    sub-image per run of open cells in a grid row, with a margin of ``_ROI_MARGIN`` px, and
    keeps the corners of its own cells (the margins overlap the neighbours)."""
    h, w = img.shape
    uvs, runs = [], []
    flags = cell_open.tolist()
    for gy in range(grid_y):
        gx = 0
        while gx < grid_x:
            if not flags[gy * grid_x + gx]:
                gx += 1
                continue
            gx1 = gx
            while gx1 + 1 < grid_x and flags[gy * grid_x + gx1 + 1]:
                gx1 += 1
            x0 = max(math.floor(gx * w / grid_x) - _ROI_MARGIN, 0)
            y0 = max(math.floor(gy * h / grid_y) - _ROI_MARGIN, 0)
            x1 = min(math.ceil((gx1 + 1) * w / grid_x) + _ROI_MARGIN, w)
            y1 = min(math.ceil((gy + 1) * h / grid_y) + _ROI_MARGIN, h)
            uv = _fast_detect(img[y0:y1, x0:x1], fast_threshold,
                              None if mask is None else mask[y0:y1, x0:x1])
            uvs.append(uv)
            runs.append((x0, y0, gy * grid_x + gx, gy * grid_x + gx1, uv.shape[0]))
            gx = gx1 + 1
    if not uvs:
        return np.zeros((0, 2)), np.zeros(0, dtype=np.int16)
    uv = _k.merge_cell_corners(np.concatenate(uvs), np.array(runs, dtype=np.int64), float(w),
                               float(h), int(grid_x), int(grid_y))
    return uv, _k.fast_responses(np.ascontiguousarray(img), uv)


def _inside_border(uv, resp, w, h, border):
    if border > 0 and uv.shape[0]:
        inside = ((uv[:, 0] >= border) & (uv[:, 1] >= border)
                  & (uv[:, 0] <= w - 1 - border) & (uv[:, 1] <= h - 1 - border))
        return uv[inside], resp[inside]
    return uv, resp


def detect_grid_features(img, num_features, grid_x, grid_y, fast_threshold, min_px_dist,
                         existing_uv=None, mask=None, subpixel=True, dedupe_px=None, border=0,
                         min_missing=0, with_response=False):
    """Top up ``existing_uv`` to ``num_features`` spread-out FAST corners on ``img`` (uint8).

    Returns ``(new_uv (M,2) float64, keep_existing (N,) bool)``: existing features off the
    image, on the mask or converged onto an older one are flagged False; FAST runs only when
    new features are needed: at least ``min(min_missing, num_features // 2)`` of them, or one.
    Corners closer than ``border`` px to the image edge are ignored. ``with_response``: also
    return the FAST responses (int16) of the new corners, ``(new_uv, keep_existing, response)``.
    """
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ValueError(f"detect_grid_features: need a 2-D uint8 image, got {img.dtype} {img.shape}")
    h, w = img.shape
    if mask is not None and mask.shape[:2] != (h, w):
        raise ValueError(f"detect_grid_features: mask shape {mask.shape[:2]} != image shape {(h, w)}")
    existing_uv = np.zeros((0, 2)) if existing_uv is None else np.asarray(existing_uv, np.float64).reshape(-1, 2)
    on_mask = np.zeros(existing_uv.shape[0], dtype=bool) if mask is None else mask_lookup(mask, existing_uv)
    # Masked existing points are pushed off-image so the kernel drops them.
    ex = existing_uv.copy()
    ex[on_mask] = -1.0
    keep, _ = select_spaced(ex, np.zeros((0, 2)), np.zeros(0), w, h, num_features, grid_x,
                            grid_y, min_px_dist, dedupe_px)
    missing = int(num_features) - int(keep.sum())
    if missing < max(min(int(min_missing), int(num_features) // 2), 1):
        return (np.zeros((0, 2)), keep) + ((np.zeros(0, np.int16),) if with_response else ())
    accept = None
    budget = _cell_budget(num_features, grid_x, grid_y)
    cell_open = _k.grid_cell_counts(ex, keep, float(w), float(h), int(grid_x), int(grid_y)) < budget
    if not cell_open.all():
        # The first selection pass takes corners only from cells under their budget: FAST
        # runs there alone. When that pass fills the quota the result is the whole-image one;
        # else the second pass (any cell) needs all corners: detect on the whole image.
        cand_uv, cand_resp = _fast_corners_cells(img, fast_threshold, mask, cell_open, grid_x, grid_y)
        cand_uv, cand_resp = _inside_border(cand_uv, cand_resp, w, h, border)
        keep, accept = select_spaced(ex, cand_uv, cand_resp, w, h, num_features, grid_x, grid_y,
                                     min_px_dist, dedupe_px, budget_pass_only=True, keep_existing=keep)
        if int(accept.sum()) < missing:
            accept = None
    if accept is None:
        cand_uv, cand_resp = _fast_corners(img, fast_threshold, mask)
        cand_uv, cand_resp = _inside_border(cand_uv, cand_resp, w, h, border)
        keep, accept = select_spaced(ex, cand_uv, cand_resp, w, h, num_features, grid_x, grid_y,
                                     min_px_dist, dedupe_px, keep_existing=keep)
    new_uv = cand_uv[accept]
    new_resp = cand_resp[accept]
    if subpixel:
        new_uv = refine_subpixel(img, new_uv)
        if mask is not None:   # refinement can slide a corner onto the mask
            off = ~mask_lookup(mask, new_uv)
            new_uv, new_resp = new_uv[off], new_resp[off]
    return (new_uv, keep, new_resp) if with_response else (new_uv, keep)
