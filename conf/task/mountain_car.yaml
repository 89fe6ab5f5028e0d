# @package _global_
# MountainCar-v0 as a task of the cross-task study (sweeps=classic_control): gymnasium's MountainCar (200-step episodes, -1 a step until the flag), through env=gym.
# Its protocol is ours, cut to fit a 2-core CPU: 20,000 DQN steps, 10 test episodes every 2,000.
defaults:
  - override /env: gym

env:
  id: MountainCar-v0

train:
  steps: 20000
  log_every: 1000
  checkpoint_every: 10000

eval:
  every: 2000
  episodes: 10

agent:
  exploration:
    eps_steps: 10000           # half the steps, as the family's default
