"""Numba kernels of the front-end: FAST responses, spaced feature selection and Hamming k-NN
matching.

All kernels compile lazily on first call (``cache=True``, no signatures).
"""
import numba
import numpy as np


@numba.njit(cache=True)
def _cell_of(u, v, cell, nbx, nby):
    bx = int(u / cell)
    by = int(v / cell)
    if bx < 0:
        bx = 0
    elif bx >= nbx:
        bx = nbx - 1
    if by < 0:
        by = 0
    elif by >= nby:
        by = nby - 1
    return bx, by


@numba.njit(cache=True)
def _too_close(u, v, dist, cell, nbx, nby, head, nxt, pu, pv):
    """True if a stored point lies closer than ``dist`` to ``(u, v)`` (1-ring of buckets)."""
    if dist <= 0.0:
        return False
    bx, by = _cell_of(u, v, cell, nbx, nby)
    d2 = dist * dist
    for yy in range(max(by - 1, 0), min(by + 2, nby)):
        for xx in range(max(bx - 1, 0), min(bx + 2, nbx)):
            k = head[yy * nbx + xx]
            while k >= 0:
                du = pu[k] - u
                dv = pv[k] - v
                if du * du + dv * dv < d2:
                    return True
                k = nxt[k]
    return False


@numba.njit(cache=True)
def _store(u, v, slot, cell, nbx, nby, head, nxt, pu, pv):
    bx, by = _cell_of(u, v, cell, nbx, nby)
    b = by * nbx + bx
    pu[slot] = u
    pv[slot] = v
    nxt[slot] = head[b]
    head[b] = slot


@numba.njit(cache=True)
def grid_cell_counts(uv, keep, width, height, grid_x, grid_y):
    """Number of the kept points ``uv[keep]`` in each of the ``grid_x`` x ``grid_y`` cells
    (row-major, the cell index of :func:`select_spaced_features`)."""
    counts = np.zeros(grid_x * grid_y, dtype=np.int64)
    for i in range(uv.shape[0]):
        if keep[i]:
            counts[_grid_index(uv[i, 0], uv[i, 1], width, height, grid_x, grid_y)] += 1
    return counts


@numba.njit(cache=True)
def merge_cell_corners(uv, runs, width, height, grid_x, grid_y):
    """Corners found on sub-images, in whole-image coordinates and raster order, each kept once.

    ``uv`` (M,2): the sub-images' corners (their own integer coordinates, raster order) one
    sub-image after the other; ``runs`` (R,5) int64 per sub-image ``[x0, y0, first cell, last
    cell, n corners]``: its offset in the image, the range of row-major grid cells it stands
    for (within one grid row) and how many rows of ``uv`` are its corners, sub-images ordered by
    cell. A corner is kept by the sub-image whose cell range holds its cell. Returns (K,2)
    float64 sorted by row, then column (a stable counting sort on the row: within a row the
    sub-images come left to right and each lists its corners by column)."""
    n = uv.shape[0]
    hi = int(height)
    kept = np.empty((n, 2))
    k = 0
    pos = 0
    for r in range(runs.shape[0]):
        x0 = runs[r, 0]
        y0 = runs[r, 1]
        for i in range(pos, pos + runs[r, 4]):
            u = uv[i, 0] + x0
            v = uv[i, 1] + y0
            g = _grid_index(u, v, width, height, grid_x, grid_y)
            if g >= runs[r, 2] and g <= runs[r, 3]:
                kept[k, 0] = u
                kept[k, 1] = v
                k += 1
        pos += runs[r, 4]
    start = np.zeros(hi + 1, dtype=np.int64)
    for i in range(k):
        start[int(kept[i, 1]) + 1] += 1
    for y in range(hi):
        start[y + 1] += start[y]
    res = np.empty((k, 2))
    for i in range(k):
        y = int(kept[i, 1])
        res[start[y], 0] = kept[i, 0]
        res[start[y], 1] = kept[i, 1]
        start[y] += 1
    return res


@numba.njit(cache=True)
def _grid_index(u, v, width, height, grid_x, grid_y):
    gx = int(u * grid_x / width)
    gy = int(v * grid_y / height)
    gx = min(max(gx, 0), grid_x - 1)
    gy = min(max(gy, 0), grid_y - 1)
    return gy * grid_x + gx


