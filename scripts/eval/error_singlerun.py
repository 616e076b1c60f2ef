#!/usr/bin/env python3
"""Wrapper for `openvins_py.eval.commands.error_singlerun` (see README, section Evaluation)."""
import sys

from openvins_py.eval.commands.error_singlerun import error_singlerun

if __name__ == "__main__":
    sys.exit(error_singlerun())
