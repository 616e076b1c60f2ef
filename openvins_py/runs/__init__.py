"""Run orchestration: measurement streams, the estimator loop over them, simulation /
recording / dataset runs and their output writers. Sits above ``core`` (the estimator)."""