@numba.njit(cache=True)
def select_spaced_features(existing_uv, cand_uv, cand_order, width, height, grid_x, grid_y,
                           cell_budget, max_new, min_dist, dedupe_dist, budget_pass_only=False):
    """Greedy, spatially spread feature selection.

    ``existing_uv`` (N,2): tracked points, processed in the given order (oldest first); one is
    dropped when outside the image or closer than ``dedupe_dist`` to an earlier kept one.
    ``cand_uv`` (M,2): detector corners visited in ``cand_order`` (best response first).
    Pass 1 accepts a candidate when its ``grid_x`` x ``grid_y`` cell holds fewer than
    ``cell_budget`` points (existing ones count) and no kept/accepted point is closer than
    ``min_dist``; pass 2 drops the cell budget to fill the remaining quota (textureless cells).
    At most ``max_new`` candidates are accepted. Distances are checked exactly, through a
    bucket grid of ``min_dist``-sized cells (a downsampled occupancy map).
    ``budget_pass_only``: run pass 1 only.

    Returns ``(keep_existing (N,) bool, accept (M,) bool)``.
    """
    n_exist = existing_uv.shape[0]
    n_cand = cand_uv.shape[0]
    cell = min_dist if min_dist >= 1.0 else 1.0
    if min_dist <= 0.0:
        cell = 32.0  # no distance test: bucket size is irrelevant
    nbx = int(np.ceil(width / cell)) + 1
    nby = int(np.ceil(height / cell)) + 1
    head = np.full(nbx * nby, -1, dtype=np.int64)
    nxt = np.full(n_exist + n_cand, -1, dtype=np.int64)
    pu = np.zeros(n_exist + n_cand)
    pv = np.zeros(n_exist + n_cand)
    counts = np.zeros(grid_x * grid_y, dtype=np.int64)
    keep = np.zeros(n_exist, dtype=np.bool_)
    accept = np.zeros(n_cand, dtype=np.bool_)
    n_stored = 0
    for i in range(n_exist):
        u = existing_uv[i, 0]
        v = existing_uv[i, 1]
        if not (u >= 0.0 and v >= 0.0 and u <= width - 1.0 and v <= height - 1.0):
            continue
        if _too_close(u, v, dedupe_dist, cell, nbx, nby, head, nxt, pu, pv):
            continue
        _store(u, v, n_stored, cell, nbx, nby, head, nxt, pu, pv)
        n_stored += 1
        keep[i] = True
        counts[_grid_index(u, v, width, height, grid_x, grid_y)] += 1
    n_new = 0
    for use_budget in (True, False):
        if budget_pass_only and not use_budget:
            break
        for k in range(cand_order.shape[0]):
            if n_new >= max_new:
                break
            j = cand_order[k]
            if accept[j]:
                continue
            u = cand_uv[j, 0]
            v = cand_uv[j, 1]
            if not (u >= 0.0 and v >= 0.0 and u <= width - 1.0 and v <= height - 1.0):
                continue
            g = _grid_index(u, v, width, height, grid_x, grid_y)
            if use_budget and counts[g] >= cell_budget:
                continue
            if _too_close(u, v, min_dist, cell, nbx, nby, head, nxt, pu, pv):
                continue
            _store(u, v, n_stored, cell, nbx, nby, head, nxt, pu, pv)
            n_stored += 1
            accept[j] = True
            counts[g] += 1
            n_new += 1
    return keep, accept


# The 16 pixels of the radius-3 Bresenham circle of FAST, in cyclic order (dx, dy).
_FAST_CIRCLE = np.array([[0, -3], [1, -3], [2, -2], [3, -1], [3, 0], [3, 1], [2, 2], [1, 3],
                         [0, 3], [-1, 3], [-2, 2], [-3, 1], [-3, 0], [-3, -1], [-2, -2], [-1, -3]],
                        dtype=np.int64)


@numba.njit(cache=True)
def _fast_score(flat, i, offsets, d):
    """FAST-9 response of the pixel at flat index ``i``: the largest ``t`` at which 9
    contiguous circle pixels all differ from the centre by more than ``t`` with one sign
    (``d``: scratch of 25 int32)."""
    v = np.int32(flat[i])
    for k in range(16):
        d[k] = v - np.int32(flat[i + offsets[k]])
    for k in range(16, 25):
        d[k] = d[k - 16]
    best = np.int32(0)
    for k in range(16):
        lo = d[k]   # min over the arc k..k+8 (circle darker by lo) ...
        hi = d[k]   # ... and max (circle brighter by -hi)
        for m in range(1, 9):
            e = d[k + m]
            lo = min(lo, e)
            hi = max(hi, e)
        best = max(best, lo, -hi)
    return best - 1   # strict inequality: every arc pixel beyond t = best - 1


@numba.njit(cache=True)
def fast_responses(img, uv):
    """FAST-9 responses (int16, the values of OpenCV's ``KeyPoint.response``) of the corners
    ``uv`` (M,2) [x, y] (integer pixels at least 3 px from the border) of the C-contiguous
    uint8 ``img``."""
    w = img.shape[1]
    flat = img.ravel()
    offsets = (_FAST_CIRCLE[:, 1] * w + _FAST_CIRCLE[:, 0]).astype(np.int64)
    d = np.empty(25, dtype=np.int32)
    out = np.empty(uv.shape[0], dtype=np.int16)
    for j in range(uv.shape[0]):
        out[j] = _fast_score(flat, int(uv[j, 1]) * w + int(uv[j, 0]), offsets, d)
    return out


@numba.njit(cache=True)
def _popcount64(x):
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return (x * np.uint64(0x0101010101010101)) >> np.uint64(56)


@numba.njit(cache=True)
def hamming_knn2(desc0, desc1):
    """Two nearest neighbours in ``desc1`` of every row of ``desc0`` by Hamming distance.

    Descriptors are ``(N, W)`` / ``(M, W)`` uint64 arrays (binary descriptors viewed as 64-bit
    words). Returns ``(idx (N,2) int64, dist (N,2) int64)``; ties keep the lower index; a
    missing second neighbour (M < 2) has index -1 and distance ``64 W + 1``.
    """
    n = desc0.shape[0]
    m = desc1.shape[0]
    w = desc0.shape[1]
    big = 64 * w + 1
    idx = np.full((n, 2), -1, dtype=np.int64)
    dist = np.full((n, 2), big, dtype=np.int64)
    for i in range(n):
        b0 = big
        b1 = big
        i0 = -1
        i1 = -1
        for j in range(m):
            d = 0
            for k in range(w):
                d += int(_popcount64(desc0[i, k] ^ desc1[j, k]))
            if d < b0:
                b1 = b0
                i1 = i0
                b0 = d
                i0 = j
            elif d < b1:
                b1 = d
                i1 = j
        idx[i, 0] = i0
        idx[i, 1] = i1
        dist[i, 0] = b0
        dist[i, 1] = b1
    return idx, dist
