#!/usr/bin/env python3
"""Wrapper for `openvins_py.eval.commands.timing_histogram` (see README, section Evaluation)."""
import sys

from openvins_py.eval.commands.timing_histogram import timing_histogram

if __name__ == "__main__":
    sys.exit(timing_histogram())
