# @package _global_
# Ablation: auto-encoder training length (the paper uses 25 epochs on CartPole).
# Run: python run.py sweeps=ablation_ae_epochs -m

threads: 1

launch:
  parallel: 2

hydra:
  sweeper:
    params:
      autoencoder.epochs: 1,5,25,100
      seed: range(10)
