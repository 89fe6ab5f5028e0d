# @package _global_
# Pretraining objectives on CartPole, the paper's protocol (3k DQN steps, 100 test episodes): dqn and DAQN with the
# `all` corpus under each objective (ae = the paper's auto-encoder, denoising, vae, contrastive), 20 seeds.
# dqn does not depend on the objective: its job runs once per seed, the other objectives' dqn jobs find it finished.
# Run: python run.py sweeps=objectives_cartpole -m     (then: python -m analysis.report --parent <the sweep's run>)
defaults:
  - override /env: cartpole

threads: 1

launch:
  parallel: 2

hydra:
  sweeper:
    params:
      arm: dqn,daqn_all
      objective: ae,denoising,vae,contrastive
      seed: range(20)
