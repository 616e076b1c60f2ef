# Published EuRoC figures of OpenVINS, shown beside ours by `make euroc-table`.
#
# Source: the OpenVINS documentation, page "System Evaluation » Filter Error Evaluation
# Methods", the example output of `ov_eval error_comparison posyaw` ("ATE LATEX TABLE"):
# ATE orientation [deg] / position [m] with the position-yaw alignment, the row
# `mono_ov_slam` (monocular OpenVINS with SLAM landmarks, as the euroc_mav config runs it).
# The page is in the workspace seeds (../shared/seeds/002_*.txt). It publishes mono figures
# for five sequences only; the ICRA 2020 paper's own table (Geneva et al.) is not in the
# workspace, and no figure here was written from memory.
#
# Layout per sequence and mode: V1_01_easy: {mono: {ate_ori_deg: ..., ate_pos_m: ...}}
source: "OpenVINS documentation, Filter Error Evaluation Methods, ov_eval error_comparison posyaw example (mono_ov_slam)"
figures:
  V1_01_easy: {mono: {ate_ori_deg: 0.699, ate_pos_m: 0.058}}
  V1_02_medium: {mono: {ate_ori_deg: 1.675, ate_pos_m: 0.076}}
  V1_03_difficult: {mono: {ate_ori_deg: 2.542, ate_pos_m: 0.063}}
  V2_01_easy: {mono: {ate_ori_deg: 0.773, ate_pos_m: 0.124}}
  V2_02_medium: {mono: {ate_ori_deg: 1.538, ate_pos_m: 0.074}}
