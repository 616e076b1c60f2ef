"""EKF operations on a :class:`State`: propagation, update, marginalization, cloning and
delayed initialization, with covariance health checks."""

import bisect
import functools
import itertools
import operator

import numpy as np
from scipy.linalg.lapack import dtrtrs

from ..types import Type
from ..utils.chi2 import chi2_threshold
from ..utils.kernels import givens_qr_inplace
from . import kernels
from .errors import CovarianceError

_CHECK_NAMES = {1: "non-finite", 2: "non-symmetric", 3: "negative diagonal"}
SYMMETRY_REL_TOL = 1e-6


# Up to this many contiguous runs of indices, a gather is done as block copies (cheaper than
# NumPy's fancy indexing; the same values).
_MAX_RUNS = 4


def _indices(variables, what):
    """Covariance indices of a list of variables (in order), validating their ids."""
    return _index_runs(variables, what)[0]


_ID = operator.attrgetter("_id")
_SIZE = operator.attrgetter("_size")
# (ids of the variables, their covariance ids) -> (variables, idx, runs) of _index_runs; the
# entries hold the variables, so their id() cannot be reused while cached. Small: cleared
# when full (the window's H_order and a few others repeat until the state layout changes).
_RUNS_CACHE = {}
_RUNS_CACHE_SIZE = 32


def _index_runs(variables, what):
    """``(idx, runs)``: :func:`_indices` and its contiguous runs ``[(position in idx, first
    index, length)]`` (None beyond ``_MAX_RUNS``), for :func:`_square_block` / :func:`_columns`.
    ``idx`` is read-only (cached per variables and covariance layout)."""
    try:
        key = (tuple(map(id, variables)), tuple(map(_ID, variables)),
               tuple(map(_SIZE, variables)))
    except AttributeError:   # not Type variables: the checks below say so
        key = None
    hit = _RUNS_CACHE.get(key) if key is not None else None
    if hit is not None:
        return hit[1], hit[2]
    idx, runs = _index_runs_uncached(variables, what)
    idx.setflags(write=False)
    if key is not None:
        if len(_RUNS_CACHE) >= _RUNS_CACHE_SIZE:
            _RUNS_CACHE.clear()
        _RUNS_CACHE[key] = (list(variables), idx, runs)
    return idx, runs


def _index_runs_uncached(variables, what):
    """:func:`_index_runs` computed (validating the variables and their ids)."""
    starts, stops = [], []
    for var in variables:
        if not isinstance(var, Type):
            raise TypeError(f"{what}: expected Type variables, got {type(var).__name__}")
        i0 = var._id
        if i0 < 0:
            raise ValueError(f"{what}: variable {var!r} is not in the covariance (id -1)")
        if stops and stops[-1] == i0:   # adjacent to the previous block: one run
            stops[-1] = i0 + var._size
        else:
            starts.append(i0)
            stops.append(i0 + var._size)
    if len(starts) == 1:
        return np.arange(starts[0], stops[0], dtype=np.int64), [(0, starts[0],
                                                                 stops[0] - starts[0])]
    idx = []
    runs = [] if len(starts) <= _MAX_RUNS else None
    for a, b in zip(starts, stops):
        if runs is not None:
            runs.append((len(idx), a, b - a))
        idx.extend(range(a, b))
    return np.asarray(idx, dtype=np.int64), runs


def _runs(idx):
    """``[(position in idx, first index, length)]`` of the increasing contiguous runs of
    ``idx``, or None when there are more than ``_MAX_RUNS``."""
    n = idx.size
    if n == 0:
        return []
    cuts = np.flatnonzero(np.diff(idx) != 1) + 1
    if cuts.size >= _MAX_RUNS:
        return None
    bounds = [0] + cuts.tolist() + [n]
    return [(a, int(idx[a]), b - a) for a, b in zip(bounds[:-1], bounds[1:])]


def _square_block(P, idx, runs=False):
    """``P[np.ix_(idx, idx)]`` (a new C-ordered array): block copies when ``idx`` is a few
    contiguous runs (the usual window of clones, then landmarks), else the gather kernel
    (:func:`kernels.gather_square`). ``runs``:
    those of :func:`_index_runs` (found here when not given)."""
    if runs is False:
        runs = _runs(idx)
    if runs is None:
        return kernels.gather_square(np.ascontiguousarray(P), idx)
    if len(runs) == 1:
        _, a, n = runs[0]
        return P[a:a + n, a:a + n].copy()
    return _copy_runs(P, runs, idx.size)


