"""The evaluation commands, one module per command as OpenVINS's ov_eval scripts.

Each module ``<name>.py`` defines ``<name>(argv=None)``, which parses ``argv`` (``sys.argv``
by default), prints its results, writes them with ``--json FILE`` and returns the exit status
(0, or 2 on bad input with a one-line message). The shared report, parsers and LaTeX
formatting are in :mod:`.common`.
"""
from .error_comparison import error_comparison
from .error_dataset import error_dataset
from .error_simulation import error_simulation
from .error_singlerun import error_singlerun
from .format_convert import format_convert
from .plot_trajectories import plot_trajectories
from .record_resources import record_resources
from .timing_comparison import timing_comparison
from .timing_flamegraph import timing_flamegraph
from .timing_histogram import timing_histogram
from .timing_percentages import timing_percentages

SCRIPTS = {f.__name__: f for f in (
    error_singlerun, error_dataset, error_comparison, error_simulation, plot_trajectories,
    timing_flamegraph, timing_comparison, timing_histogram, timing_percentages, format_convert,
    record_resources)}

__all__ = ["SCRIPTS"] + sorted(SCRIPTS)
