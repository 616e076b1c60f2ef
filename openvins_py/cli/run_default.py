"""`make run`: the default simulated job (configs/sim_default on data/trajectories/handheld_walk.txt).

Prints the run's summary line ``ATE pos X m ori Y deg | NEES pos A ori B | Z ms/frame``;
outputs go to ``output/default/``.
"""
import sys
from pathlib import Path

from .run_simulation import main as run_simulation_main

REPO = Path(__file__).resolve().parents[2]


def main(argv=None):
    config = REPO / "configs" / "sim_default" / "estimator_config.yaml"
    # started from the true state (the default job measures the filter, not an initializer)
    args = [str(config), "--out", str(REPO / "output" / "default"), "--init", "groundtruth"]
    return run_simulation_main(args + list(argv or []))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
