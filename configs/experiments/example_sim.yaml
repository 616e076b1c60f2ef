# Example experiment: first-estimate Jacobians on vs off, monocular MSCKF simulation.
#   python scripts/run_experiments.py configs/experiments/example_sim.yaml
# 2 algorithms x 2 trajectories x 3 seeds = 12 runs of 30 s (a few minutes on 2 cores).
# Relative paths are relative to this file. See README_experiments for every key.
name: example_sim
output: ../../output/experiments/example_sim

algorithms:
  fej_on:
    config: ../sim_default/estimator_config.yaml
    set: {use_fej: true}
  fej_off:
    config: ../sim_default/estimator_config.yaml
    set: {use_fej: false}

datasets:
  handheld_walk:
    type: simulation
    traj: ../../data/trajectories/handheld_walk.txt
    duration: 30
  drone_figure8:
    type: simulation
    traj: ../../data/trajectories/drone_figure8.txt
    duration: 30

seeds: [1, 2, 3]           # simulation measurement seeds (IMU and pixel noise)

parallel:
  backend: local           # or dask (optional package), with scheduler: tcp://host:8786
  workers: 2

evaluation:
  align: se3
  segments: [2, 4, 8, 16]  # RPE segment lengths [m]; the 30 s trajectories are 26-30 m long
