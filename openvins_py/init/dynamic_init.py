"""Dynamic initializer (initialization report): linear system, QCLS, recovery, MLE, covariance.

Steps of :meth:`DynamicInitializer.initialize`:
1. pick ``init_dyn_num_pose`` frames evenly spaced over the last ``init_window_time`` seconds
   and the features seen in enough of them (at most ``init_max_features``, longest tracks
   first); require ``init_dyn_min_deg`` of rotation: the largest net rotation from the first
   frame to another (gyro integration at the prior bias; OpenVINS sums ``|w| dt`` instead);
2. preintegrate from the first frame at the prior biases (Sections 3.1, 4.1);
3. stack Eq. (30) over every observation, solve the gravity-magnitude-constrained least
   squares (Section 3.5, :mod:`.qcls`), recover every frame's state in the gravity-aligned
   frame (Eqs. 45-51);
4. refine by MLE (Section 4, :mod:`.mle`), invert the information (with the priors of
   Section 4.3), check the reciprocal condition number and inflate the IMU covariance.
"""
import time
from contextlib import contextmanager

import numba
import numpy as np

from ..cam.kernels import MODEL_EQUI, MODEL_RADTAN
from ..utils.quat_ops import exp_so3, log_so3, quat_2_rot, rot_2_quat, skew_x
from . import kernels as K
from .mle import MleCalibration, MleProblem, information_covariance, levenberg_marquardt
from .qcls import gravity_aligned_rotation, solve_qcls
from .result import InitResult
from .static_init import _check_imu

_MODEL_CODES = {"radtan": MODEL_RADTAN, "pinhole": MODEL_RADTAN, "equidistant": MODEL_EQUI,
                "fisheye": MODEL_EQUI}
# Two camera timestamps closer than this are the same frame [s].
_TIME_TOL = 1e-6
# Consistency gate of the MLE: a window is accepted only if its final cost (sum of the squared
# whitened residuals, priors included) is below this upper percentile of chi2 with
# (residuals - states) dof. A stop on the time budget in the middle of the descent, or a wrong
# local minimum, leaves a cost above it (unseen handheld_walk_s100 under load: 528.6 against a
# bound of 517.3 for 445 dof after 9 iterations, speed 0.49x the truth; 447.7 once converged,
# speed 0.99x): the initializer then
# tries again at the next frame instead of handing a wrong scale to the filter.
MLE_COST_PERCENTILE_Z = 2.326  # standard normal quantile of the 99 % bound


# Observations per Numba thread below which the MLE's camera factors run on one thread. Each
# costs ~4 us; on this 2-core machine under load a parallel call waits 15-25 ms for its second
# thread, so 2 threads were 5-15x slower at OpenVINS's sizes (300-1000 observations), about
# even at 3000 and 1.2x faster at 10000 (benchmarks/bench_init_mle.py, docs/zupt_and_init.md).
MLE_OBS_PER_THREAD = 4000


