#!/usr/bin/env python3
"""Wrapper for `openvins_py.eval.commands.error_comparison` (see README, section Evaluation)."""
import sys

from openvins_py.eval.commands.error_comparison import error_comparison

if __name__ == "__main__":
    sys.exit(error_comparison())
