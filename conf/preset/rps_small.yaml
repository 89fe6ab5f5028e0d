# @package _global_
# The RPS protocol cut to fit a 2-core CPU: 64x64 images, a 10k-image set, 20k DQN steps,
# the same network iii as the full protocol (about 8 ms per DQN update on 2 cores).
# Use: python run.py +preset=rps_small pretrain=background -m seed=0,1,2
defaults:
  - override /env: rps

env:
  image_size: 64
  images:
    count: 10000
  corpus_samples: 10000

train:
  steps: 20000
  log_every: 250

eval:
  every: 500

agent:
  exploration:
    eps_steps: 2000            # 10% of the steps, as the full protocol

autoencoder:
  epochs: 10
