#!/usr/bin/env python3
"""Wrapper for `openvins_py.eval.commands.timing_flamegraph` (see README, section Evaluation)."""
import sys

from openvins_py.eval.commands.timing_flamegraph import timing_flamegraph

if __name__ == "__main__":
    sys.exit(timing_flamegraph())
