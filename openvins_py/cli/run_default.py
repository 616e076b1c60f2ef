"""`make run`: the default simulated job (configs/sim_default on data/trajectories/handheld_walk.txt).

First warms the Numba kernels up (an untimed run on the first 6 s of the same simulation:
compiled on a fresh clone, loaded from the disk cache afterwards) and prints how long that took,
so that compilation is never counted as estimator time; then prints the run's summary line
``ATE pos X m ori Y deg | NEES pos A ori B | Z ms/frame``; outputs go to ``output/default/``.
``--no-warmup`` skips the warm-up (the first frames then pay for the kernels).
"""
import sys
from pathlib import Path

from ..runs.warmup import warm_up
from .run_simulation import main as run_simulation_main

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "sim_default" / "estimator_config.yaml"


def main(argv=None):
    argv = list(argv or [])
    if "--no-warmup" in argv:
        argv.remove("--no-warmup")
    else:
        print(warm_up(CONFIG).line(), flush=True)
    # started from the true state (the default job measures the filter, not an initializer)
    args = [str(CONFIG), "--out", str(REPO / "output" / "default"), "--init", "groundtruth"]
    return run_simulation_main(args + argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
