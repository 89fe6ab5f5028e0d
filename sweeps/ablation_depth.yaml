# @package _global_
# Ablation the paper raises but does not run: how many encoder layers to transfer
# (0 = a pretrained run that copies nothing, 1 = Sandven, 3 = DAQN on CartPole).
# Run: python run.py -m +sweeps=ablation_depth      (another env: add env=...)
defaults:
  - override /hydra/launcher: joblib

threads: 1

hydra:
  launcher:
    n_jobs: 2
  sweeper:
    params:
      transfer.depth: 0,1,2,all
      seed: range(10)
