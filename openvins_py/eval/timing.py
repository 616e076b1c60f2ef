"""Timing statistics of estimator components and resource-usage summaries."""
from __future__ import annotations

import numpy as np

from .loaders import ResourceLog, TimingData


def component_stats(values) -> dict:
    """``mean, std (population), p99, max`` of a (N,) array of seconds."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return {"mean": float("nan"), "std": float("nan"), "p99": float("nan"),
                "max": float("nan")}
    return {"mean": float(np.mean(v)), "std": float(np.std(v)),
            "p99": float(np.percentile(v, 99.0)), "max": float(np.max(v))}


def timing_stats(data: TimingData) -> dict:
    """``{component: stats}`` for every column (the total included), in file order."""
    return {name: component_stats(data.values[:, k]) for k, name in enumerate(data.names)}


def format_timing_lines(data: TimingData, stats=None) -> list[str]:
    """Console lines as in ov_eval's timing scripts."""
    stats = stats if stats is not None else timing_stats(data)
    lines = [f"[TIME]: loaded {len(data.timestamps)} timestamps from file "
             f"({len(data.names)} categories)!!"]
    for name, s in stats.items():
        lines.append(f"mean_time = {s['mean']:.4f} | std = {s['std']:.4f} | "
                     f"99th = {s['p99']:.4f} | max = {s['max']:.4f} ({name})")
    return lines


def resource_stats(logs: list[ResourceLog]) -> dict:
    """Mean and std of summed CPU %, memory % and threads over all samples of the logs."""
    cpu = np.concatenate([l.cpu_percent for l in logs])
    mem = np.concatenate([l.mem_percent for l in logs])
    thr = np.concatenate([l.threads for l in logs])
    return {"samples": int(cpu.size),
            "mean_cpu": float(np.mean(cpu)), "std_cpu": float(np.std(cpu)),
            "mean_mem": float(np.mean(mem)), "std_mem": float(np.std(mem)),
            "mean_threads": float(np.mean(thr)), "std_threads": float(np.std(thr))}
