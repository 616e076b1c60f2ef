"""Numba kernels of the feature column store (:mod:`.feature_store`).

The store keeps every feature in a slot ``s``: per camera ``c`` the first ``n[s, c]`` entries of
``T[s, c]`` (times, increasing), ``UV[s, c]`` (raw pixels) and ``UVN[s, c]`` (normalized
coordinates) are its measurements; ``seq[s, c]`` orders the cameras of a slot (the order in which
each camera got its first measurement, as the insertion order of a dict); ``ver[s]`` counts the
changes of the slot. ``slots`` arguments are int64 arrays of slot indices.
"""
import numba
import numpy as np

# insert() status codes
INSERT_OK = 0
INSERT_OLDER = 1     # value: index of the first measurement older than its camera's last one
INSERT_GROW = 2      # value: the per-camera capacity needed


@numba.njit(cache=True)
def insert(T, UV, UVN, n, seq, ver, slots, cam, t, uv, uvn, next_seq):
    """Appends measurement ``i`` (``uv[i]``, ``uvn[i]`` at time ``t``, camera ``cam``) to slot
    ``slots[i]``, in order (a slot may repeat). Nothing is written unless every measurement is
    in time order and fits: ``(status, value)`` as the ``INSERT_*`` codes; ``value`` is the next
    free camera sequence number on success."""
    N = slots.shape[0]
    K = T.shape[2]
    for i in range(N):
        s = slots[i]
        c = n[s, cam]
        if c > 0 and T[s, cam, c - 1] > t:
            return INSERT_OLDER, i
    need = 0
    for i in range(N):  # counted in place (a slot may repeat), then restored
        s = slots[i]
        n[s, cam] += 1
        if n[s, cam] > need:
            need = n[s, cam]
    for i in range(N):
        n[slots[i], cam] -= 1
    if need > K:
        return INSERT_GROW, need
    for i in range(N):
        s = slots[i]
        c = n[s, cam]
        if c == 0:
            seq[s, cam] = next_seq
            next_seq += 1
        T[s, cam, c] = t
        UV[s, cam, c, 0] = uv[i, 0]
        UV[s, cam, c, 1] = uv[i, 1]
        UVN[s, cam, c, 0] = uvn[i, 0]
        UVN[s, cam, c, 1] = uvn[i, 1]
        n[s, cam] = c + 1
        ver[s] += 1
    return INSERT_OK, next_seq


@numba.njit(cache=True)
def summary(T, n, slots):
    """Per slot: ``(count, oldest, newest, max per-camera count)`` (inf / -inf when empty)."""
    F = slots.shape[0]
    C = n.shape[1]
    count = np.zeros(F, dtype=np.int64)
    longest = np.zeros(F, dtype=np.int64)
    oldest = np.full(F, np.inf)
    newest = np.full(F, -np.inf)
    for f in range(F):
        s = slots[f]
        for c in range(C):
            m = n[s, c]
            if m == 0:
                continue
            count[f] += m
            if m > longest[f]:
                longest[f] = m
            if T[s, c, 0] < oldest[f]:
                oldest[f] = T[s, c, 0]
            if T[s, c, m - 1] > newest[f]:
                newest[f] = T[s, c, m - 1]
    return count, oldest, newest, longest


@numba.njit(cache=True)
def containing(T, n, slots, t):
    """Per slot: a measurement (of any camera) at exactly time ``t``."""
    out = np.zeros(slots.shape[0], dtype=np.bool_)
    for f, s in enumerate(slots):
        for c in range(n.shape[1]):
            row = T[s, c, :n[s, c]]
            if row.shape[0] and row[0] <= t <= row[-1]:
                k = np.searchsorted(row, t)
                if row[k] == t:
                    out[f] = True
                    break
    return out


@numba.njit(cache=True)
def _move(T, UV, UVN, s, c, src, dst):
    """Measurement ``src`` of slot ``s``, camera ``c`` copied to position ``dst``."""
    T[s, c, dst] = T[s, c, src]
    UV[s, c, dst, 0] = UV[s, c, src, 0]
    UV[s, c, dst, 1] = UV[s, c, src, 1]
    UVN[s, c, dst, 0] = UVN[s, c, src, 0]
    UVN[s, c, dst, 1] = UVN[s, c, src, 1]


KEEP_MEMBERS = 0     # keep() modes: times exactly one of ``times``
KEEP_OTHERS = 1      # times none of ``times``
KEEP_AFTER = 2       # times after ``times[0]``


