# @package _global_
# Rock-paper-scissors, paper Sec. III-C: dqn, daqn-all, daqn-background, daqn-mnist and
# first-layer-background x 5 seeds, 200k DQN steps, 4k test trials (hours per job on a CPU).
# Run: python run.py sweeps=rps_paper -m
defaults:
  - override /env: rps

launch:
  parallel: 1                  # one job uses every core; raise it on a bigger machine
  cpus: 4
  timeout_min: 720

hydra:
  sweeper:
    params:
      arm: dqn,daqn_all,daqn_background,daqn_mnist,first_layer_background
      seed: range(5)
