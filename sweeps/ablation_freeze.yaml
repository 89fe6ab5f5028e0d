# @package _global_
# Ablation: keep the transferred encoder frozen, or fine-tune it with DQN (the paper fine-tunes).
# Run: python run.py sweeps=ablation_freeze -m

threads: 1

launch:
  parallel: 2

hydra:
  sweeper:
    params:
      transfer.freeze: false,true
      seed: range(10)