@numba.njit(cache=True)
def keep(T, UV, UVN, n, ver, slots, times, mode):
    """Keeps, per slot and camera, the measurements whose time passes the ``KEEP_*`` test
    ``mode`` against the sorted ``times`` (order kept). Returns the measurements left per
    slot."""
    F = slots.shape[0]
    C = n.shape[1]
    nt = times.shape[0]
    left = np.zeros(F, dtype=np.int64)
    for f in range(F):
        s = slots[f]
        for c in range(C):
            m = n[s, c]
            w = 0
            for j in range(m):
                tj = T[s, c, j]
                if mode == KEEP_AFTER:
                    ok = tj > times[0]
                else:
                    k = np.searchsorted(times, tj)
                    ok = (k < nt and times[k] == tj) == (mode == KEEP_MEMBERS)
                if not ok:
                    continue
                if w != j:
                    _move(T, UV, UVN, s, c, j, w)
                w += 1
            if w != m:
                n[s, c] = w
                ver[s] += 1
            left[f] += w
    return left


@numba.njit(cache=True)
def cam_order(n, seq, s, out):
    """Cameras of slot ``s`` with measurements, in ``seq`` order, into ``out``; returns how many."""
    C = n.shape[1]
    k = 0
    for c in range(C):
        if n[s, c] == 0:
            continue
        j = k
        while j > 0 and seq[s, out[j - 1]] > seq[s, c]:
            out[j] = out[j - 1]
            j -= 1
        out[j] = c
        k += 1
    return k


@numba.njit(cache=True)
def stack(T, UV, n, seq, slots):
    """The measurements of ``slots`` stacked, per slot camera by camera in ``seq`` order:
    ``(counts (F,), cams (N,), times (N,), uv (N,2), anchor (F,), anchor_cam (F,))``. The
    anchor is the last measurement of the camera with the most measurements (ties: the lowest
    camera id); -1 for an empty slot."""
    F = slots.shape[0]
    C = n.shape[1]
    counts = np.empty(F, dtype=np.int64)
    for f in range(F):
        counts[f] = n[slots[f]].sum()
    total = counts.sum()
    cams = np.empty(total, dtype=np.int64)
    times = np.empty(total)
    out = np.empty((total, 2))
    anchor = np.full(F, -1, dtype=np.int64)
    anchor_cam = np.full(F, -1, dtype=np.int64)
    order = np.empty(C, dtype=np.int64)
    pos = 0
    for f in range(F):
        s = slots[f]
        k = cam_order(n, seq, s, order)
        best_n = 0
        for i in range(k):
            c = order[i]
            m = n[s, c]
            for j in range(m):
                cams[pos] = c
                times[pos] = T[s, c, j]
                out[pos, 0] = UV[s, c, j, 0]
                out[pos, 1] = UV[s, c, j, 1]
                pos += 1
            if m > best_n or (m == best_n and c < anchor_cam[f]):
                best_n = m
                anchor_cam[f] = c
                anchor[f] = pos - 1
    return counts, cams, times, out, anchor, anchor_cam


@numba.njit(cache=True)
def disparity_steps(T, UV, n, seq, slots, oldest, newest, last_two):
    """Pixel steps ``(du, dv)`` of the (slot, camera) tracks that count for the disparity, in
    the order of ``slots``, cameras in ``seq`` order. ``last_two``: tracks with two or more
    measurements whose last time is ``newest``, from the measurement before the last to the
    last; else tracks with two or more measurements in ``[oldest, newest]``, from the first to
    the last of them."""
    C = n.shape[1]
    order = np.empty(C, dtype=np.int64)
    total = 0
    for f in range(slots.shape[0]):
        for c in range(C):
            total += 1 if n[slots[f], c] > 0 else 0
    du = np.empty(total)
    dv = np.empty(total)
    count = 0
    for f in range(slots.shape[0]):
        s = slots[f]
        k = cam_order(n, seq, s, order)
        for i in range(k):
            c = order[i]
            m = n[s, c]
            if m < 2:
                continue
            if last_two:
                if T[s, c, m - 1] != newest:
                    continue
                i0 = m - 2
                i1 = m - 1
            else:
                i0 = np.searchsorted(T[s, c, :m], oldest)
                i1 = np.searchsorted(T[s, c, :m], newest, side="right") - 1
                if i1 <= i0:
                    continue
            du[count] = UV[s, c, i1, 0] - UV[s, c, i0, 0]
            dv[count] = UV[s, c, i1, 1] - UV[s, c, i0, 1]
            count += 1
    return du[:count], dv[:count]
