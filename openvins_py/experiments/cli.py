"""Run an experiment sweep (algorithms x datasets x seeds) and evaluate it.

    python scripts/run_experiments.py EXPERIMENT.yaml [--force] [--workers N] [--only-eval]

Writes ``<output>/runs/<algorithm>/<dataset>/run<seed>/`` (the run outputs), the ov_eval layout
(``truth/``, ``algorithms/``, ``timing/``), ``eval/`` and ``summary.json``, and prints the ATE,
RPE and timing LaTeX tables. Jobs whose outputs exist with the same settings are reused unless
``--force``. Exit status 0 when every job succeeded, 1 when a job failed (the others still ran)
or the evaluation failed, 2 for a bad experiment file.
"""
import argparse
import sys

from ..core.config import ConfigError
from ..utils.cli_guard import DEBUG_FLAG, run_guarded
from .runner import run_experiment
from .spec import load_experiment


def _body(argv):
    ap = argparse.ArgumentParser(prog="run_experiments.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("experiment", help="experiment YAML (see README_experiments)")
    ap.add_argument("--force", action="store_true", help="rerun jobs whose outputs exist")
    ap.add_argument("--workers", type=int, help="parallel jobs (overrides parallel.workers)")
    ap.add_argument("--only-eval", action="store_true",
                    help="run nothing: evaluate the outputs that exist")
    ap.add_argument(DEBUG_FLAG, action="store_true", help="show the traceback of an error")
    args = ap.parse_args(argv)
    if args.workers is not None and args.workers < 1:
        ap.error("--workers must be >= 1")
    if args.force and args.only_eval:
        ap.error("--force and --only-eval exclude each other")
    spec = load_experiment(args.experiment)
    summary = run_experiment(spec, force=args.force, workers=args.workers, only_eval=args.only_eval)
    return 0 if not summary["failed"] and not summary["evaluation_error"] else 1


def main(argv=None):
    """Exit status: 0 every job ok, 1 a job or the evaluation failed, 2 a bad experiment file
    (ExperimentError, a ConfigError) or unreadable input, 130 / 143 on SIGINT / SIGTERM."""
    return run_guarded("run_experiments", _body, argv, (ConfigError, OSError))


if __name__ == "__main__":
    sys.exit(main())
