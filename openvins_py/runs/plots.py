"""Headless per-run plots and trajectory metrics from a run's output folder.

:func:`write_run_plots` reads ``estimate.txt``, ``groundtruth.txt``, ``state_std.txt`` and
``timing.csv`` of a run (as :func:`~openvins_py.runs.run_loop.run_stream` writes them) and writes
into ``OUT/plots/``:

- ``trajectory.png``: top view (x-y) and height over time of the estimate after the 4-DOF
  position-yaw alignment onto the ground truth (as ov_eval for VIO), with the ground truth;
- ``error_pos.png`` / ``error_ori.png``: position [m] and orientation [deg] error over time, per
  axis, with the filter's +-3 sigma bounds. The error is taken after the same alignment; the
  position sigmas of x and y are rotated by the alignment's yaw with their diagonal variances
  only (the files hold no cross-covariances); the orientation error is in the IMU frame, which a
  global yaw does not change;
- ``timing.png``: per-component time over the frames (stacked) with the total.

:func:`trajectory_metrics` gives the ATE with the ``posyaw`` and ``se3`` alignments and the RPE
at 8..48 m (as ov_eval). Matplotlib's Agg canvas only: no display is needed.
"""
from pathlib import Path

import numpy as np

from ..eval.alignment import align
from ..eval.loaders import associate, load_state_std, load_timing, load_trajectory
from ..eval.metrics import DEFAULT_SEGMENTS, ate, left_orientation_errors, rpe
from ..eval.plotting import new_figure, save_figure, plot_timing_flamegraph
from .run_loop import ate_alignment_mode

__all__ = ["write_run_plots", "trajectory_metrics", "plot_ate_bars"]


def _pair(out_dir):
    out = Path(out_dir)
    est, gt = out / "estimate.txt", out / "groundtruth.txt"
    if not est.is_file() or not gt.is_file():
        return None
    e, g = load_trajectory(est), load_trajectory(gt)
    if len(e) < 3 or len(g) < 3:
        return None
    return associate(e, g, max_diff=0.01)


def _mode(gt, mode):
    """``mode`` or its single-pose form when the truth cannot fix a trajectory-wide fit."""
    return mode if ate_alignment_mode(gt.positions) == "se3" else mode + "single"


def trajectory_metrics(out_dir, segments=DEFAULT_SEGMENTS):
    """``{"ate_posyaw": {"ori": deg, "pos": m}, "ate_se3": {...}, "rpe": {seg: {"ori", "pos",
    "n"}}, "length_m": ...}`` of a run folder, or None without an estimate and ground truth.
    RPE segments longer than the trajectory are left out."""
    pair = _pair(out_dir)
    if pair is None:
        return None
    est, gt = pair
    out = {"length_m": float(np.sum(np.linalg.norm(np.diff(gt.positions, axis=0), axis=1)))}
    for mode in ("posyaw", "se3"):
        m = _mode(gt, mode)
        a = align(est, gt, m)
        s = ate(a.apply(est), gt)
        out[f"ate_{mode}"] = {"ori": float(s["rmse_ori"]), "pos": float(s["rmse_pos"]), "align": m}
    a = align(est, gt, _mode(gt, "posyaw"))
    rp = {}
    for seg, r in rpe(a.apply(est), gt, [s for s in segments if s < out["length_m"]]).items():
        if len(r["pos"]):
            rp[float(seg)] = {"ori": float(np.median(r["ori"])), "pos": float(np.median(r["pos"])),
                              "n": int(len(r["pos"]))}
    out["rpe"] = rp
    return out