def _copy_runs(P, runs, n):
    """The (n, n) gather of ``P`` over the contiguous index runs ``[(position in the
    result, first index, length)]``, as block copies (the same values as the fancy gather)."""
    out = np.empty((n, n))
    for o, a, k in runs:
        for o2, a2, k2 in runs:
            out[o:o + k, o2:o2 + k2] = P[a:a + k, a2:a2 + k2]
    return out


def _columns(P, idx, runs=False):
    """``P[:, idx]`` (a new C-ordered array): block copies for a few contiguous runs."""
    if runs is False:
        runs = _runs(idx)
    if runs is None:
        return P[:, idx]
    out = np.empty((P.shape[0], idx.size))
    for o, a, k in runs:
        out[:, o:o + k] = P[:, a:a + k]
    return out


def _rows(M, idx, runs=False):
    """``M[idx, :]``: a view for one contiguous run, else the gather (the same values)."""
    if runs is False:
        runs = _runs(idx)
    if runs is not None and len(runs) == 1:
        _, a, n = runs[0]
        return M[a:a + n]
    return M[idx, :]


def _solve_lower(L, B):
    """``L^-1 B`` for a lower-triangular float64 ``L`` (m x m) and ``B`` (m,) or (m, k).

    The LAPACK call of ``scipy.linalg.solve_triangular(L, B, lower=True)`` (``dtrtrs``, on the
    transposed system for a C-ordered ``L``, as scipy does), so the same numbers, without its
    per-call wrapper cost (~0.1 ms, twice per EKF update)."""
    if B.shape[0] == 0:
        return np.zeros(B.shape)
    if L.flags.f_contiguous:
        x, info = dtrtrs(L, B, lower=1, trans=0)
    else:
        x, info = dtrtrs(L.T, B, lower=0, trans=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"triangular solve failed (LAPACK info {info})")
    return x


def _in_state(state, var):
    """Whether ``var`` itself (identity) is one of ``state.variables``."""
    return id(var) in set(map(id, state.variables))


def _find_owner(state, var):
    """The top-level variable of ``state.variables`` that is ``var`` or contains it."""
    for top in state.variables:
        if top is var or top.check_if_subvariable(var) is not None:
            return top
    return None


def _check_top_level(state, marg):
    """Raise ValueError unless ``marg`` is a whole variable of ``state.variables``."""
    if not _in_state(state, marg):
        owner = _find_owner(state, marg)
        if owner is not None:
            raise ValueError(f"marginalize: {marg!r} is a sub-variable of "
                             f"{state.variable_name(owner)}; only whole variables can be "
                             "marginalized")
        raise ValueError(f"marginalize: {marg!r} is not a variable of the state")


@functools.lru_cache(maxsize=None)
def _stacked_kind(cls):
    """``STACKED_KIND`` of a variable class, or None when a class on its MRO below the one that
    declares it changes ``update`` / ``update_trusted`` / ``_adopt_targets`` (it is then updated on
    its own)."""
    for base in cls.__mro__:
        if "STACKED_KIND" in base.__dict__:
            kind = base.__dict__["STACKED_KIND"]
            same = all(getattr(cls, n) is getattr(base, n)
                       for n in ("update", "update_trusted", "_adopt_targets"))
            return kind if same else None
    return None


