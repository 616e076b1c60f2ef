#!/usr/bin/env python3
"""Wrapper for `openvins_py.eval.commands.error_dataset` (see README, section Evaluation)."""
import sys

from openvins_py.eval.commands.error_dataset import error_dataset

if __name__ == "__main__":
    sys.exit(error_dataset())
