#!/usr/bin/env python
"""Run an experiment sweep and evaluate it; see ``openvins_py/experiments/cli.py``."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from openvins_py.experiments.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
