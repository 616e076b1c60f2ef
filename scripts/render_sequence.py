#!/usr/bin/env python
"""Render a EuRoC ASL image sequence of a trajectory; see ``openvins_py/cli/render_sequence.py``."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from openvins_py.cli.render_sequence import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
