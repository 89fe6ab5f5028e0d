# @package _global_
# Ablation the paper raises but does not run: how many weighted encoder layers to transfer
# (0 = pretrained but nothing copied, 1 = Sandven's first layer, 2 = two layers, all = DAQN:
# the 3 dense layers on CartPole, the 3 conv + 1 dense layers on RPS).
# Run: python run.py sweeps=ablation_depth -m      (another env: add env=..., e.g. preset=rps_small)

threads: 1

launch:
  parallel: 2

hydra:
  sweeper:
    params:
      transfer.depth: 0,1,2,all
      seed: range(10)