def write_run_plots(out_dir, fmt="png"):
    """Write the run's plots into ``out_dir/plots``; returns the written paths (only the
    timing plot without ground truth)."""
    out = Path(out_dir)
    plot_dir = out / "plots"
    written = []
    timing = out / "timing.csv"
    if timing.is_file():
        data = load_timing(timing)
        if len(data.timestamps):
            written.append(save_figure(plot_timing_flamegraph(data), plot_dir, "timing", fmt))
    pair = _pair(out)
    if pair is None:
        return written
    est, gt = pair
    a = align(est, gt, _mode(gt, "posyaw"))
    est_a = a.apply(est)
    t0 = gt.timestamps[0]

    fig, ax = new_figure(1, 2, figsize=(12, 5))
    for tr, name, color in ((gt, "ground truth", "k"), (est_a, "estimate (posyaw)", "tab:blue")):
        ax[0, 0].plot(tr.positions[:, 0], tr.positions[:, 1], "-", color=color, label=name)
        ax[0, 1].plot(tr.timestamps - t0, tr.positions[:, 2], "-", color=color, label=name)
    ax[0, 0].set_xlabel("x [m]"); ax[0, 0].set_ylabel("y [m]"); ax[0, 0].axis("equal")
    ax[0, 0].set_title("top view")
    ax[0, 1].set_xlabel("time [s]"); ax[0, 1].set_ylabel("z [m]"); ax[0, 1].set_title("height")
    for axx in ax[0]:
        axx.grid(True); axx.legend(fontsize=8)
    written.append(save_figure(fig, plot_dir, "trajectory", fmt))

    e_pos = gt.positions - est_a.positions
    e_ori = np.degrees(left_orientation_errors(gt.quats, est_a.quats))
    sig_pos = sig_ori = None
    std_path = out / "state_std.txt"
    if std_path.is_file():
        std = load_state_std(std_path)
        idx = np.searchsorted(std.timestamps, est.timestamps)
        idx = np.clip(idx, 0, len(std.timestamps) - 1)
        if np.all(np.abs(std.timestamps[idx] - est.timestamps) < 0.01):
            R2 = a.R ** 2                     # diagonal variances rotated by the alignment
            sig_pos = np.sqrt(std.p_IinG[idx] ** 2 @ R2.T)
            sig_ori = np.degrees(std.q_GtoI[idx])
    for name, err, sig, unit in (("pos", e_pos, sig_pos, "m"), ("ori", e_ori, sig_ori, "deg")):
        fig, ax = new_figure(3, 1, figsize=(8, 6.4), sharex=True)
        t = est.timestamps - t0
        for k, lab in enumerate("xyz"):
            axk = ax[k, 0]
            axk.plot(t, err[:, k], color="tab:blue", label="error")
            if sig is not None:
                axk.plot(t, 3 * sig[:, k], "r--", label="3 sigma")
                axk.plot(t, -3 * sig[:, k], "r--", label="_nolegend_")
            axk.set_ylabel(f"{lab} [{unit}]"); axk.grid(True)
        ax[0, 0].legend(fontsize=8)
        ax[-1, 0].set_xlabel("time [s]")
        fig.suptitle(f"{'position' if name == 'pos' else 'orientation'} error (posyaw-aligned)")
        written.append(save_figure(fig, plot_dir, f"error_{name}", fmt))
    return written


def plot_ate_bars(rows, plot_dir, fmt="png"):
    """Per-sequence ATE bar chart (``rows``: ``[(name, ori_deg, pos_m)]``, posyaw) into
    ``plot_dir/ate.png``; None without rows."""
    rows = [r for r in rows if r[1] is not None and r[2] is not None]
    if not rows:
        return None
    fig, ax = new_figure(1, 2, figsize=(max(8, 1.1 * len(rows) + 4), 4.5))
    x = np.arange(len(rows))
    names = [r[0] for r in rows]
    ax[0, 0].bar(x, [r[1] for r in rows], color="tab:orange")
    ax[0, 0].set_ylabel("ATE orientation [deg]")
    ax[0, 1].bar(x, [r[2] for r in rows], color="tab:blue")
    ax[0, 1].set_ylabel("ATE position [m]")
    for axx in ax[0]:
        axx.set_xticks(x, names, rotation=45, ha="right", fontsize=8); axx.grid(True, axis="y")
    fig.suptitle("ATE per sequence (posyaw alignment)")
    return save_figure(fig, plot_dir, "ate", fmt)
