#!/usr/bin/env python
"""Make a semi-real recording (real IMU, simulated tracks); see ``openvins_py/cli/make_semireal.py``."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from openvins_py.cli.make_semireal import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
