#!/usr/bin/env python
"""Simulate and run the estimator (or export a recording); see ``openvins_py/cli/run_simulation.py``."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from openvins_py.cli.run_simulation import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
