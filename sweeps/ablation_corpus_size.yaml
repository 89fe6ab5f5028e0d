# @package _global_
# Ablation: how many pretraining samples are enough (the paper uses 10k on CartPole).
# Run: python run.py sweeps=ablation_corpus_size -m

threads: 1

launch:
  parallel: 2

hydra:
  sweeper:
    params:
      pretrain.samples: 100,1000,10000,50000
      seed: range(10)
