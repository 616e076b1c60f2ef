#!/usr/bin/env python
"""Run the estimator on a EuRoC ASL sequence; see ``openvins_py/cli/run_euroc.py``."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from openvins_py.cli.run_euroc import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
