#!/usr/bin/env python3
"""Wrapper for `openvins_py.eval.commands.error_simulation` (see README, section Evaluation)."""
import sys

from openvins_py.eval.commands.error_simulation import error_simulation

if __name__ == "__main__":
    sys.exit(error_simulation())
