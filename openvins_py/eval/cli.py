"""Index of the evaluation commands (kept so ``openvins_py.eval.cli.<name>`` still works).

The commands live one per module in :mod:`openvins_py.eval.commands` (as OpenVINS's ov_eval
scripts); every one prints its results, and with ``--json FILE`` writes every printed number
under the printed name. Plots (matplotlib, headless) go to ``--plot-dir`` as PNG or PDF.
Exit code 0 on success, 2 on bad input (the message names the file).
"""
from .commands import (SCRIPTS, error_comparison, error_dataset, error_simulation,
                       error_singlerun, format_convert, plot_trajectories, record_resources,
                       timing_comparison, timing_flamegraph, timing_histogram,
                       timing_percentages)
from .commands.common import latex_tables

__all__ = ["SCRIPTS", "latex_tables"] + sorted(SCRIPTS)
