# @package _global_
# RPS exploration, issue "protocols second pass": keras-rl's defaults (epsilon 0.1 fixed, 1,000
# warm-up steps) beside our earlier schedule (1.0 -> 0.1 over 10%, 100 warm-up steps), for dqn and
# daqn-all on the reduced protocol, 3 seeds. Run: python run.py sweeps=ablation_rps_exploration -m
defaults:
  - override /preset: rps_small

threads: 1

launch:
  parallel: 2

hydra:
  sweeper:
    params:
      arm: dqn,daqn_all
      exploration: keras_rl,annealed
      seed: range(3)
