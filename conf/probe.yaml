# What each pretraining corpus gives the RPS encoder, measured without DQN (daqn/probe.py).
# Use: python -m daqn.probe [preset=rps_small] [probe.corpora=[none,mnist]] [probe.out=reports/probe]
# Every other override is as for run.py; `pretrain` is set per corpus by the probe itself.
defaults:
  - experiment
  - override env: rps
  - _self_

probe:
  out: reports/probe               # probe.md and filters.png go here
  corpora: [none, all, background, mnist]

hydra:
  job:
    name: probe
