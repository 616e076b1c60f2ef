#!/usr/bin/env python3
"""Wrapper for `openvins_py.eval.cli.format_convert` (see README, section Evaluation)."""
import sys

from openvins_py.eval.cli import format_convert

if __name__ == "__main__":
    sys.exit(format_convert())
