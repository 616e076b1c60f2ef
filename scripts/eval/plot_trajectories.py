#!/usr/bin/env python3
"""Wrapper for `openvins_py.eval.commands.plot_trajectories` (see README, section Evaluation)."""
import sys

from openvins_py.eval.commands.plot_trajectories import plot_trajectories

if __name__ == "__main__":
    sys.exit(plot_trajectories())
