#!/usr/bin/env python3
"""Wrapper for `openvins_py.eval.commands.record_resources` (see README, section Evaluation)."""
import sys

from openvins_py.eval.commands.record_resources import record_resources

if __name__ == "__main__":
    sys.exit(record_resources())
