"""Figures of the evaluation scripts (matplotlib object API, headless: no pyplot state).

Every function returns a :class:`matplotlib.figure.Figure`; :func:`save_figure` writes it as
PNG or PDF with the Agg backend.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure


def new_figure(nrows=1, ncols=1, figsize=(8, 5), **kw):
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def save_figure(fig: Figure, plot_dir, name: str, fmt: str = "png") -> Path:
    """Save ``fig`` as ``<plot_dir>/<name>.<fmt>`` (fmt ``png`` or ``pdf``)."""
    if fmt not in ("png", "pdf"):
        raise ValueError(f"plot format must be png or pdf, not {fmt!r}")
    d = Path(plot_dir)
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"{name}.{fmt}"
    fig.savefig(path, dpi=120 if fmt == "png" else None)
    return path


def plot_trajectories(trajs, names=None) -> Figure:
    """Top view (x-y) and height over time, one line per trajectory in each axes."""
    names = names or [t.name for t in trajs]
    fig, ax = new_figure(1, 2, figsize=(12, 5))
    t0 = min(t.timestamps[0] for t in trajs)
    for tr, nm in zip(trajs, names):
        ax[0, 0].plot(tr.positions[:, 0], tr.positions[:, 1], label=nm)
        ax[0, 1].plot(tr.timestamps - t0, tr.positions[:, 2], label=nm)
    ax[0, 0].set_xlabel("x [m]"); ax[0, 0].set_ylabel("y [m]"); ax[0, 0].axis("equal")
    ax[0, 0].set_title("x-y position")
    ax[0, 1].set_xlabel("time [s]"); ax[0, 1].set_ylabel("z [m]")
    ax[0, 1].set_title("z position")
    for a in ax[0]:
        a.grid(True); a.legend(fontsize=8)
    return fig


def plot_error_bounds(timestamps, comp, title=None) -> Figure:
    """One axes per axis of a :class:`~openvins_py.eval.metrics.ComponentError`: the error
    and, when sigmas exist, the +-3 sigma bounds (3 lines per axes)."""
    k = comp.errors.shape[1]
    fig, ax = new_figure(k, 1, figsize=(8, 1.8 * k + 1), sharex=True)
    t = np.asarray(timestamps) - timestamps[0]
    for a in range(k):
        axa = ax[a, 0]
        axa.plot(t, comp.errors[:, a], color="tab:blue", label="error")
        if comp.sigmas is not None:
            axa.plot(t, 3 * comp.sigmas[:, a], "r--", label="3 sigma")
            axa.plot(t, -3 * comp.sigmas[:, a], "r--", label="_nolegend_")
        axa.set_ylabel(f"{comp.labels[a]} [{comp.unit}]")
        axa.grid(True)
    ax[0, 0].legend(fontsize=8)
    ax[-1, 0].set_xlabel("time [s]")
    fig.suptitle(title or f"{comp.name} error")
    return fig


def plot_errors_over_time(series, ylabel_ori="orientation error [deg]",
                          ylabel_pos="position error [m]", title="") -> Figure:
    """``series``: list of ``(label, timestamps, ori, pos)``; two stacked axes."""
    fig, ax = new_figure(2, 1, figsize=(8, 6), sharex=True)
    t0 = min(s[1][0] for s in series)
    for label, t, o, p in series:
        ax[0, 0].plot(np.asarray(t) - t0, o, label=label)
        ax[1, 0].plot(np.asarray(t) - t0, p, label=label)
    ax[0, 0].set_ylabel(ylabel_ori); ax[1, 0].set_ylabel(ylabel_pos)
    ax[1, 0].set_xlabel("time [s]")
    for a in ax[:, 0]:
        a.grid(True); a.legend(fontsize=8)
    fig.suptitle(title)
    return fig


def plot_rpe_boxplots(rpe_by_name) -> Figure:
    """``rpe_by_name``: ``{name: {segment: (ori_deg, pos_m)}}``; boxplots per segment."""
    fig, ax = new_figure(2, 1, figsize=(9, 7))
    names = list(rpe_by_name)
    segs = sorted({s for v in rpe_by_name.values() for s in v})
    width = 0.8 / max(1, len(names))
    for n_idx, name in enumerate(names):
        pos = [k + (n_idx - (len(names) - 1) / 2) * width for k in range(len(segs))]
        for row, which in ((0, 0), (1, 1)):
            data = [np.asarray(rpe_by_name[name].get(s, (np.zeros(0), np.zeros(0)))[which])
                    for s in segs]
            data = [d if d.size else np.array([np.nan]) for d in data]
            bp = ax[row, 0].boxplot(data, positions=pos, widths=width * 0.9,
                                    patch_artist=True, showfliers=False)
            color = f"C{n_idx}"
            for b in bp["boxes"]:
                b.set_facecolor(color)
            bp["boxes"][0].set_label(name)
    for row, lab in ((0, "orientation error [deg]"), (1, "position error [m]")):
        ax[row, 0].set_xticks(range(len(segs)))
        ax[row, 0].set_xticklabels([f"{s:g} m" for s in segs])
        ax[row, 0].set_ylabel(lab)
        ax[row, 0].grid(True)
        ax[row, 0].legend(fontsize=8)
    ax[1, 0].set_xlabel("segment length")
    fig.suptitle("Relative pose error")
    return fig


def plot_timing_flamegraph(data) -> Figure:
    """Stacked component times over time with the total on top (one stack per component)."""
    fig, ax = new_figure(1, 1, figsize=(10, 5))
    a = ax[0, 0]
    t = data.timestamps - data.timestamps[0]
    comps = data.names[:-1]
    if comps:
        a.stackplot(t, data.values[:, :-1].T, labels=comps, alpha=0.8)
    a.plot(t, data.values[:, -1], color="k", lw=0.8, label=data.names[-1])
    a.set_xlabel("time [s]"); a.set_ylabel("execution time [s]")
    a.set_title(f"component timing: {data.name}")
    a.legend(fontsize=8, loc="upper left"); a.grid(True)
    return fig


def plot_timing_comparison(datas) -> Figure:
    """Total time over time per file, and mean time per component per file."""
    fig, ax = new_figure(2, 1, figsize=(10, 8))
    for d in datas:
        ax[0, 0].plot(d.timestamps - d.timestamps[0], d.values[:, -1], label=d.name)
    ax[0, 0].set_xlabel("time [s]"); ax[0, 0].set_ylabel("total time [s]")
    ax[0, 0].legend(fontsize=8); ax[0, 0].grid(True)
    comps = []
    for d in datas:
        comps += [c for c in d.names if c not in comps]
    width = 0.8 / len(datas)
    for k, d in enumerate(datas):
        means = [float(np.mean(d.values[:, d.names.index(c)])) if c in d.names else 0.0
                 for c in comps]
        x = np.arange(len(comps)) + (k - (len(datas) - 1) / 2) * width
        ax[1, 0].bar(x, means, width=width, label=d.name)
    ax[1, 0].set_xticks(range(len(comps)))
    ax[1, 0].set_xticklabels(comps, rotation=20)
    ax[1, 0].set_ylabel("mean time [s]"); ax[1, 0].legend(fontsize=8); ax[1, 0].grid(True)
    return fig


def plot_timing_histogram(data, bins=50) -> Figure:
    """Histogram of each column's time."""
    n = len(data.names)
    cols = min(3, n)
    rows = int(np.ceil(n / cols))
    fig, ax = new_figure(rows, cols, figsize=(4 * cols, 3 * rows))
    for k, name in enumerate(data.names):
        a = ax[k // cols, k % cols]
        a.hist(data.values[:, k], bins=bins, color=f"C{k % 10}")
        a.set_title(name); a.set_xlabel("time [s]"); a.grid(True)
    for k in range(n, rows * cols):
        ax[k // cols, k % cols].set_visible(False)
    return fig


def plot_resources(logs_by_name) -> Figure:
    """CPU %, memory % and threads over time, one line per run (labelled ``name/run``)."""
    fig, ax = new_figure(3, 1, figsize=(9, 8), sharex=True)
    for name, logs in logs_by_name.items():
        for log in logs:
            t = log.timestamps - log.timestamps[0]
            lab = f"{name}/{Path(log.path).stem}"
            ax[0, 0].plot(t, log.cpu_percent, label=lab)
            ax[1, 0].plot(t, log.mem_percent, label=lab)
            ax[2, 0].plot(t, log.threads, label=lab)
    for a, lab in zip(ax[:, 0], ("CPU [%]", "memory [%]", "threads")):
        a.set_ylabel(lab); a.grid(True)
    ax[0, 0].legend(fontsize=8)
    ax[2, 0].set_xlabel("time [s]")
    return fig


def plot_nees(timestamps, nees_ori, nees_pos, title="NEES") -> Figure:
    """Orientation and position NEES over time with the expected value 3."""
    fig, ax = new_figure(2, 1, figsize=(8, 6), sharex=True)
    t = np.asarray(timestamps) - timestamps[0]
    for a, v, lab in ((ax[0, 0], nees_ori, "orientation NEES"),
                      (ax[1, 0], nees_pos, "position NEES")):
        a.plot(t, v, label=lab)
        a.axhline(3.0, color="r", ls="--", label="expected (3)")
        a.set_ylabel(lab); a.grid(True); a.legend(fontsize=8)
    ax[1, 0].set_xlabel("time [s]")
    fig.suptitle(title)
    return fig
