# @package _global_
# Ablation: keep the transferred encoder frozen, or fine-tune it with DQN (the paper fine-tunes).
# Run: python run.py sweeps=ablation_freeze -m
defaults:
  - override /hydra/launcher: joblib

threads: 1

hydra:
  launcher:
    n_jobs: 2
  sweeper:
    params:
      transfer.freeze: false,true
      seed: range(10)
