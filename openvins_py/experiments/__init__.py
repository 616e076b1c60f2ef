"""Experiment sweeps: algorithms (config + overrides) x datasets x seeds, run in parallel
(local processes or Dask), evaluated with :mod:`openvins_py.eval`.

    from openvins_py.experiments import load_experiment, run_experiment
    summary = run_experiment(load_experiment("configs/experiments/example_sim.yaml"))
"""
from .spec import (AlgorithmSpec, DatasetSpec, EvaluationSpec, ExperimentError, ExperimentSpec,
                   ParallelSpec, load_experiment)
from .jobs import Job, execute_job, expand_jobs
from .runner import run_experiment

__all__ = ["AlgorithmSpec", "DatasetSpec", "EvaluationSpec", "ExperimentError",
           "ExperimentSpec", "ParallelSpec", "Job", "execute_job", "expand_jobs",
           "load_experiment", "run_experiment"]
