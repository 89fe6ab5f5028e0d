# @package _global_
# The Breakout comparison on the reduced protocol that fits a 2-core CPU (preset atari_small), 3 seeds: 73 min on 2 cores.
# Run: python run.py sweeps=breakout_small -m   (the floor, scored the same way: python -m daqn.commands.random_play
# preset=atari_small -m seed=0,1,2)
defaults:
  - override /preset: atari_small

threads: 1

launch:
  parallel: 2

hydra:
  sweeper:
    params:
      arm: dqn,daqn_all,first_layer_all
      seed: range(3)
