#!/usr/bin/env python3
"""Wrapper for `openvins_py.eval.commands.format_convert` (see README, section Evaluation)."""
import sys

from openvins_py.eval.commands.format_convert import format_convert

if __name__ == "__main__":
    sys.exit(format_convert())
