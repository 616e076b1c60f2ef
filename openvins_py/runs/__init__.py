"""Run orchestration: measurement streams, the estimator loop over them, simulation /
recording / dataset runs and their output writers, the progress helper (``progress.Progress``,
reusable by any long loop) and the per-run plots (``plots``). Sits above ``core`` (the
estimator)."""
