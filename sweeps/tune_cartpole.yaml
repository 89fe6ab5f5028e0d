# @package _global_
# CartPole (the paper's protocol, 3k steps): dqn, daqn-all and first-layer-all, each tuned with 30 Optuna
# trials on tuning seeds 100-102, then tested at its own best on seeds 0-19, beside all three at the defaults.
# Scored by how fast it learns (the mean of eval/reward over its curve), the paper's claim.
# Run: python run.py sweeps=tune_cartpole -m     (watch: optuna-dashboard sqlite:///mlruns/optuna.db)
# About 15 min on 2 cores (AMD EPYC, AVX2): docs/results/tuned-cartpole.md.
defaults:
  - override /env: cartpole

threads: 1

launch:
  parallel: 2
  seeds_per_process: 3       # a trial's three tuning seeds in lockstep, in one process

tune:
  trials: 30
  seeds: [100, 101, 102]
  objective: auc
  per_round: 2               # two trials per arm at a time: six processes a round for two cores
  pruner: median             # a trial whose curve so far is behind the finished trials' median stops (after 5 finished,
                             # from a quarter of its steps on)
  space:
    agent.lr: {low: 1.0e-4, high: 1.0e-2, log: true}      # keras-rl's example: 1e-3
    agent.target_update: {low: 1.0e-3, high: 1.0e-1, log: true}   # a soft update's rate; keras-rl's example: 1e-2
    agent.exploration.tau: {low: 0.1, high: 10.0, log: true}  # Boltzmann temperature; keras-rl's default: 1
    autoencoder.epochs: {low: 5, high: 100, step: 5}        # pretraining arms only; the paper's CartPole: 25

hydra:
  sweeper:
    params:
      arm: dqn,daqn_all,first_layer_all
      seed: range(20)          # the test seeds