class _CorrectionLayout:
    """Where every variable's value sits in the stacked values and its error in ``dx``:
    additive segments ``(value offset, dx offset, length)`` and quaternions
    ``(value offset, dx offset)`` for :func:`kernels.stacked_correction`, and the targets of
    the corrected slices (:meth:`Type._adopt_targets`)."""

    __slots__ = ("key", "stacked", "others", "seg_val", "seg_dx", "seg_len",
                 "quat_val", "quat_dx", "value_targets", "rot_targets", "_lists", "_pos")

    def __init__(self, variables, key):
        self.stacked, self.others = [], []
        self.value_targets, self.rot_targets = [], []
        self._lists = ([], [], [], [], [])   # seg_val, seg_dx, seg_len, quat_val, quat_dx
        self._pos = 0
        self.extend(variables, key)

    def extend(self, variables, key):
        """Append ``variables`` (after the ones already laid out, e.g. a new SLAM landmark):
        the layout is extended in place, not rebuilt; ``key`` is the new cache key."""
        self.key = key
        seg_val, seg_dx, seg_len, quat_val, quat_dx = self._lists
        pos = self._pos
        for var in variables:
            kind = _stacked_kind(type(var))
            n_val, i0, size = var._value_len, var._id, var._size
            if kind == "vec" and n_val == size:
                k = -1
                seg_val.append(pos)
                seg_dx.append(i0)
                seg_len.append(size)
            elif kind == "quat" and n_val == size + 1:
                k = len(quat_val)
                quat_val.append(pos)
                quat_dx.append(i0)
                if size > 3:
                    seg_val.append(pos + 4)
                    seg_dx.append(i0 + 3)
                    seg_len.append(size - 3)
            else:
                self.others.append(var)
                continue
            self.stacked.append(var)
            values, rots = var._adopt_targets(pos)
            self.value_targets.extend(values)
            self.rot_targets.extend((obj, k) for obj in rots)
            pos += n_val
        self._pos = pos
        self.seg_val = np.array(seg_val, dtype=np.int64)
        self.seg_dx = np.array(seg_dx, dtype=np.int64)
        self.seg_len = np.array(seg_len, dtype=np.int64)
        self.quat_val = np.array(quat_val, dtype=np.int64)
        self.quat_dx = np.array(quat_dx, dtype=np.int64)


_layout_cache = [None]


def _correction_layout(variables):
    """The :class:`_CorrectionLayout` of ``variables`` (rebuilt when a variable, its id or the
    order changes)."""
    # The layout holds the variables, so their id() cannot be reused while it is cached.
    key = (tuple(map(id, variables)), tuple(map(_ID, variables)))
    lay = _layout_cache[0]
    if lay is None or lay.key != key:
        n = 0 if lay is None else len(lay.key[0])
        if 0 < n < len(key[0]) and key[0][:n] == lay.key[0] and key[1][:n] == lay.key[1]:
            lay.extend(variables[n:], key)   # variables appended
        else:
            lay = _CorrectionLayout(variables, key)
        _layout_cache[0] = lay
    return lay


