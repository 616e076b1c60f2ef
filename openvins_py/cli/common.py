"""Shared command-line pieces: ``--set key=value`` overrides, logging, JSON output, and the exit
rules every run tool follows (:func:`run_cli`)."""
import json
import logging
import math
import os
import sys
from pathlib import Path

import yaml

from ..utils.cli_guard import DEBUG_FLAG, run_guarded


def add_common_args(ap):
    add_set_arg(ap)
    ap.add_argument("--json", metavar="FILE", help="also write the summary numbers as JSON")
    ap.add_argument("--verbose", "-v", action="store_true", help="log at DEBUG level")
    add_quiet_arg(ap)
    add_debug_arg(ap)


def add_set_arg(ap):
    ap.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                    help="override a config key (YAML value), e.g. --set use_fej=false; repeatable")


def add_quiet_arg(ap):
    ap.add_argument("--quiet", "-q", action="store_true",
                    help="no progress on stderr (frames, frames/s, ETA, initialization status)")


def add_debug_arg(ap):
    ap.add_argument(DEBUG_FLAG, action="store_true",
                    help="show the Python traceback of an error (default: one line and exit status "
                         "2 for bad input, 1 for an internal error)")


class OverrideError(ValueError):
    """A malformed ``--set`` argument."""


def parse_overrides(items):
    from ..core.config.yaml_io import load_yaml_value
    """``["max_slam=0", "use_fej=false"]`` -> ``{"max_slam": 0, "use_fej": False}``."""
    out = {}
    for item in items:
        if "=" not in item:
            raise OverrideError(f"--set expects KEY=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        try:
            out[key.strip()] = load_yaml_value(value) if value.strip() else ""
        except yaml.YAMLError as exc:
            raise OverrideError(f"--set {item!r}: the value is not valid YAML ({exc})") from None
    return out


def setup_logging(verbose=False):
    from ..utils.threads import limit_blas_threads
    limit_blas_threads()
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")


def write_json(path, data):
    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v
    with open(path, "w") as f:
        json.dump(clean(data), f, indent=2, sort_keys=True)


def input_error_types():
    """Exceptions that mean bad input (exit status 2): the loaders' errors name file/line/key."""
    from ..core.config import ConfigError
    from ..datasets.euroc import EurocError
    from ..datasets.recording import RecordingError
    from ..runs.dataset_run import EurocRunError
    from ..sim.simulator import SimulationError
    from ..sim.trajectory import TrajectoryError
    return (ConfigError, EurocError, RecordingError, EurocRunError, SimulationError, TrajectoryError,
            OverrideError, OSError)


SUMMARY_FILE = "summary.json"


class RunReport:
    """What a run tool writes on every exit path: ``<out>/summary.json`` and ``--json``.

    The body sets ``out`` (the run folder, once its files were cleared), ``json`` and
    ``summary`` (the run's numbers); :meth:`on_exit` adds ``status`` and ``error``.
    """

    def __init__(self, prog):
        self.prog = prog
        self.out = None
        self.json = None
        self.summary = {}

    def on_exit(self, status, error):
        data = dict(self.summary)
        data["status"] = int(status)
        data["error"] = error or data.get("error", "") or ""
        paths = [self.json] if self.json else []
        if self.out is not None:
            paths.append(os.path.join(self.out, SUMMARY_FILE))
        for path in paths:
            try:
                Path(path).parent.mkdir(parents=True, exist_ok=True)
                write_json(path, data)
            except OSError as exc:
                print(f"{self.prog}: cannot write {path}: {exc}", file=sys.stderr)


def run_cli(prog, body, argv=None):
    """``body(argv, report) -> status`` under the exit rules of :mod:`openvins_py.utils.cli_guard`
    (bad input 2, SIGINT 130, SIGTERM 143, ``--debug``), with ``report`` written on every exit."""
    report = RunReport(prog)
    return run_guarded(prog, lambda a: body(a, report), argv, input_error_types(), report.on_exit)


def start_run_folder(report, out, json_path=None):
    """Clear the files a run owns in ``out`` (see runs/writers.py) and register it for the report."""
    from ..runs.writers import clear_run_outputs
    clear_run_outputs(out)
    report.out = str(out)
    report.json = json_path


def summary_numbers(summary):
    """The JSON-able numbers of a :class:`~openvins_py.runs.run_loop.RunSummary`."""
    return {k: v for k, v in summary.as_dict().items() if k != "vio"}
