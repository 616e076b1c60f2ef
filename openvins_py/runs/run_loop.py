"""Drive a VioManager over a measurement stream and write the run outputs.

Used by ``run_simulation.py`` (simulator in memory) and ``run_recording.py`` (a recording on
disk): both produce the same stream, so both give the same estimate.
"""
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from ..eval.alignment import align
from ..eval.loaders import Trajectory
from ..eval.metrics import ate, left_orientation_errors
from ..utils.quat_ops import quat_2_rot, rot_2_quat
from ..utils.cli_guard import raise_if_signalled
from ..utils.sensor_calib import ImuIntrinsics
from ..core.config.options import VERBOSITY_LOG_LEVELS
from ..core.vio_manager import TIMING_COMPONENTS, VioManager
from .streams import frames_after_imu
from .writers import RunWriter, config_output_paths

log = logging.getLogger("openvins_py")

# Below this RMS spread [m] of the true positions along their second principal axis the
# rotation of an SE(3) fit is undetermined (a platform at rest, a straight line): the ATE is then
# aligned on the first pose (``se3single``) instead.
ATE_MIN_SPREAD_M = 0.1
# A frame is estimated only when an IMU reading at or past its IMU time has been fed (no
# extrapolation); this tolerance [s] absorbs the ns rounding of recorded stamps.
IMU_COVER_TOL_S = 1e-9


def ate_alignment_mode(gt_positions):
    """``"se3"``, or ``"se3single"`` when the positions cannot fix an SE(3) rotation."""
    P = np.asarray(gt_positions, dtype=np.float64)
    if P.shape[0] < 3:
        return "se3single"
    sv = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    return "se3" if sv[1] / np.sqrt(P.shape[0]) >= ATE_MIN_SPREAD_M else "se3single"


@dataclass
class RunSummary:
    frames: int = 0
    ate_pos: float = float("nan")
    ate_ori: float = float("nan")
    nees_pos: float = float("nan")
    nees_ori: float = float("nan")
    ms_per_frame: float = float("nan")
    wall_s: float = 0.0
    error: str = ""
    extra: dict = field(default_factory=dict)

    def line(self):
        return (f"ATE pos {self.ate_pos:.3f} m ori {self.ate_ori:.3f} deg | "
                f"NEES pos {self.nees_pos:.2f} ori {self.nees_ori:.2f} | "
                f"{self.ms_per_frame:.1f} ms/frame")

    def as_dict(self):
        d = {k: getattr(self, k) for k in ("frames", "ate_pos", "ate_ori", "nees_pos", "nees_ori",
                                             "ms_per_frame", "wall_s", "error")}
        d.update(self.extra)
        return d


def interpolated_truth(states):
    """``gt_fn(t)`` from ``(G,17)`` true states: linear interpolation, slerp-free (rates are
    high, quaternions renormalized)."""
    states = np.asarray(states, dtype=np.float64)
    t = states[:, 0]

    def gt_fn(tq):
        k = int(np.clip(np.searchsorted(t, tq), 1, len(t) - 1))
        a = (tq - t[k - 1]) / (t[k] - t[k - 1])
        q0, q1 = states[k - 1, 1:5], states[k, 1:5]
        if np.dot(q0, q1) < 0:
            q1 = -q1
        out = (1 - a) * states[k - 1] + a * np.concatenate([states[k, :1], q1, states[k, 5:]])
        out[0] = tq
        out[1:5] /= np.linalg.norm(out[1:5])
        return out
    return gt_fn


def true_state_row(gt17, calib_dt, cameras, imu_intrinsics=None):
    """A ``state_groundtruth.txt`` row (after the timestamp) from a true IMU state and calibration
    (``imu_intrinsics``: the true :class:`ImuIntrinsics`, default the ideal IMU)."""
    intr = imu_intrinsics if imu_intrinsics is not None else ImuIntrinsics.identity()
    vals = [gt17[1:17], [calib_dt, len(cameras)]]
    for c in cameras:
        vals += [c.calib8, c.q_ItoC, c.p_IinC]
    vals += [[intr.model_code], intr.packed()]
    return np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in vals])


def gauge_transform(anchor_est, anchor_true):
    """``(Rz, t)`` with ``p_true = Rz p_est + t``: the yaw rotation and translation that move
    the estimator's global frame onto the true one so that the anchor pose (``(q_GtoI, p)`` of
    the estimate and of the truth at the same time) gets the true yaw and position."""
    R_e = quat_2_rot(np.asarray(anchor_est[0], dtype=np.float64))
    R_t = quat_2_rot(np.asarray(anchor_true[0], dtype=np.float64))
    # yaw psi maximizing tr(Rz(psi)^T M), M = R_ItoG_true R_ItoG_est^T: well defined for any
    # attitude (the yaw of one IMU axis is not when that axis points up)
    M = R_t.T @ R_e
    psi = np.arctan2(M[1, 0] - M[0, 1], M[0, 0] + M[1, 1])
    c, s_ = np.cos(psi), np.sin(psi)
    Rz = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.asarray(anchor_true[1], dtype=np.float64) - Rz @ np.asarray(anchor_est[1], dtype=np.float64)
    return Rz, t


