# @package _global_
# The RPS comparison on the reduced protocol that fits a 2-core CPU (preset rps_small), 3 seeds.
# Run: python run.py sweeps=rps_small -m
defaults:
  - override /preset: rps_small

threads: 1

launch:
  parallel: 2

hydra:
  sweeper:
    params:
      arm: dqn,daqn_all,daqn_background,daqn_mnist,first_layer_background
      seed: range(3)
