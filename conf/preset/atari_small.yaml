# @package _global_
# Breakout cut to fit a 2-core CPU: the same 88x88x4 input and Nature network as the full protocol,
# with fewer pretraining frames, steps and test games. One job: about 15-20 minutes on one core.
# To learn in 50k steps (the full protocol has 1.25M): a lost life ends a training episode (the game
# goes on), exploration anneals over the first 15k steps, and the target net syncs every 250 steps,
# enough Bellman backups to carry a brick's reward back to the paddle's move.
# Use: python run.py preset=atari_small pretrain=all      (a study: python run.py sweeps=breakout_small -m)
defaults:
  - override /env: atari

env:
  corpus_samples: 20000        # ours (paper 100k)
  terminal_on_life_loss: true  # Mnih 2015's (keras-rl's example has none): more terminal signal; test games stay whole
  max_episode_steps: 4500      # ours: caps a test game at 18k emulator frames (5 minutes)

train:
  steps: 50000
  log_every: 500
  checkpoint_every: 10000

eval:
  every: 5000
  episodes: 10
  epsilon: 0.05                # as keras-rl v0.2.x tested (and as this preset's table in docs/results/breakout.md was measured): a greedy
                               # agent that never serves plays each test game to its time limit; the full protocol is greedy

agent:
  memory: 50000
  warmup: 2000
  target_update: 250
  exploration:
    eps_steps: 15000

autoencoder:
  epochs: 5
  optimizer: adam              # ours: SGD lr 0.01 barely starts in 5 epochs of 20k frames (MSE 0.13, near a constant
  lr: 0.001                    # grey picture); Adam (Keras' default lr) reconstructs the screen in that budget