def apply_verbosity(verbosity):
    """Set the ``openvins_py`` logger to the config's ``verbosity`` (the command line's
    ``--verbose``, a DEBUG root logger, wins: it shows everything)."""
    level = VERBOSITY_LOG_LEVELS[verbosity]
    if logging.getLogger().getEffectiveLevel() <= logging.DEBUG:
        level = min(level, logging.DEBUG)
    log.setLevel(level)


def init_status(vio):
    """``running`` or ``waiting: <the initializer's reason>`` (progress status)."""
    if vio.is_initialized:
        return "running"
    return f"waiting: {vio.initializer.reason or 'first images'}"


def run_stream(options, stream, gt_fn, true_calib, out_dir, init_state=None, skip_nees_s=5.0,
               vio=None, progress=None):
    """Run the estimator over ``stream`` and write every output file into ``out_dir``.

    ``stream`` yields ``('imu', t, w, a)`` and ``('cam', t_cam, cam_ids, feats[, extra])``
    (tracks) or ``('image', t_cam, cam_ids, {cam_id: image}[, extra])`` in time order; ``extra`` ({component: seconds}, e.g. the front-end's ``tracking``) is added to
    the frame's timing. ``gt_fn(t_imu) -> 17-vector`` gives the true state (``gt_fn=None``: no
    ground truth, no ground-truth files; ``gt_fn`` returning None: none at that time);
    ``true_calib = (calib_dt, cameras[, imu_intrinsics])`` (without the true IMU intrinsics, the
    options' ones are written as the truth). ``init_state`` (17-vector) starts the filter from that
    state before the first IMU reading; without it the filter's initializers start it
    (``init_dyn_use``: dynamic, else static) and the outputs begin at the first initialized
    image; the NEES is then taken with the truth moved into the estimator's frame (yaw and
    position of the initializer's anchor pose, the 4 dofs it fixed: :func:`gauge_transform`).
    ``vio``: an existing VioManager to drive (default: a new
    one from ``options``). ``progress``: a :class:`~openvins_py.runs.progress.Progress`
    advanced once per camera frame with the initialization status (closed here). The files are flushed row by row: if the run fails, what was
    estimated so far stays valid and the error is reported in the summary (and re-raised by the
    caller if wanted).
    """
    apply_verbosity(options.verbosity)
    vio = VioManager(options) if vio is None else vio
    true_dt, true_cams = true_calib[0], true_calib[1]
    true_imu = true_calib[2] if len(true_calib) > 2 else options.imu_intrinsics
    if init_state is not None:
        vio.initialize_with_gt(init_state)
    summary = RunSummary()
    est_rows, gt_rows, nees_pos, nees_ori, frame_times = [], [], [], [], []
    component_sums = {}
    t_start = None
    gauge = None  # (Rz, t): true frame = Rz * estimator frame + t
    wall0 = time.perf_counter()
    with RunWriter(out_dir, len(options.cameras), TIMING_COMPONENTS,
                   with_groundtruth=gt_fn is not None, extra_paths=config_output_paths(options),
                   with_slam=options.state.max_slam_features > 0) as writer:
        imu_pending = []  # IMU readings since the last frame, fed in one batch before it

        def feed_pending_imu():
            if imu_pending:
                vio.feed_measurement_imu_batch([m[1] for m in imu_pending],
                                               [m[2] for m in imu_pending],
                                               [m[3] for m in imu_pending])
                imu_pending.clear()
        last_imu_t = -np.inf
        uncovered = []  # frames past the last IMU reading: not estimated, not written
        try:
            for msg in frames_after_imu(stream, lambda: float(vio.state.calib_dt_CAMtoIMU.value[0])):
                if msg[0] == "imu":
                    imu_pending.append(msg)
                    last_imu_t = msg[1]
                    continue
                raise_if_signalled()  # a Ctrl-C that a finalizer swallowed stops here
                feed_pending_imu()
                t_cam, cam_ids, feats = msg[1:4]
                extra = msg[4] if len(msg) > 4 else {}
                if t_cam + float(vio.state.calib_dt_CAMtoIMU.value[0]) > last_imu_t + IMU_COVER_TOL_S:
                    uncovered.append(t_cam)
                    continue
                tf0 = time.perf_counter()
                if msg[0] == "image":   # {cam_id: image}: the manager's own tracker
                    updated = vio.feed_measurement_camera(t_cam, feats)
                else:
                    updated = vio.feed_measurement_simulation(t_cam, cam_ids, feats)
                dt_frame = time.perf_counter() - tf0
                if progress is not None:
                    progress.update(1, init_status(vio))
                if not updated:  # not initialized yet, or skipped (not newer than the state)
                    continue
                timing = dict(vio.last_timing)
                for key, sec in extra.items():
                    timing[key] = timing.get(key, 0.0) + sec
                    dt_frame += sec
                for key, sec in timing.items():
                    component_sums[key] = component_sums.get(key, 0.0) + sec
                frame_times.append(dt_frame)
                st = vio.state
                t_true = t_cam + true_dt
                gt = gt_fn(t_true) if gt_fn is not None else None
                if t_start is None:
                    t_start = t_true
                    anchor = vio.init_anchor()
                    if anchor is not None:
                        summary.extra["init_time"] = t_true
                        summary.extra["init_method"] = vio.init_result.method
                        t_a, q_a, p_a = anchor
                        g_a = (gt_fn(t_a - float(vio.state.calib_dt_CAMtoIMU.value[0]) + true_dt)
                               if gt_fn is not None else None)
                        if g_a is not None:
                            gauge = gauge_transform((q_a, p_a), (g_a[1:5], g_a[5:8]))
                q_est, p_est = st.imu.value[0:4], st.imu.value[4:7]
                writer.write_pose("estimate", t_true, q_est, p_est)
                writer.write_full_state("state_estimate", t_true, vio.full_state_row())
                std = vio.full_std_row()
                writer.write_full_state("state_std", t_true, std)
                writer.write_timing(t_true, timing)
                if gt is None:
                    continue
                writer.write_pose("groundtruth", t_true, gt[1:5], gt[5:8])
                writer.write_full_state("state_groundtruth", t_true, true_state_row(gt, true_dt, true_cams, true_imu))
                est_rows.append(np.concatenate([[t_true], p_est, q_est]))
                gt_rows.append(np.concatenate([[t_true], gt[5:8], gt[1:5]]))
                if t_true - t_start >= skip_nees_s:
                    q_gt, p_gt = gt[1:5], gt[5:8]
                    if gauge is not None:  # the truth in the estimator's frame
                        Rz, tg = gauge
                        q_gt = rot_2_quat(np.ascontiguousarray(quat_2_rot(q_gt) @ Rz))
                        p_gt = Rz.T @ (p_gt - tg)
                    e_th = left_orientation_errors(q_gt[None], q_est[None])[0]
                    e_p = p_gt - p_est
                    nees_ori.append(float(np.sum((e_th / std[0:3]) ** 2)))
                    nees_pos.append(float(np.sum((e_p / std[3:6]) ** 2)))
            feed_pending_imu()  # readings after the last frame
            if uncovered:
                log.warning("%d frame(s) (%.3f .. %.3f s, camera clock) after the last IMU reading at "
                            "%.3f s: not estimated, not written", len(uncovered), uncovered[0],
                            uncovered[-1], last_imu_t)
                summary.extra["frames_without_imu"] = len(uncovered)
        except Exception as exc:  # keep what was estimated; report and let the caller decide
            # A signal inside a compiled kernel comes out as a SystemError: still an interrupt
            # (SIGINT 130 or SIGTERM 143), whether the guard saw it or only the context has it.
            raise_if_signalled()
            if isinstance(exc.__context__, BaseException) and not isinstance(exc.__context__, Exception):
                raise exc.__context__ from None
            summary.error = f"{type(exc).__name__}: {exc}"
            log.error("run stopped at an error: %s", summary.error)
        finally:
            if progress is not None:
                progress.close()
    summary.wall_s = time.perf_counter() - wall0
    summary.frames = len(frame_times)
    if frame_times:
        summary.ms_per_frame = 1e3 * float(np.mean(frame_times))
        summary.extra["ms_components"] = {k: 1e3 * v / len(frame_times)
                                          for k, v in component_sums.items()}
    if len(est_rows) >= 3:
        E, G = np.array(est_rows), np.array(gt_rows)
        est = Trajectory(E[:, 0], E[:, 1:4], E[:, 4:8])
        gtt = Trajectory(G[:, 0], G[:, 1:4], G[:, 4:8])
        mode = ate_alignment_mode(G[:, 1:4])
        if mode != "se3":
            log.info("ATE: the true positions barely spread (platform at rest or a line): "
                     "aligned on the first pose (%s)", mode)
        summary.extra["ate_align"] = mode
        a = align(est, gtt, mode)
        stats = ate(a.apply(est), gtt)
        summary.ate_pos = float(stats["rmse_pos"])
        summary.ate_ori = float(stats["rmse_ori"])
    if nees_pos:
        summary.nees_pos = float(np.mean(nees_pos))
        summary.nees_ori = float(np.mean(nees_ori))
    summary.extra["monitor"] = mon = vio.fault_summary()
    if mon["alarms"] or mon["imu_gaps"]:
        log.warning("faults during the run: %d innovation-monitor alarm(s) %s, %d IMU gap(s) "
                    "propagated through (longest %.3f s)", mon["alarms"], mon["causes"] or "",
                    mon["imu_gaps"], mon["imu_gap_max_s"])
    summary.extra["vio"] = vio
    return summary
