"""Evaluation toolkit: loaders, alignment, ATE / RPE / RMSE / NEES, timing, plots, scripts.

Depends only on ``openvins_py.utils`` (and numpy / scipy / matplotlib / psutil), so it can
judge any system's output. Scripts live one per module in
:mod:`openvins_py.eval.commands` (indexed by :mod:`openvins_py.eval.cli`).
"""
from .alignment import ALIGN_MODES, Alignment, align, align_trajectory, umeyama
from .loaders import (EvalInputError, FullState, ResourceLog, TimingData, Trajectory,
                      associate, associate_indices, format_convert, load_euroc_csv,
                      load_resources, load_state, load_state_std, load_timing, load_trajectory,
                      load_tum, write_timing, write_tum)
from .metrics import (DEFAULT_SEGMENTS, ate, ate_2d, error_stats, nees, nees_over_runs,
                      pose_errors, rmse_over_runs, rpe, rpe_errors, rpe_pairs, state_errors)
from .timing import timing_stats

__all__ = [
    "ALIGN_MODES", "Alignment", "align", "align_trajectory", "umeyama", "EvalInputError",
    "FullState", "ResourceLog", "TimingData", "Trajectory", "associate", "associate_indices",
    "format_convert", "load_euroc_csv", "load_resources", "load_state", "load_state_std",
    "load_timing", "load_trajectory", "load_tum", "write_timing", "write_tum",
    "DEFAULT_SEGMENTS", "ate", "ate_2d", "error_stats", "nees", "nees_over_runs",
    "pose_errors", "rmse_over_runs", "rpe", "rpe_errors", "rpe_pairs", "state_errors",
    "timing_stats",
]
