# @package _global_
# Breakout cut to fit a 2-core CPU: the same 88x88x4 input and Nature network as the full protocol,
# with fewer pretraining frames, steps and test games. One job: about 20 minutes on one core.
# To see steady learning in 40k steps (the full protocol has 1.25M), a lost life ends a training
# episode, every episode starts with the ball served, exploration anneals over the first 20k steps,
# the target net syncs every 2k steps and Adam's step is smaller (SB3 zoo's Breakout value).
# Use: python run.py preset=atari_small pretrain=all      (a study: python run.py sweeps=breakout_small -m)
defaults:
  - override /env: atari

env:
  corpus_samples: 20000        # ours (paper 100k)
  terminal_on_life_loss: true  # ours: more terminal signal per frame; evaluation still plays whole games
  fire_on_reset: true          # ours (Baselines' FireResetEnv): no steps spent learning to serve; tests serve too
  max_episode_steps: 4500      # ours: caps a test game at 18k emulator frames (5 minutes)

train:
  steps: 40000
  log_every: 500
  checkpoint_every: 10000

eval:
  every: 5000
  episodes: 10

agent:
  memory: 40000
  warmup: 2000
  target_update: 2000
  lr: 0.0001                   # ours (rl-zoo's Breakout DQN): at keras-rl's 2.5e-4 one seed in three collapsed by 30k steps
  exploration:
    eps_steps: 20000

autoencoder:
  epochs: 5
  optimizer: adam              # ours: SGD lr 0.01 barely starts in 5 epochs of 20k frames (MSE 0.13, near a constant
  lr: 0.001                    # grey picture); Adam (Keras' default lr) reconstructs the screen in that budget
