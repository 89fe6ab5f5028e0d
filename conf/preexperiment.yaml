# The RPS pre-experiment (paper Sec. III-C-2, Table I): five candidate networks trained as
# supervised 4-class classifiers (rock, paper, scissors, background) on a 90/10 split.
# Use: python -m daqn.commands.preexperiment [preset=rps_small] [classifier.epochs=5 classifier.trials=1]
defaults:
  - env: rps
  - tracking: local
  - preset: null               # preset=rps_small: the reduced image set (its DQN settings go unused here)
  - _self_

seed: 0
device: cpu
threads: null

classifier:
  networks: [i, ii, iii, iv, v]
  epochs: 80                  # paper: accuracy after 80 epochs
  trials: 5                   # paper: five trials
  batch_size: 32              # ours
  optimizer: adam             # ours: the paper does not say
  lr: 0.001
  # Layer lists from the paper's table; every "fc" is a hidden ReLU layer, "softmax" the 4-way
  # output. Filter counts and kernel sizes are ours (the paper gives none); iii is the network
  # the DQN uses, so it is read from env.network.
  specs:
    i:
      - {kind: conv, filters: 16, kernel: 5, stride: 2, padding: 2}
      - {kind: maxpool, size: 2}
      - {kind: conv, filters: 32, kernel: 3, padding: 1}
      - {kind: maxpool, size: 2}
      - {kind: dense, units: 128}
    ii:
      - {kind: conv, filters: 16, kernel: 5, stride: 2, padding: 2}
      - {kind: maxpool, size: 2}
      - {kind: conv, filters: 32, kernel: 3, padding: 1}
      - {kind: conv, filters: 32, kernel: 3, stride: 2, padding: 1}
      - {kind: dense, units: 128}
    iii: ${env.network.encoder}
    iv:
      - {kind: conv, filters: 16, kernel: 5, stride: 2, padding: 2}
      - {kind: maxpool, size: 2}
      - {kind: conv, filters: 32, kernel: 3, padding: 1}
      - {kind: conv, filters: 32, kernel: 3, padding: 1}
      - {kind: maxpool, size: 2}
      - {kind: conv, filters: 64, kernel: 3, padding: 1}
      - {kind: maxpool, size: 2}
      - {kind: dense, units: 128}
    v:
      - {kind: conv, filters: 16, kernel: 5, stride: 2, padding: 2}
      - {kind: maxpool, size: 2}
      - {kind: conv, filters: 32, kernel: 3, padding: 1}
      - {kind: conv, filters: 32, kernel: 3, padding: 1}
      - {kind: maxpool, size: 2}
      - {kind: dropout, p: 0.25}
      - {kind: conv, filters: 64, kernel: 3, padding: 1}
      - {kind: maxpool, size: 2}
      - {kind: dropout, p: 0.25}
      - {kind: dense, units: 128}
      - {kind: dense, units: 128}

tracking:
  experiment: rps-classifier

hydra:
  job:
    name: preexperiment
    chdir: false
  help:   # the tool's own usage, not the 100-odd lines of the experiment config (--cfg job prints those)
    template: |
      python -m daqn.commands.preexperiment [overrides]: the RPS pre-experiment, paper Table I's networks trained as classifiers.
      Its own settings: classifier.networks=[i,...,v], classifier.epochs, classifier.trials. The image set as for run.py
      (preset=rps_small, env.images.path=...).
      Print the resolved config with --cfg job; the defaults tree with --info defaults.
