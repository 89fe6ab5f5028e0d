"""Backpropagation written out (daqn.dense) against autograd's: the same numbers, bit for bit."""

import copy
import math

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from daqn import dense, nets, optim, pretraining
from daqn.dense import DenseChain
from daqn.dqn import learner
from daqn.dqn.replay import Batch
from daqn.objectives.ae import AutoEncoding


def network(scale=1.0, layers=({"kind": "dense", "units": 16},) * 3, output="linear"):
    return OmegaConf.create({"input_scale": scale, "decoder_output": output, "encoder": list(layers)})


def qnet(spec, obs_shape=(4,), actions=3):
    return nets.initialise(nets.QNetwork(spec, obs_shape, actions), "keras")


def batches(count, size, rng):
    for _ in range(count):
        yield Batch(
            obs=torch.randn(size, 4, generator=rng) * 3,
            action=torch.randint(3, (size,), generator=rng),
            reward=torch.randn(size, generator=rng),
            next_obs=torch.randn(size, 4, generator=rng) * 3,
            terminal=(torch.rand(size, generator=rng) < 0.2).float(),
        )


@pytest.mark.parametrize(
    "scale, double_dqn, delta_clip, grad_clip, optimizer, frozen, batch_size",
    [
        (1.0, True, math.inf, None, "adam", False, 32),  # the paper's CartPole update
        (0.5, False, 1.0, None, "sgd", False, 30),  # a batch whose 1/N is not a power of two
        (1.0, True, 1.0, 0.5, "rmsprop", False, 32),
        (1.0, True, math.inf, None, "adam", True, 32),  # a frozen first layer (transfer.freeze)
    ],
)
def test_the_dense_dqn_update_equals_autograds_bit_for_bit(
    scale, double_dqn, delta_clip, grad_clip, optimizer, frozen, batch_size
):
    torch.manual_seed(0)
    fast = qnet(network(scale))
    if frozen:
        fast.encoder[0].requires_grad_(False)
    slow = copy.deepcopy(fast)
    targets = [copy.deepcopy(n).requires_grad_(False) for n in (fast, slow)]
    optimisers = [optim.make(optimizer, n.parameters(), 0.01) for n in (fast, slow)]
    settings = (0.99, double_dqn, delta_clip, grad_clip)
    update = learner.updater(fast, targets[0], optimisers[0], *settings)
    moved = False
    for step, batch in enumerate(batches(40, batch_size, torch.Generator().manual_seed(1))):
        before = [p.clone() for p in fast.parameters()]
        fast_out, slow_out = update(batch), learner.update(slow, targets[1], optimisers[1], batch, *settings)
        assert all(torch.equal(fast_out[key], slow_out[key]) for key in ("loss", "mean_q"))
        for p, q in zip(fast.parameters(), slow.parameters(), strict=True):
            assert torch.equal(p, q)
        moved |= any(not torch.equal(p, b) for p, b in zip(fast.parameters(), before, strict=True))
        if step % 5 == 4:  # targets that differ from the online net
            for target, online in zip(targets, (fast, slow), strict=True):
                learner.soft_update(list(target.parameters()), list(online.parameters()), 0.1)
    assert moved
    if frozen:
        assert fast.encoder[0][0].weight.grad is None


@pytest.mark.parametrize("output", ["linear", "sigmoid"])
def test_dense_auto_encoder_training_equals_autograds_bit_for_bit(output, monkeypatch):
    spec = network(0.5, [{"kind": "dense", "units": 16}, {"kind": "dense", "units": 8}], output)
    cfg = OmegaConf.create({"epochs": 2, "batch_size": 30, "optimizer": "adam", "lr": 0.01, "augment": None})
    corpus = np.random.default_rng(0).normal(size=(100, 4)).astype(np.float32)
    fit = lambda: pretraining.fit(AutoEncoding("ae"), spec, corpus, cfg, 0, torch.device("cpu"), lambda metrics, step: None)
    fast = fit()
    monkeypatch.setattr(dense, "DenseChain", type("NoChain", (), {"of": staticmethod(lambda network: None)}))
    slow = fit()
    assert DenseChain.of(fast) is not None
    for p, q in zip(fast.parameters(), slow.parameters(), strict=True):
        assert torch.equal(p, q)


def test_only_networks_of_dense_layers_are_chains():
    assert DenseChain.of(qnet(network())) is not None
    with_dropout = network(layers=[{"kind": "dense", "units": 8}, {"kind": "dropout", "p": 0.5}])
    assert DenseChain.of(qnet(with_dropout)) is None
    conv = network(layers=[{"kind": "conv", "filters": 2, "kernel": 3}, {"kind": "dense", "units": 4}])
    assert DenseChain.of(qnet(conv, obs_shape=(8, 8, 1))) is None
    assert DenseChain.of(torch.nn.Sequential(torch.nn.Linear(4, 2))) is None  # not one of ours: its forward is unknown


def test_a_chain_acts_as_its_network_does():
    net = qnet(network(0.25))
    obs = torch.randn(5, 4)
    with torch.no_grad():
        assert torch.equal(DenseChain.of(net)(obs), net(obs))
