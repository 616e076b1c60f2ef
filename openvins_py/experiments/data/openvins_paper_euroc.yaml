# Published EuRoC figures of the OpenVINS paper, shown beside ours by `make euroc-table`.
#
# Source: P. Geneva, K. Eckenhoff, W. Lee, Y. Yang, G. Huang, "OpenVINS: A Research Platform
# for Visual-Inertial Estimation", IEEE ICRA 2020 (its EuRoC MAV ATE table).
#
# Only figures copied from the publication may go here, per sequence and mode:
#   V1_01_easy: {mono: {ate_ori_deg: ..., ate_pos_m: ...}, stereo: {...}}
# The entries are EMPTY on purpose: the engineer who wrote this file had no copy of the paper
# at hand and would not write figures from memory. A table cell without an entry shows "n/a".
# Fill them from the paper (and keep this source line) to get the comparison column.
source: "Geneva et al., OpenVINS: A Research Platform for Visual-Inertial Estimation, ICRA 2020"
figures: {}
