# @package _global_
# The RPS protocol cut to fit a 2-core CPU: 64x64 images, a 10k-image set, 12k DQN steps,
# the same network iii as the full protocol (about 8 ms per DQN update on 2 cores).
# To see learning within 12k steps the SGD learning rate is 0.01, ten times the paper's 0.001
# (at 0.001 every method stays at chance, ~33% wins, for the first 10k steps).
# Use: python run.py preset=rps_small pretrain=background -m seed=0,1,2
defaults:
  - override /env: rps

env:
  image_size: 64
  images:
    count: 10000
  corpus_samples: 10000

train:
  steps: 12000
  log_every: 250

eval:
  every: 250                   # 48 points: steps to a threshold, read between them, resolve a 1.25x speed-up (at 500 it was one
                               # grid step)

agent:
  lr: 0.01                     # ours, see above; the full protocol keeps the paper's 0.001
  # Exploration and warm-up follow the full protocol (keras-rl's defaults: epsilon 0.1 from step 0,
  # 1,000 warm-up steps, all the 1,000-slot replay allows: training starts when it is full);
  # exploration=annealed is the schedule the earlier reduced runs used.

autoencoder:
  epochs: 10
