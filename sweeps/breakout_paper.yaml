# @package _global_
# Atari Breakout, paper Sec. III-B: dqn, daqn-all, first-layer-all, 1.25M DQN steps, 20 test episodes.
# Run: python run.py sweeps=breakout_paper -m        (on a GPU: add device=cuda; hours per job on a CPU)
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
