# What each pretraining corpus gives the RPS encoder, measured without DQN (daqn/commands/probe.py).
# Use: python -m daqn.commands.probe [preset=rps_small] [probe.corpora=[none,mnist]] [probe.objectives=[ae,vae]]
# [probe.out=reports/probe]
# Every other override is as for run.py; `pretrain` is set per corpus by the probe itself.
defaults:
  - experiment
  - override env: rps
  - _self_

probe:
  out: reports/probe               # probe.md and filters.png go here
  corpora: [none, all, background, mnist]
  objectives: [ae]                 # every corpus is pretrained under each: [ae, denoising, vae, contrastive]

hydra:
  job:
    name: probe
  help:   # the tool's own usage, not the 100-odd lines of the experiment config (--cfg job prints those)
    template: |
      python -m daqn.commands.probe [overrides]: what each pretraining corpus gives the RPS encoder, measured without DQN.
      Its own settings: probe.out (probe.md, filters.png), probe.corpora=[none,all,background,mnist],
      probe.objectives=[ae,denoising,vae,contrastive]. Everything else as for run.py (preset=rps_small, ...).
      Print the resolved config with --cfg job; the defaults tree with --info defaults.
