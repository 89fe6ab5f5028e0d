# @package _global_
# RPS on the reduced protocol (preset rps_small): dqn against daqn-all, each with the same number of Optuna
# trials over the learning rate and the exploration schedule on tuning seeds 100-102, then tested at its own
# best on seeds 0-4, beside both at the defaults: 12 trials each are 92 jobs (and 8 auto-encoders). What a job costs
# depends on the CPU 5-fold: about 4 minutes two at a time on one 2-core AMD EPYC (AVX2, 53 steps/s, 2026-12-18),
# 16 on another (AVX2, 12.5 steps/s: one 64x64 update 39 ms on one thread, 2026-12-23; its auto-encoders 10 min each).
# Run: python run.py sweeps=tune_rps_small -m
# Cut to fit 80 minutes of the slower one (as run for docs/results/tuned-rps.md): 3k steps, 4 trials on 2 seeds, tested on 3:
#   python run.py sweeps=tune_rps_small -m tune.trials=4 'tune.seeds=[100,101]' tune.per_round=2 train.steps=3000 'seed=range(3)'
defaults:
  - override /preset: rps_small

threads: 1

launch:
  parallel: 2

tune:
  trials: 12
  seeds: [100, 101, 102]
  objective: auc
  pruner: median
  space:
    agent.lr: {low: 1.0e-3, high: 5.0e-2, log: true}       # the paper's 0.001, the preset's 0.01
    agent.exploration.eps_start: {low: 0.1, high: 1.0}      # keras-rl's fixed 0.1 ... our earlier annealed 1.0
    agent.exploration.eps_steps: {low: 1, high: 3000, log: true}   # steps to anneal to eps_end (1: fixed)

hydra:
  sweeper:
    params:
      arm: dqn,daqn_all
      seed: range(5)