def mle_thread_count(max_threads, n_obs):
    """Numba threads for the MLE's camera factors: ``init_dyn_mle_max_threads``, bounded by
    ``numba.config.NUMBA_NUM_THREADS`` (the CPUs, or the environment variable) and by one
    thread per ``MLE_OBS_PER_THREAD`` observations (at least 1)."""
    return max(1, min(int(max_threads), int(numba.config.NUMBA_NUM_THREADS),
                      int(n_obs) // MLE_OBS_PER_THREAD))


@contextmanager
def mle_threads(n):
    """Run with ``n`` Numba threads (at most ``NUMBA_NUM_THREADS``), the caller's count restored
    afterwards. The parallel kernels split the observations among the threads without float
    reductions, so the result is the same for any count. With one thread the serial kernels
    run and Numba's threading layer is not touched (not even launched)."""
    n = max(1, min(int(n), int(numba.config.NUMBA_NUM_THREADS)))
    if n == 1:
        yield 1
        return
    prev = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        yield n
    finally:
        numba.set_num_threads(prev)


def capped_inflation(B_raw, factor, cap):
    """``factor * B_raw`` with its eigenvalues limited to ``cap`` (never below ``B_raw``'s own):
    ``V diag(max(l, min(factor l, cap))) V^T`` for ``B_raw = V diag(l) V^T``. The result is
    ``>= B_raw`` in the Loewner order, so the joint covariance stays positive definite."""
    B_raw = 0.5 * (B_raw + B_raw.T)
    lam, V = np.linalg.eigh(B_raw)
    lam = np.maximum(lam, np.minimum(factor * lam, cap))
    return (V * lam) @ V.T


def relative_scale_std(p_first, p_last, cov, last):
    """Relative std of the scale: std of the displacement ``d = p_last - p_first`` along
    itself over ``|d|``, ``sqrt(u^T C u) / |d|`` with ``u = d / |d|`` and ``C`` the covariance of
    ``d`` from the clones' joint covariance ``cov`` (positions at columns ``3:6`` and
    ``last + 3:last + 6``). A scale error ``s`` moves the last pose by ``s d`` from the first (the
    gauge anchor), so this is the std of ``s``."""
    d = np.asarray(p_last, dtype=np.float64) - np.asarray(p_first, dtype=np.float64)
    n = float(np.linalg.norm(d))
    if n <= 0.0:
        return float("inf")
    u = d / n
    a, b = slice(3, 6), slice(last + 3, last + 6)
    C = cov[b, b] + cov[a, a] - cov[b, a] - cov[a, b]
    return float(np.sqrt(max(u @ C @ u, 0.0)) / n)


def chi2_upper_bound(dof, z=MLE_COST_PERCENTILE_Z):
    """Upper chi2 percentile by the Wilson-Hilferty approximation (relative error < 1e-3 for
    ``dof >= 30``, the MLE has hundreds): ``dof (1 - 2/(9 dof) + z sqrt(2/(9 dof)))^3``."""
    k = float(dof)
    c = 2.0 / (9.0 * k)
    return k * (1.0 - c + z * c ** 0.5) ** 3


def _shift_to_refined_offset(problem, x, cols, dtd, imu, frame_t, gravity_mag):
    """States moved from the clone times ``t_k`` to ``t_k + dtd`` (``dtd``: the MLE's change of
    the time offset), and the Jacobian ``G`` of the hand-over errors (rows: the IMU at the
    newest clone, then every clone's pose, then the calibration; as ``cols``) w.r.t. the MLE
    error state.

    The poses follow the MLE's camera model (:func:`kernels.camera_factors_calib`):
    ``R' = exp(-w dtd) R``, ``p' = p + dtd v``, with ``w`` the clone's angular rate
    (``problem.w_I``); the newest state's velocity ``v' = v + dtd a`` with
    ``a = R^T (a_m - b_a) - g``. Errors: ``dtheta' = exp(-w dtd) dtheta + w d(t_d)``,
    ``dp' = dp + dtd dv + v d(t_d)``, ``dv' = dv + a d(t_d) - dtd R^T ([a_m - b_a]x dtheta +
    db_a)``; the biases and the calibration are unchanged."""
    C = problem.C
    td = problem.td_col
    G = np.zeros((cols.size, problem.n_x))
    G[np.arange(cols.size), cols] = 1.0
    out = {key: val.copy() for key, val in x.items()}
    g_vec = np.array([0.0, 0.0, float(gravity_mag)])
    last = C - 1
    for k in range(C):
        w = problem.w_I[k]
        E = exp_so3(np.ascontiguousarray(-dtd * w))
        R, v = x["R"][k], x["v"][k]
        out["R"][k] = E @ R
        out["p"][k] = x["p"][k] + dtd * v
        u = K.interpolate_imu(imu, float(frame_t[k]))[4:7] - x["ba"][k]
        a = R.T @ u - g_vec
        out["v"][k] = v + dtd * a
        c = 15 * k
        rows = [15 + 6 * k] + ([0] if k == last else [])
        for r in rows:
            G[r:r + 3, c:c + 3] = E
            G[r:r + 3, td] = w
            G[r + 3:r + 6, c + 6:c + 9] = dtd * np.eye(3)
            G[r + 3:r + 6, td] = v
        if k == last:
            G[6:9, td] = a
            G[6:9, c:c + 3] = -dtd * R.T @ skew_x(u)
            G[6:9, c + 12:c + 15] = -dtd * R.T
    return out, G


def _state16(R_GtoI, p, v, bg, ba):
    out = np.empty(16)
    out[0:4] = rot_2_quat(np.ascontiguousarray(R_GtoI))
    out[4:7] = p
    out[7:10] = v
    out[10:13] = bg
    out[13:16] = ba
    return out


class DynamicInitializer:
    """Visual-inertial initialization while moving (see module doc).

    ``options``: :class:`~openvins_py.init.options.InitializerOptions` (cameras, noises,
    gravity, ``init_*`` keys). Extra knobs: ``min_features`` (fewest features to try),
    ``min_frames_per_feature`` (selected frames a feature must be seen in; default
    ``max(2, init_dyn_num_pose // 2)``) and the MLE prior standard deviations
    ``prior_sigma_gauge`` (yaw and position of the first clone, Section 4.3),
    ``prior_sigma_bg``, ``prior_sigma_ba`` (biases around ``init_dyn_bias_g/a``; default the
    options' ``init_dyn_prior_sigma_bg/ba``).

    ``init_dyn_mle_opt_calib``: the MLE also optimizes every camera's extrinsics and
    intrinsics and the time offset (:class:`~.mle.MleCalibration`), with priors at the given
    calibration (``options.cameras``, ``time_offset``) and the options' ``prior_std_*``. The
    result then carries the refined calibration (``InitResult.calibration``) and its joint
    covariance with the IMU and clones (blocks appended to ``clone_covariance``); its states
    are moved from the clone times ``t_cam + time_offset`` to ``t_cam + t_d`` with the refined
    offset ``t_d`` (first order, the MLE's own camera-time model), so that their camera-clock
    times stay the image times.
    """

    def __init__(self, options, min_features=8, min_frames_per_feature=None,
                 prior_sigma_gauge=1e-5, prior_sigma_bg=None, prior_sigma_ba=None):
        self.options = options
        self.min_features = int(min_features)
        num_pose = int(options.init_dyn_num_pose)
        if num_pose < 3:
            raise ValueError(f"DynamicInitializer: init_dyn_num_pose must be >= 3, got {num_pose}")
        self.min_frames_per_feature = (max(2, num_pose // 2) if min_frames_per_feature is None
                                       else int(min_frames_per_feature))
        self.prior_sigma_gauge = float(prior_sigma_gauge)
        self.prior_sigma_bg = float(options.init_dyn_prior_sigma_bg if prior_sigma_bg is None
                                    else prior_sigma_bg)
        self.prior_sigma_ba = float(options.init_dyn_prior_sigma_ba if prior_sigma_ba is None
                                    else prior_sigma_ba)
        self.reason = ""
        self._cams = None
        self.last_problem = self.last_solution = None

    # ------------------------------------------------------------------ calibration
    def _camera_arrays(self):
        if self._cams is None:
            cams = self.options.cameras
            if not cams:
                raise ValueError("DynamicInitializer: options.cameras is empty (need the "
                                 "camera calibration to use feature tracks)")
            n = len(cams)
            R_ItoC = np.zeros((n, 3, 3))
            p_IinC = np.zeros((n, 3))
            codes = np.zeros(n, dtype=np.int64)
            calibs = np.zeros((n, 8))
            for i, cam in enumerate(cams):
                key = str(cam.model).strip().lower()
                if key not in _MODEL_CODES:
                    raise ValueError(f"DynamicInitializer: camera {i} has unknown model "
                                     f"{cam.model!r}; valid: {sorted(_MODEL_CODES)}")
                R_ItoC[i] = quat_2_rot(np.asarray(cam.q_ItoC, dtype=np.float64))
                p_IinC[i] = np.asarray(cam.p_IinC, dtype=np.float64)
                codes[i] = _MODEL_CODES[key]
                calibs[i] = cam.calib8
            self._cams = (R_ItoC, p_IinC, codes, calibs)
        return self._cams

    # ------------------------------------------------------------------ helpers
    def _fail(self, reason):
        self.reason = reason
        return None

    @staticmethod
    def _flatten_features(features, time_offset, n_cams):
        fids, cams, ts, uvr, uvn = [], [], [], [], []
        fid_list = []
        for fi, (fid, per_cam) in enumerate(features.items()):
            fid_list.append(fid)
            for cam_id, obs in per_cam.items():
                if not 0 <= int(cam_id) < n_cams:
                    raise ValueError(f"DynamicInitializer: feature {fid!r} has camera id "
                                     f"{cam_id!r} but options.cameras has {n_cams} camera(s)")
                t, uv_raw, uv_norm = obs
                t = np.asarray(t, dtype=np.float64).reshape(-1)
                uv_raw = np.asarray(uv_raw, dtype=np.float64).reshape(-1, 2)
                uv_norm = np.asarray(uv_norm, dtype=np.float64).reshape(-1, 2)
                if not (t.shape[0] == uv_raw.shape[0] == uv_norm.shape[0]):
                    raise ValueError(f"DynamicInitializer: feature {fid!r} camera {cam_id}: "
                                     f"timestamps/uv_raw/uv_norm lengths differ")
                n = t.shape[0]
                fids.append(np.full(n, fi, dtype=np.int64))
                cams.append(np.full(n, int(cam_id), dtype=np.int64))
                ts.append(t + time_offset)
                uvr.append(uv_raw)
                uvn.append(uv_norm)
        if not ts:
            return fid_list, None
        return fid_list, (np.concatenate(fids), np.concatenate(cams), np.concatenate(ts),
                          np.concatenate(uvr), np.concatenate(uvn))

    def _select_frames(self, times, newest):
        """Evenly spaced frame times over the window, or a reason string."""
        opt = self.options
        P = int(opt.init_dyn_num_pose)
        W = float(opt.init_window_time)
        uniq = np.unique(times)
        # merge timestamps closer than the tolerance
        keep = np.concatenate([[True], np.diff(uniq) > _TIME_TOL])
        frames = uniq[keep]
        frames = frames[frames >= newest - W - _TIME_TOL]
        spacing = W / (P - 1)
        targets = newest - W + spacing * np.arange(P)
        chosen = []
        used = np.zeros(frames.size, dtype=bool)
        for tgt in targets:
            dist = np.abs(frames - tgt)
            dist[used] = np.inf
            i = int(np.argmin(dist)) if frames.size else -1
            if i < 0 or dist[i] > 0.5 * spacing:
                oldest = frames[0] if frames.size else newest
                return None, (f"not enough camera frames in the window: need {P} frames "
                              f"spaced {spacing:.2f} s over {W:.2f} s, have "
                              f"{newest - oldest:.2f} s of tracks")
            used[i] = True
            chosen.append(frames[i])
        return np.array(sorted(chosen)), ""

    # ------------------------------------------------------------------ main entry
    def initialize(self, imu_data, features, time_offset=0.0):
        """Try to initialize; return :class:`InitResult` or None (``self.reason`` says why).

        ``imu_data``: (N,7) ``[t, wx, wy, wz, ax, ay, az]``; ``features``:
        ``{featid: {cam_id: (timestamps (n,), uv_raw (n,2), uv_norm (n,2))}}`` in camera
        time; ``time_offset``: ``t_imu = t_cam + time_offset`` (Kalibr
        ``timeshift_cam_imu``). Returned times are IMU-clock times.
        """
        timing = {}
        t_begin = time.perf_counter()
        opt = self.options
        imu = _check_imu(imu_data, "DynamicInitializer.initialize")
        R_ItoC, p_IinC, codes, calibs = self._camera_arrays()
        fid_list, flat = self._flatten_features(features, float(time_offset), len(R_ItoC))
        if flat is None:
            return self._fail("no feature tracks")
        o_feat, o_cam, o_t, o_uvr, o_uvn = flat
        newest = float(o_t.max())
        if imu.shape[0] < 2 or imu[-1, 0] < newest - _TIME_TOL:
            return self._fail("waiting for IMU readings up to the newest frame")
        frame_t, why = self._select_frames(o_t, newest)
        if frame_t is None:
            return self._fail(why)
        if imu[0, 0] > frame_t[0] + _TIME_TOL:
            return self._fail(f"IMU starts {imu[0, 0] - frame_t[0]:.3f} s after the oldest "
                              f"frame of the window")
        P = frame_t.size
        # observations at the selected frames
        idx = np.clip(np.searchsorted(frame_t, o_t), 0, P - 1)
        idx_lo = np.clip(idx - 1, 0, P - 1)
        pick = np.where(np.abs(frame_t[idx_lo] - o_t) < np.abs(frame_t[idx] - o_t), idx_lo, idx)
        at_frame = np.abs(frame_t[pick] - o_t) <= _TIME_TOL
        o_frame = pick
        # features seen in enough selected frames, longest tracks first
        n_feat_all = len(fid_list)
        seen = np.zeros((n_feat_all, P), dtype=bool)
        seen[o_feat[at_frame], o_frame[at_frame]] = True
        n_frames_seen = seen.sum(axis=1)
        n_obs = np.bincount(o_feat[at_frame], minlength=n_feat_all)
        good = np.nonzero(n_frames_seen >= self.min_frames_per_feature)[0]
        order = sorted(good, key=lambda f: (-n_frames_seen[f], -n_obs[f], f))
        order = order[:int(opt.init_max_features)]
        if len(order) < self.min_features:
            return self._fail(f"too few features: {len(order)} seen in >= "
                              f"{self.min_frames_per_feature} of the {P} frames "
                              f"(need {self.min_features})")
        # IMU preintegration from the first frame at the prior biases
        bg0 = np.asarray(opt.init_dyn_bias_g, dtype=np.float64).reshape(3)
        ba0 = np.asarray(opt.init_dyn_bias_a, dtype=np.float64).reshape(3)
        nz = opt.imu_noises
        t_pre = time.perf_counter()
        dR_0k = np.zeros((P, 3, 3))
        alpha_0k = np.zeros((P, 3))
        beta_0k = np.zeros((P, 3))
        dR_0k[0] = np.eye(3)
        for k in range(1, P):
            seg = K.imu_segment(imu, frame_t[0], frame_t[k])
            out = K.preintegrate(seg, bg0, ba0, nz.sigma_w, nz.sigma_a, nz.sigma_wb,
                                 nz.sigma_ab, False)
            dR_0k[k], alpha_0k[k], beta_0k[k] = out[0], out[1], out[2]
        dt_0k = frame_t - frame_t[0]
        max_deg = max(np.degrees(np.linalg.norm(log_so3(dR_0k[k]))) for k in range(P))
        timing["preintegration"] = time.perf_counter() - t_pre
        if max_deg < opt.init_dyn_min_deg:
            return self._fail(f"not enough rotation: {max_deg:.1f} deg < init_dyn_min_deg "
                              f"{opt.init_dyn_min_deg:.1f} deg")
        # linear system over the chosen features (renumbered 0..N-1)
        t_lin = time.perf_counter()
        remap = -np.ones(n_feat_all, dtype=np.int64)
        remap[np.array(order)] = np.arange(len(order))
        use = at_frame & (remap[o_feat] >= 0)
        l_feat = np.ascontiguousarray(remap[o_feat[use]])
        l_frame = np.ascontiguousarray(o_frame[use])
        l_cam = np.ascontiguousarray(o_cam[use])
        l_uvn = np.ascontiguousarray(o_uvn[use])
        l_uvr = np.ascontiguousarray(o_uvr[use])
        N = len(order)
        A, b = K.build_linear_system(l_feat, l_frame, l_cam, l_uvn, dR_0k, alpha_0k, dt_0k,
                                     R_ItoC, p_IinC, N)
        A1, A2 = A[:, :-3], A[:, -3:]
        rdiag = np.abs(np.diag(np.linalg.qr(A1, mode='r')))
        if rdiag.min() <= 1e-10 * rdiag.max():
            return self._fail("linear system is rank deficient (features not constrained)")
        g = float(opt.gravity_mag)
        x1, g_inI0, lam, qinfo = solve_qcls(A1, A2, b, g)
        v_I0 = x1[0:3]
        pf_I0 = x1[3:].reshape(N, 3)
        # Eq. (45) then the gravity-aligned frame, Eqs. (46)-(51)
        R_GtoI0 = gravity_aligned_rotation(g_inI0)
        p_k = (v_I0[None, :] * dt_0k[:, None] - 0.5 * g_inI0[None, :] * dt_0k[:, None] ** 2
               + alpha_0k)
        v_k = v_I0[None, :] - g_inI0[None, :] * dt_0k[:, None] + beta_0k
        R_lin = np.einsum('kij,jl->kil', dR_0k, R_GtoI0)
        p_lin = p_k @ R_GtoI0  # (R_GtoI0^T p)^T
        v_lin = v_k @ R_GtoI0
        pf_lin = pf_I0 @ R_GtoI0
        timing["linear"] = time.perf_counter() - t_lin
        linear = {
            "timestamp": float(frame_t[-1]),
            "imu_state": _state16(R_lin[-1], p_lin[-1], v_lin[-1], bg0, ba0),
            "clone_states": {float(frame_t[k]): _state16(R_lin[k], p_lin[k], v_lin[k], bg0, ba0)
                             for k in range(P)},
            "g_inI0": g_inI0.copy(), "lambda": lam, "v_I0inI0": v_I0.copy(),
            "features": {fid_list[order[j]]: pf_lin[j].copy() for j in range(N)},
            "max_rotation_deg": max_deg, "num_features": N,
            "num_observations": int(l_feat.size), "qcls": qinfo,
        }
        # drop features the linear solution puts behind a camera
        depth = K.camera_depths(l_frame, l_feat, l_cam, R_lin, p_lin, pf_lin, R_ItoC, p_IinC)
        bad_feat = np.zeros(N, dtype=bool)
        bad_feat[l_feat[depth <= 0.05]] = True
        keep_feat = np.nonzero(~bad_feat)[0]
        if keep_feat.size < self.min_features:
            return self._fail(f"too few features in front of the cameras after the linear "
                              f"solve: {keep_feat.size} (need {self.min_features})")
        remap2 = -np.ones(N, dtype=np.int64)
        remap2[keep_feat] = np.arange(keep_feat.size)
        keep_obs = remap2[l_feat] >= 0
        m_feat = np.ascontiguousarray(remap2[l_feat[keep_obs]])
        m_frame = np.ascontiguousarray(l_frame[keep_obs])
        m_cam = np.ascontiguousarray(l_cam[keep_obs])
        m_uvr = np.ascontiguousarray(l_uvr[keep_obs])
        # MLE over clones, biases and features
        t_mle = time.perf_counter()
        preints = []
        for k in range(P - 1):
            seg = K.imu_segment(imu, frame_t[k], frame_t[k + 1])
            out = K.preintegrate(seg, bg0, ba0, nz.sigma_w, nz.sigma_a, nz.sigma_wb,
                                 nz.sigma_ab, True)
            preints.append({"dR": out[0], "alpha": out[1], "beta": out[2], "dR_dbg": out[3],
                            "dB_bg": out[4], "dB_ba": out[5], "dA_bg": out[6],
                            "dA_ba": out[7], "cov": out[8],
                            "dT": float(frame_t[k + 1] - frame_t[k])})
        calib = None
        if opt.init_dyn_mle_opt_calib:
            w_I = np.array([K.interpolate_imu(imu, float(t))[1:4] - bg0 for t in frame_t])
            calib = MleCalibration(
                sigma_ext_ori=float(opt.prior_std_ext_ori), sigma_ext_pos=float(opt.prior_std_ext_pos),
                sigma_focal_center=float(opt.prior_std_focal_center),
                sigma_distortion=float(opt.prior_std_distortion),
                sigma_timeoffset=float(opt.prior_std_timeoffset), td_prior=float(time_offset),
                w_I=w_I)
        problem = MleProblem(g, preints, frame_t, m_frame, m_feat, m_cam, m_uvr, R_ItoC, p_IinC,
                             codes, calibs, opt.sigma_pix, R_lin[0], p_lin[0], bg0, ba0, bg0,
                             ba0, self.prior_sigma_gauge, self.prior_sigma_bg,
                             self.prior_sigma_ba, calib=calib)
        x0 = {"R": R_lin.copy(), "p": p_lin.copy(), "v": v_lin.copy(),
              "bg": np.tile(bg0, (P, 1)), "ba": np.tile(ba0, (P, 1)),
              "pf": pf_lin[keep_feat].copy()}
        if calib is not None:
            x0.update(problem.calibration_state())
        # deterministic by default: a wall-clock budget only when asked for (load-dependent)
        budget = float(opt.init_dyn_mle_max_time) if opt.init_dyn_mle_time_budget else float("inf")
        n_threads = mle_thread_count(opt.init_dyn_mle_max_threads, m_frame.size)
        with mle_threads(n_threads) as problem.n_threads:
            x, r, J, mle_info = levenberg_marquardt(problem, x0, int(opt.init_dyn_mle_max_iter),
                                                    budget)
        self.last_problem, self.last_solution = problem, x  # diagnostics and tests
        timing["mle"] = time.perf_counter() - t_mle
        if not np.all(np.isfinite(r)):
            return self._fail("MLE diverged (non-finite residuals)")
        dof = int(mle_info["n_residuals"]) - int(mle_info["n_states"])
        if dof > 0:
            mle_info["cost_bound"] = chi2_upper_bound(dof)
            if mle_info["cost"] > mle_info["cost_bound"]:
                return self._fail(f"MLE not consistent ({mle_info['status']} after "
                                  f"{mle_info['iterations']} iterations): cost "
                                  f"{mle_info['cost']:.1f} above the 99 % chi2 bound "
                                  f"{mle_info['cost_bound']:.1f} of {dof} dof")
        # covariance from the information (priors of Section 4.3 included)
        t_cov = time.perf_counter()
        cov, rcond = information_covariance(J)
        timing["covariance"] = time.perf_counter() - t_cov
        mle_info["rcond"] = rcond
        if cov is None or rcond < opt.init_dyn_min_rec_cond:
            return self._fail(f"bad condition: information reciprocal condition {rcond:.3e} "
                              f"< init_dyn_min_rec_cond {opt.init_dyn_min_rec_cond:.1e}")
        last = 15 * (P - 1)
        scale_std = relative_scale_std(x["p"][0], x["p"][-1], cov[0:15 * P, 0:15 * P], last)
        mle_info["scale_std"] = scale_std
        if 0.0 < opt.init_dyn_max_scale_std < scale_std:
            return self._fail(f"scale not determined: relative std {scale_std:.3f} > "
                              f"init_dyn_max_scale_std {opt.init_dyn_max_scale_std:.3f}")
        # the hand-over blocks: the newest clone as the IMU state, every clone's pose, and the
        # calibration (with init_dyn_mle_opt_calib)
        cols = list(range(last, last + 15))
        for k in range(P):
            cols += list(range(15 * k, 15 * k + 6))
        if calib is not None:
            cols += list(range(problem.calib_col0, problem.n_x))
        cols = np.array(cols)
        times = frame_t
        dtd = 0.0
        if calib is not None and problem.td_col >= 0:
            dtd = float(x["td"][0] - calib.td_prior)
            x, G = _shift_to_refined_offset(problem, x, cols, dtd, imu, frame_t, g)
            P_sel = G @ cov @ G.T
            P_sel = 0.5 * (P_sel + P_sel.T)
            times = frame_t + dtd
        else:
            P_sel = cov[np.ix_(cols, cols)]
        P_imu_raw = P_sel[0:15, 0:15].copy()
        infl = np.ones(15)
        infl[0:3] = opt.init_dyn_inflation_ori
        infl[6:9] = opt.init_dyn_inflation_vel
        infl[9:12] = opt.init_dyn_inflation_bg
        infl[12:15] = opt.init_dyn_inflation_ba
        P_imu = P_imu_raw.copy()
        for blk in range(0, 15, 3):
            P_imu[blk:blk + 3, blk:blk + 3] *= infl[blk]
        # The bias blocks are not inflated beyond the MLE's own bias priors: the data can only
        # have narrowed those, and OpenVINS's x100 on a weakly observed accel bias (raw std
        # 0.08 m/s^2 -> 0.84, 8x its prior 0.10) let a velocity uncertainty of 0.6 m/s build up
        # before the first MSCKF updates, which then diverged (unseen handheld_walk_s103).
        for blk, sigma in ((9, self.prior_sigma_bg), (12, self.prior_sigma_ba)):
            P_imu[blk:blk + 3, blk:blk + 3] = capped_inflation(
                P_imu_raw[blk:blk + 3, blk:blk + 3], infl[blk], sigma ** 2)
        # joint covariance [imu (15), clone poses (6 each), calibration blocks]
        P_joint = P_sel.copy()
        P_joint[0:15, 0:15] = P_imu
        order_list = [("imu", float(times[-1]))] + [("clone", float(t)) for t in times]
        calibration = None
        if calib is not None:
            order_list += [(kind, c) for _, _, kind, c in problem.calib_blocks]
            calibration = {"cameras": {}, "timeoffset": float(x["td"][0])}
            for c in range(R_ItoC.shape[0]):
                calibration["cameras"][c] = {
                    "q_ItoC": rot_2_quat(np.ascontiguousarray(x["R_ItoC"][c])),
                    "p_IinC": x["p_IinC"][c].copy(), "calib8": x["calibs"][c].copy()}
            mle_info["timeoffset_change"] = dtd
        clones = {}
        clone_states = {}
        for k in range(P):
            st = _state16(x["R"][k], x["p"][k], x["v"][k], x["bg"][k], x["ba"][k])
            clone_states[float(times[k])] = st
            clones[float(times[k])] = (st[0:4].copy(), st[4:7].copy())
        feats_out = {fid_list[order[keep_feat[j]]]: x["pf"][j].copy()
                     for j in range(keep_feat.size)}
        timing["total"] = time.perf_counter() - t_begin
        mle_info["num_behind"] = int(problem.n_behind)
        linear["mle"] = mle_info
        self.reason = ""
        return InitResult(timestamp=float(times[-1]), imu_state=clone_states[float(times[-1])],
                          covariance=P_imu, clones=clones, clone_covariance=P_joint,
                          clone_covariance_order=order_list, features=feats_out,
                          linear_result=linear, timing=timing, covariance_raw=P_imu_raw,
                          clone_states=clone_states, method="dynamic", calibration=calibration)
