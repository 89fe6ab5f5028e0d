# @package _global_
# Pretraining objectives on RPS, the reduced protocol (preset rps_small): dqn, and DAQN on the `all` and `background`
# corpora under each objective (ae, denoising, vae, contrastive; photographs have no time order, so contrastive
# uses two shifted views of an image), 3 seeds. dqn runs once per seed whatever the objective.
# Run: python run.py sweeps=objectives_rps_small -m
defaults:
  - override /preset: rps_small

threads: 1

launch:
  parallel: 2

hydra:
  sweeper:
    params:
      arm: dqn,daqn_all,daqn_background
      objective: ae,denoising,vae,contrastive
      seed: range(3)