class StateHelper:
    """Static EKF helpers (names follow OpenVINS's StateHelper)."""

    _check_row = [0]  # first row of the next cheap symmetry check (rotates over the matrix)

    # ------------------------------------------------------------------ health
    @staticmethod
    def check_covariance(state, where="", full=False):
        """Raise :class:`CovarianceError` if the covariance has a non-finite entry, a negative
        diagonal or an asymmetry beyond ``SYMMETRY_REL_TOL`` (relative).

        The whole diagonal is always checked; symmetry and finiteness of off-diagonal entries on
        8 rows, or on all rows with ``full=True``. The 8 rows rotate over the matrix from call
        to call (every row is checked within ``n / 8`` calls), cheaper than a random draw.
        """
        P = state.Cov
        n = P.shape[0]
        if P.ndim != 2 or P.shape[1] != n:
            raise CovarianceError("shape", 0, 0, "state", where, f"Cov has shape {P.shape}")
        if full or n <= 8:
            rows = np.arange(n, dtype=np.int64)
        else:
            r0 = StateHelper._check_row[0] % n
            StateHelper._check_row[0] = r0 + 8
            rows = np.arange(r0, r0 + 8, dtype=np.int64)
            rows[rows >= n] -= n
        code, i, j = kernels.covariance_health(np.ascontiguousarray(P), rows, SYMMETRY_REL_TOL)
        if code != 0:
            var = state.variable_at_row(i)
            name = state.variable_name(var) if var is not None else "no variable"
            raise CovarianceError(_CHECK_NAMES[code], i, j, name, where,
                                  f"P[{i},{j}]={P[i, j]!r}, P[{j},{i}]={P[j, i]!r}")

    # ------------------------------------------------------------------ propagation
    @staticmethod
    def EKFPropagation(state, order_NEW, order_OLD, Phi, Q):
        """General linear propagation: new-order error = Phi (old-order error) + noise(Q).

        ``Phi`` is (sum of new sizes) x (sum of old sizes); ``Q`` is the new-order noise. The
        variables in ``order_NEW`` must already be in the covariance (they are overwritten,
        with their cross-covariances to every other variable).
        """
        idx_new = _indices(order_NEW, "EKFPropagation(order_NEW)")
        idx_old = _indices(order_OLD, "EKFPropagation(order_OLD)")
        Phi = np.asarray(Phi, dtype=np.float64)
        Q = np.asarray(Q, dtype=np.float64)
        if Phi.shape != (idx_new.size, idx_old.size):
            raise ValueError(f"EKFPropagation: Phi must be {(idx_new.size, idx_old.size)}, "
                             f"got {Phi.shape}")
        if Q.shape != (idx_new.size, idx_new.size):
            raise ValueError(f"EKFPropagation: Q must be {(idx_new.size, idx_new.size)}, "
                             f"got {Q.shape}")
        P = state.Cov
        cov_phiT = P[:, idx_old] @ Phi.T                 # n x new
        new_block = Phi @ cov_phiT[idx_old, :] + Q
        P[idx_new, :] = cov_phiT.T
        P[:, idx_new] = cov_phiT
        P[np.ix_(idx_new, idx_new)] = 0.5 * (new_block + new_block.T)
        StateHelper.check_covariance(state, "EKFPropagation")

    # ------------------------------------------------------------------ update
    @staticmethod
    def EKFUpdate(state, H_order, H, res, R, observe_gain=None):
        """EKF update with a Jacobian ``H`` whose columns are the variables of ``H_order``.

        ``P H^T`` is formed from the touched columns only; the covariance update
        ``P -= P H^T S^-1 H P`` is written as ``W W^T`` with ``W = P H^T L^-T`` (``S = L L^T``),
        symmetric by construction. The correction is applied to every variable in
        ``state.variables`` (and camera objects are refreshed when intrinsics are estimated).

        ``observe_gain(W, z)`` (optional), with ``z = L^-1 res`` (the correction is ``W z``),
        sees the update's factorization before it is applied; when it returns True it has
        changed ``state.Cov`` (the innovation monitor's recovery) and the gain is formed again.
        """
        idx, runs = _index_runs(H_order, "EKFUpdate(H_order)")
        H = np.atleast_2d(np.asarray(H, dtype=np.float64))
        res = np.asarray(res, dtype=np.float64).reshape(-1)
        R = np.atleast_2d(np.asarray(R, dtype=np.float64))
        m = res.shape[0]
        if H.shape != (m, idx.size):
            raise ValueError(f"EKFUpdate: H must be {(m, idx.size)} (rows of res x H_order "
                             f"sizes), got {H.shape}")
        if R.shape != (m, m):
            raise ValueError(f"EKFUpdate: R must be {(m, m)}, got {R.shape}")
        if not (np.isfinite(H).all() and np.isfinite(res).all() and np.isfinite(R).all()):
            raise ValueError("EKFUpdate: H, res or R contains a non-finite value")
        W, z = StateHelper._gain(state.Cov, idx, H, res, R, runs)
        if observe_gain is not None and observe_gain(W, z):
            W, z = StateHelper._gain(state.Cov, idx, H, res, R, runs)
        dx = W @ z
        state.Cov -= W @ W.T
        StateHelper.check_covariance(state, "EKFUpdate")
        StateHelper._apply_correction(state, dx)

    @staticmethod
    def _gain(P, idx, H, res, R, runs=False):
        """``(W, z)``: ``W = P H^T L^-T`` (n x m) and ``z = L^-1 res`` with ``L L^T = S``."""
        M = _columns(P, idx, runs) @ H.T             # P H^T  (n x m)
        S = H @ _rows(M, idx, runs) + R
        S = 0.5 * (S + S.T)
        try:
            L = np.linalg.cholesky(S)
        except np.linalg.LinAlgError as exc:
            raise CovarianceError("innovation not positive definite", 0, 0, "EKFUpdate",
                                  "EKFUpdate", str(exc)) from exc
        return _solve_lower(L, M.T).T, _solve_lower(L, res)

    @staticmethod
    def _apply_correction(state, dx):
        """``var.update(dx[var.id:var.id + var.size])`` for every variable of the state, done
        on the stacked values at once: one kernel adds the additive entries and corrects all
        quaternions (:func:`kernels.stacked_correction`), then every variable takes its slice
        of the result (same numbers as the per-variable updates)."""
        if not np.isfinite(dx).all():
            raise ValueError("EKFUpdate: the state correction is not finite")
        lay = _correction_layout(state.variables)
        if lay.stacked:
            values = np.concatenate([var._value for var in lay.stacked])
            R = kernels.stacked_correction(values, dx, lay.seg_val, lay.seg_dx, lay.seg_len,
                                           lay.quat_val, lay.quat_dx)
            values.setflags(write=False)
            R.setflags(write=False)
            # every variable (and sub-variable) takes its slice: lay.value_targets / rot_targets
            for obj, v0, v1 in lay.value_targets:
                obj._value = values[v0:v1]
            for obj, k in lay.rot_targets:
                obj._R = R[k]
        for var in lay.others:
            var.update_trusted(dx[var.id:var.id + var.size])
        if state.options.do_calib_camera_intrinsics:
            for cid, intr in state.cam_intrinsics.items():
                state.cam_intrinsics_cameras[cid].set_value(intr.value)

    # ------------------------------------------------------------------ covariance access
    @staticmethod
    def get_marginal_covariance(state, small_variables):
        """Covariance of the listed variables (in the given order)."""
        idx, runs = _index_runs(small_variables, "get_marginal_covariance")
        return _square_block(state.Cov, idx, runs)

    # ------------------------------------------------------------------ structure
    @staticmethod
    def marginalize(state, marg):
        """Remove a top-level variable from the covariance and from ``state.variables``."""
        _check_top_level(state, marg)
        StateHelper._remove(state, [marg])

    @staticmethod
    def marginalize_many(state, margs):
        """:meth:`marginalize` of several top-level variables at once: one copy of the kept
        blocks of the covariance (the same values as removing them one by one)."""
        margs = list(margs)
        for marg in margs:
            _check_top_level(state, marg)
        if len({id(m) for m in margs}) != len(margs):
            raise ValueError("marginalize: a variable is given twice")
        if margs:
            StateHelper._remove(state, margs)

    @staticmethod
    def _remove(state, margs):
        """Drop the (checked, distinct) top-level variables ``margs``: the kept runs of the
        covariance between their blocks copied (:func:`_copy_runs`), the later variables'
        ids shifted down by the sizes removed before them."""
        n = state.Cov.shape[0]
        removed = sorted((m.id, m.size) for m in margs)
        runs, a, o = [], 0, 0   # kept runs [a, i0): (position in the result, first, length)
        for i0, size in removed + [(n, 0)]:
            if i0 > a:
                runs.append((o, a, i0 - a))
                o += i0 - a
            a = i0 + size
        state.Cov = _copy_runs(state.Cov, runs, o)
        gone = {id(m) for m in margs}
        starts = [i0 for i0, _ in removed]
        shift = list(itertools.accumulate(size for _, size in removed))
        remaining = []
        for var in state.variables:
            if id(var) in gone:
                continue
            k = bisect.bisect_left(starts, var.id)   # removed blocks before this variable
            if k:
                var.set_local_id(var.id - shift[k - 1])
            remaining.append(var)
        state.variables = remaining
        for marg in margs:
            marg.set_local_id(-1)

    @staticmethod
    def clone(state, variable_to_clone):
        """Stochastic clone: append a copy of the variable (or sub-variable) with its full
        cross-covariance; returns the new variable (already in ``state.variables``)."""
        owner = _find_owner(state, variable_to_clone)
        if owner is None:
            raise ValueError(f"clone: {variable_to_clone!r} is not (part of) a variable of the state")
        i0, size = variable_to_clone.id, variable_to_clone.size
        n = state.Cov.shape[0]
        P = np.empty((n + size, n + size))
        P[:n, :n] = state.Cov
        P[n:, :n] = state.Cov[i0:i0 + size, :]
        P[:n, n:] = state.Cov[:, i0:i0 + size]
        P[n:, n:] = state.Cov[i0:i0 + size, i0:i0 + size]
        state.Cov = P
        new_var = variable_to_clone.clone()
        new_var.set_local_id(n)
        state.variables.append(new_var)
        return new_var

    @staticmethod
    def initialize(state, new_variable, H_order, H_R, H_L, R, res, chi_2_mult):
        """Delayed initialization of ``new_variable`` from ``res = H_R x~ + H_L f~ + n``.

        Givens QR on ``H_L`` splits the system into the invertible part (first ``size`` rows)
        and the remaining rows, which do not depend on the new variable. The remaining rows must
        pass a chi2 test (95th percentile of chi2(rows) times ``chi_2_mult``); then the variable
        is added with :meth:`initialize_invertible` and the remaining rows update the state.
        ``R`` must be isotropic (``sigma^2 I``), as the rotations then leave it unchanged.
        Returns False (state untouched) when the chi2 test fails.
        """
        idx, runs = _index_runs(H_order, "initialize(H_order)")
        split = StateHelper._init_split(state, new_variable, idx, H_R, H_L, R, res)
        H_x_init, H_f_init, res_init, H_up, res_up, sigma2 = split
        if H_up.shape[0] > 0 and not StateHelper._init_chi2(
                _square_block(state.Cov, idx, runs), H_up, res_up, sigma2, chi_2_mult):
            return False
        StateHelper.initialize_invertible(state, new_variable, H_order, H_x_init, H_f_init,
                                          sigma2 * np.eye(new_variable.size), res_init)
        if H_up.shape[0] > 0:
            StateHelper.EKFUpdate(state, H_order, H_up, res_up, sigma2 * np.eye(H_up.shape[0]))
        return True

    @staticmethod
    def initialize_batch(state, items, H_order):
        """Delayed initialization of several new variables at once (one covariance growth and
        one EKF update), each from its own system ``res_i = H_R_i x~ + H_L_i f_i~ + n_i``.

        ``items``: ``(new_variable, H_R, H_L, R, res, chi_2_mult)`` as for :meth:`initialize`
        (``R_i = sigma_i^2 I``; the noises of different items independent). Every system is
        split by its own Givens QR and gated by the chi2 test of its remaining rows against the
        covariance *before* the batch (the sequential :meth:`initialize` calls test each one
        after the previous variables' updates). The accepted ones are added together by
        :meth:`initialize_invertible_batch` (their invertible rows stacked, ``H_L`` block
        diagonal), then one EKF update with all their remaining rows stacked (noise
        ``diag(sigma_i^2 I)``). For a linear model at one linearization point this is the same
        posterior as the sequential calls: both are the exact linear-Gaussian posterior of the
        same rows with a diffuse prior on each new variable, and the rows of different items
        have independent noise, so the order of processing does not matter.

        Returns one bool per item (False: rejected, not added).
        """
        idx, runs = _index_runs(H_order, "initialize_batch(H_order)")
        P_small = None
        accepted, ok = [], []
        for var, H_R, H_L, R, res, chi_2_mult in items:
            H_x_init, H_f_init, res_init, H_up, res_up, sigma2 = StateHelper._init_split(
                state, var, idx, H_R, H_L, R, res)
            if H_up.shape[0] > 0:
                if P_small is None:
                    P_small = _square_block(state.Cov, idx, runs)
                if not StateHelper._init_chi2(P_small, H_up, res_up, sigma2, chi_2_mult):
                    ok.append(False)
                    continue
            if any(a[0] is var for a in accepted):
                raise ValueError("initialize_batch: a variable is given twice")
            ok.append(True)
            accepted.append((var, H_x_init, H_f_init, res_init, H_up, res_up, sigma2))
        if not accepted:
            return ok
        sig_init = np.concatenate([np.full(a[0].size, a[6]) for a in accepted])
        StateHelper.initialize_invertible_batch(
            state, [a[0] for a in accepted], H_order, np.vstack([a[1] for a in accepted]),
            [a[2] for a in accepted], np.diag(sig_init), np.concatenate([a[3] for a in accepted]))
        H_up = np.vstack([a[4] for a in accepted])
        if H_up.shape[0] > 0:
            res_up = np.concatenate([a[5] for a in accepted])
            R_up = np.concatenate([np.full(a[5].size, a[6]) for a in accepted])
            StateHelper.EKFUpdate(state, H_order, H_up, res_up, np.diag(R_up))
        return ok

    @staticmethod
    def _init_split(state, new_variable, idx, H_R, H_L, R, res):
        """Validate one delayed-initialization system and split it by a Givens QR of ``H_L``:
        ``(H_x_init, H_f_init, res_init, H_up, res_up, sigma2)`` (invertible rows, remaining
        rows free of the new variable, the isotropic noise variance)."""
        if _in_state(state, new_variable):
            raise ValueError("initialize: the variable is already in the state")
        H_R = np.array(H_R, dtype=np.float64, order="C")
        H_L = np.array(H_L, dtype=np.float64, order="C")
        res = np.array(res, dtype=np.float64).reshape(-1)
        R = np.atleast_2d(np.asarray(R, dtype=np.float64))
        m = res.shape[0]
        nf = new_variable.size
        if H_L.shape != (m, nf):
            raise ValueError(f"initialize: H_L must be {(m, nf)}, got {H_L.shape}")
        if H_R.shape[0] != m:
            raise ValueError(f"initialize: H_R must have {m} rows, got {H_R.shape}")
        if m < nf:
            raise ValueError(f"initialize: need at least {nf} rows, got {m}")
        if R.shape != (m, m) or not np.array_equal(R, R[0, 0] * np.eye(m)):
            raise ValueError("initialize: R must be isotropic sigma^2 I of size "
                             f"{(m, m)} (got shape {R.shape})")
        if H_R.shape[1] != idx.size:
            raise ValueError(f"initialize: H_R must have {idx.size} columns, got {H_R.shape[1]}")
        givens_qr_inplace(H_L, H_R, res)
        return H_R[:nf], H_L[:nf, :nf], res[:nf], H_R[nf:], res[nf:], float(R[0, 0])

    @staticmethod
    def _init_chi2(P_small, H_up, res_up, sigma2, chi_2_mult):
        """The delayed initialization's chi2 gate on the remaining rows (covariance of the
        columns ``P_small``): True when ``res^T S^-1 res <= chi_2_mult * chi2_95(rows)``."""
        S = H_up @ P_small @ H_up.T + sigma2 * np.eye(H_up.shape[0])
        chi2 = float(res_up @ np.linalg.solve(S, res_up))
        return not chi2 > chi_2_mult * chi2_threshold(H_up.shape[0])

    @staticmethod
    def initialize_invertible(state, new_variable, H_order, H_R, H_L, R, res):
        """Add ``new_variable`` from a square invertible system ``res = H_R x~ + H_L f~ + n``:
        ``P_ff = H_L^-1 (H_R P H_R^T + R) H_L^-T``, ``P_xf = -P H_R^T H_L^-T``, and
        ``f <- f + H_L^-1 res``. Any SPD ``R`` is accepted here (no isotropy needed)."""
        H_L = np.atleast_2d(np.asarray(H_L, dtype=np.float64))
        StateHelper.initialize_invertible_batch(state, [new_variable], H_order, H_R, [H_L], R,
                                                res)

    @staticmethod
    def initialize_invertible_batch(state, new_variables, H_order, H_R, H_L_blocks, R, res):
        """:meth:`initialize_invertible` of several new variables ``f = [f_1; ...; f_K]`` at
        once (appended in that order, one covariance growth): ``H_L`` is block diagonal with
        the square invertible ``H_L_blocks[i]`` (``f_i``'s rows), ``H_R`` the stacked rows
        over ``H_order``, ``R`` their joint noise (any SPD matrix). The formulas are those of
        one variable with ``H_L^-1 = diag(H_L_i^-1)``; with a block-diagonal ``R`` the blocks
        ``P_{f_i f_j}`` are the cross terms the sequential growths would give."""
        new_variables = list(new_variables)
        present = set(map(id, state.variables))
        if any(id(var) in present for var in new_variables):
            raise ValueError("initialize_invertible: the variable is already in the state")
        idx, runs = _index_runs(H_order, "initialize_invertible(H_order)")
        H_R = np.atleast_2d(np.asarray(H_R, dtype=np.float64))
        res = np.asarray(res, dtype=np.float64).reshape(-1)
        R = np.atleast_2d(np.asarray(R, dtype=np.float64))
        sizes = [var.size for var in new_variables]
        nf = sum(sizes)
        H_Linv = np.zeros((nf, nf))
        o = 0
        for var, H_L, k in zip(new_variables, H_L_blocks, sizes):
            H_L = np.atleast_2d(np.asarray(H_L, dtype=np.float64))
            if H_L.shape != (k, k):
                raise ValueError(f"initialize_invertible: H_L must be {(k, k)}, got {H_L.shape}")
            H_Linv[o:o + k, o:o + k] = np.linalg.inv(H_L)
            o += k
        if H_R.shape != (nf, idx.size) or res.shape[0] != nf or R.shape != (nf, nf):
            raise ValueError(f"initialize_invertible: shapes H_R {H_R.shape}, res {res.shape}, "
                             f"R {R.shape} do not match ({nf}, {idx.size})")
        P = state.Cov
        n = P.shape[0]
        M_a = _columns(P, idx, runs) @ H_R.T          # n x nf
        M = H_R @ _rows(M_a, idx, runs) + R
        P_LL = H_Linv @ M @ H_Linv.T
        P_new = np.empty((n + nf, n + nf))
        P_new[:n, :n] = P
        P_new[:n, n:] = -M_a @ H_Linv.T
        P_new[n:, :n] = P_new[:n, n:].T
        P_new[n:, n:] = 0.5 * (P_LL + P_LL.T)
        state.Cov = P_new
        df = H_Linv @ res
        o = n
        for var, k in zip(new_variables, sizes):
            var.update(df[o - n:o - n + k])
            var.set_local_id(o)
            state.variables.append(var)
            o += k
        StateHelper.check_covariance(state, "initialize_invertible")

    # ------------------------------------------------------------------ clones
    @staticmethod
    def augment_clone(state, last_w):
        """Clone the IMU pose at ``state.timestamp`` into ``clones_IMU[state.timestamp]``.

        With time-offset calibration the clone depends on the offset:
        ``d clone / d t_d = [last_w (bias-corrected angular velocity); v_IinG]``.
        """
        if state.timestamp in state.clones_IMU:
            raise ValueError(f"augment_clone: a clone at time {state.timestamp} already exists")
        pose = StateHelper.clone(state, state.imu.pose())
        state.clones_IMU[state.timestamp] = pose
        if state.options.do_calib_camera_timeoffset:
            dnc_dt = np.concatenate([np.asarray(last_w, dtype=np.float64).reshape(3),
                                     state.imu.vel()])
            P = state.Cov
            tid = state.calib_dt_CAMtoIMU.id
            i0 = pose.id
            P[:, i0:i0 + 6] += np.outer(P[:, tid], dnc_dt)
            P[i0:i0 + 6, :] += np.outer(dnc_dt, P[tid, :])
        StateHelper.check_covariance(state, "augment_clone")
        return pose

    @staticmethod
    def marginalize_old_clone(state):
        """Marginalize the oldest clone when there are more than ``max_clone_size``."""
        if len(state.clones_IMU) > state.options.max_clone_size:
            t_old = state.margtimestep()
            StateHelper.marginalize(state, state.clones_IMU[t_old])
            del state.clones_IMU[t_old]

    @staticmethod
    def is_aruco_feature(state, featid, use_aruco):
        """Whether ``featid`` is an ArUco tag corner: only when ``use_aruco`` (tracker option),
        and then the ids below ``4 * max_aruco_features`` (4 corners a tag). Without ArUco,
        natural features may use any id (our trackers and the simulator start at 0 / 1)."""
        return bool(use_aruco) and featid < 4 * state.options.max_aruco_features

    @staticmethod
    def marginalize_slam(state, *, use_aruco):
        """Marginalize the SLAM landmarks flagged ``should_marg``; ArUco tags
        (:meth:`is_aruco_feature`, only with ``use_aruco``) are never marginalized."""
        lost = [featid for featid, lm in state.features_SLAM.items()
                if lm.should_marg and not StateHelper.is_aruco_feature(state, lm.featid,
                                                                       use_aruco)]
        StateHelper.marginalize_many(state, [state.features_SLAM[f] for f in lost])
        for featid in lost:
            del state.features_SLAM[featid]
