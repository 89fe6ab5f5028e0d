# @package _global_
# Atari Breakout, paper Sec. III-B: dqn, daqn-all, first-layer-all, 1.25M DQN steps, 20 test episodes.
# Run: python run.py sweeps=breakout_paper -m
# Until the Atari environment (env=atari) exists this stops at once, listing the envs there are.
defaults:
  - override /env: atari
  - override /hydra/launcher: joblib

hydra:
  launcher:
    n_jobs: 1
  sweeper:
    params:
      arm: dqn,daqn_all,first_layer_all
      seed: range(5)
