# @package _global_
# CartPole, paper Sec. III-A: dqn, daqn-all, first-layer-all x 10 seeds, 3k steps, 100 eval episodes.
# Run: python run.py sweeps=cartpole_paper -m
defaults:
  - override /env: cartpole

threads: 1                   # one core per job; the joblib launcher runs one job per core

launch:
  parallel: 2

hydra:
  sweeper:
    params:
      arm: dqn,daqn_all,first_layer_all
      seed: range(10)
