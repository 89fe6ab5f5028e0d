# @package _global_
# MinAtar Asterix as a task of the cross-task study (sweeps=classic_control): preset minatar_small's settings,
# cut further to fit the study on a 2-core CPU (20,000 steps, 10 test episodes every 2,000).
defaults:
  - override /env: minatar

env:
  game: asterix
  corpus_samples: 10000

train:
  steps: 20000
  log_every: 1000
  checkpoint_every: 10000

eval:
  every: 2000
  episodes: 10

agent:
  warmup: 2000
  exploration:
    eps_steps: 10000

autoencoder:
  epochs: 5
