# @package _global_
# Atari Breakout, paper Sec. III-B: dqn, daqn-all, first-layer-all, 1.25M DQN steps, 20 test episodes.
# Run: python run.py sweeps=breakout_paper -m        (on a GPU: add device=cuda; hours per job on a CPU)
defaults:
  - override /env: atari

launch:
  parallel: 1
  cpus: 4
  gpus: 1                      # device=cuda on a cluster node
  mem_gb: 16                   # the 1M-transition replay is 7.2 GiB
  timeout_min: 2880

hydra:
  sweeper:
    params:
      arm: dqn,daqn_all,first_layer_all
      seed: range(5)
