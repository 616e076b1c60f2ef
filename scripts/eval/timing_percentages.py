#!/usr/bin/env python3
"""Wrapper for `openvins_py.eval.commands.timing_percentages` (see README, section Evaluation)."""
import sys

from openvins_py.eval.commands.timing_percentages import timing_percentages

if __name__ == "__main__":
    sys.exit(timing_percentages())
