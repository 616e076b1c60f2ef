#!/usr/bin/env python3
"""Wrapper for `openvins_py.eval.commands.timing_comparison` (see README, section Evaluation)."""
import sys

from openvins_py.eval.commands.timing_comparison import timing_comparison

if __name__ == "__main__":
    sys.exit(timing_comparison())
