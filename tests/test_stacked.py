"""K replicates trained as one (daqn.nets.stacked, learner.group_updater) take each replicate's own step:
the same as K separate updates of K networks from the same states (learner.updater), within 1e-5. Dense
networks take both written out (daqn.dense), the others autograd's. A group's dense auto-encoders pretrain
as one the same way (pretraining.fit_together)."""

import copy

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from daqn import optim, pretraining
from daqn.dense import DenseChain
from daqn.dqn import learner
from daqn.dqn.replay import Batch
from daqn.nets import QNetwork, initialise
from daqn.nets.stacked import Stacked
from daqn.objectives.ae import AutoEncoding
from daqn.objectives.denoising import Denoising
from tests.conftest import make_cfg

REPLICATES = 3
BATCH = 6
TOLERANCE = 1e-5
# After the first update the replicates' weights differ by rounding, and a conv layer's gradient (a sum over thousands
# of terms) carries that to about 1e-4 of its size: 3.4e-5 of 0.13 on RPS under centered RMSprop, with one thread's
# kernels (AMD EPYC, AVX2; two threads' kernels stayed within 1e-5).
DRIFTED = 1e-4
# (overrides, one observation's shape, actions, dtype): every network the project trains
NETWORKS = {
    "cartpole": (["env=cartpole"], (4,), 2, torch.float32),
    "rps": (["env=rps", "env.image_size=64"], (64, 64, 3), 3, torch.uint8),  # the paper's network; 120x120 costs 3x
    "breakout": (["env=atari"], (88, 88, 4), 4, torch.uint8),
    "minatar": (["env=minatar"], (10, 10, 4), 6, torch.bool),
}
OPTIMIZERS = {
    "sgd": ("sgd", 0.05, {}),
    "adam": ("adam", 1e-3, {}),
    "centered rmsprop": ("rmsprop", 2.5e-4, {"alpha": 0.95, "eps": 0.01, "centered": True}),
}


def observations(shape: tuple, dtype: torch.dtype, generator: torch.Generator) -> torch.Tensor:
    if dtype == torch.float32:
        return torch.randn((BATCH, *shape), generator=generator)
    high = 2 if dtype == torch.bool else 256
    return torch.randint(0, high, (BATCH, *shape), generator=generator).to(dtype)


def random_batch(shape: tuple, dtype: torch.dtype, actions: int, generator: torch.Generator, bootstraps: bool) -> Batch:
    terminal = (torch.rand(BATCH, generator=generator) < 0.3).float() if bootstraps else torch.ones(BATCH)
    return Batch(
        obs=observations(shape, dtype, generator),
        action=torch.randint(0, actions, (BATCH,), generator=generator),
        reward=torch.randn(BATCH, generator=generator),
        next_obs=observations(shape, dtype, generator) if bootstraps else None,
        terminal=terminal,
        bootstraps=bootstraps,
    )


def replicates(network: str, freeze_first: bool = False) -> tuple[list[QNetwork], tuple, int, torch.dtype]:
    overrides, shape, actions, dtype = NETWORKS[network]
    spec = make_cfg(*overrides).env.network
    nets = []
    for seed in range(REPLICATES):
        torch.manual_seed(seed)
        net = initialise(QNetwork(spec, shape, actions), "keras")
        if freeze_first:  # a frozen transferred layer (transfer=frozen)
            next(net.encoder.parameters()).requires_grad_(False)
        nets.append(net)
    return nets, shape, actions, dtype


def close(mine: torch.Tensor, theirs: torch.Tensor, tolerance: float, what: str, rtol: float = TOLERANCE) -> None:
    torch.testing.assert_close(mine, theirs, atol=tolerance, rtol=rtol, msg=lambda m: f"{what}: {m}")


def assert_same_steps(network: str, optimizer: str, updates: int = 2, double_dqn: bool = False,
                      grad_clip: float | None = None, freeze_first: bool = False,
                      rows: list[int] | None = None) -> None:  # fmt: skip
    """`rows`: only these replicates update (their batches alone); the others keep their weights."""
    nets, shape, actions, dtype = replicates(network, freeze_first)
    name, lr, options = OPTIMIZERS[optimizer]
    separate = [copy.deepcopy(net) for net in nets]
    separate_targets = [copy.deepcopy(net).requires_grad_(False) for net in nets]
    separate_optimizers = [optim.make(name, net.parameters(), lr, "agent", options) for net in separate]
    online, target = Stacked(nets), Stacked(separate_targets).requires_grad_(False)
    stacked_optimizer = optim.make(name, online.trainable(), lr, "agent", options)
    together_update = learner.group_updater(online, target, stacked_optimizer, 0.99, double_dqn, 1.0, grad_clip)
    updating = list(range(REPLICATES)) if rows is None else rows
    generator = torch.Generator().manual_seed(7)
    # Adam's step is lr * m / (sqrt(v) + 1e-8): a gradient within rounding of zero may step by up to lr either way,
    # so Adam's weights are held to lr per update, and its gradients to 1e-5 where the states are the same (the first).
    step_tolerance = lr * updates if name == "adam" else TOLERANCE
    bootstraps = network != "rps"  # an RPS round is one step: every row terminal, no next observations
    for update in range(updates):
        batches = [random_batch(shape, dtype, actions, generator, bootstraps) for _ in nets]
        one_by_one = [
            learner.updater(separate[k], separate_targets[k], separate_optimizers[k], 0.99, double_dqn, 1.0, grad_clip)(
                batches[k]
            )
            for k in updating
        ]
        together = together_update(learner.stack_batches([batches[k] for k in updating]), rows)
        for key in ("loss", "mean_q"):
            close(together[key], torch.stack([out[key] for out in one_by_one]), TOLERANCE, key)
        for k, net in enumerate(separate):
            for param, theirs in net.named_parameters():
                mine = online.params[param]
                if k not in updating:  # a replicate that did not update keeps its weights
                    assert torch.equal(mine[k], dict(nets[k].named_parameters())[param].detach()), param
                    continue
                if theirs.grad is not None and (update == 0 or name != "adam"):
                    within = TOLERANCE if update == 0 else DRIFTED  # from the same weights: 1e-5
                    close(mine.grad[k], theirs.grad, within, f"replicate {k}'s gradient of {param}", within)
                close(mine[k], theirs, step_tolerance, f"replicate {k}'s {param}")
    if freeze_first:
        first = next(iter(online.params))
        for k, net in enumerate(nets):
            assert torch.equal(online.params[first][k], dict(net.named_parameters())[first])


@pytest.mark.parametrize("optimizer", OPTIMIZERS)
@pytest.mark.parametrize("network", NETWORKS)
def test_one_stacked_update_equals_separate_updates_of_each_replicate(network, optimizer):
    assert_same_steps(network, optimizer)


@pytest.mark.parametrize("network", ["cartpole", "minatar"])
def test_double_dqn_and_gradient_clipping_act_on_each_replicate_alone(network):
    # clipped at a norm small enough to bind: each replicate is scaled by its own norm, not the group's
    assert_same_steps(network, "sgd", double_dqn=True, grad_clip=0.01)


@pytest.mark.parametrize("network", ["cartpole", "minatar"])  # written out and autograd's
def test_a_frozen_layer_stays_frozen_in_every_replicate(network):
    assert_same_steps(network, "adam", freeze_first=True)


@pytest.mark.parametrize("network", ["cartpole", "minatar"])
def test_the_replicates_that_update_alone_take_their_own_steps_and_the_others_keep_their_weights(network):
    # a keras-rl episode end of one seed, or seeds resumed at other steps; SGD: a zero gradient moves no weight
    assert_same_steps(network, "sgd", rows=[0, 2], double_dqn=True, grad_clip=0.01)


def test_the_hard_target_copy_reaches_every_replicate():
    nets, *_ = replicates("minatar")
    online = Stacked(nets)
    target = Stacked([copy.deepcopy(net) for net in reversed(nets)]).requires_grad_(False)
    learner.hard_update(target, online)
    for k, net in enumerate(nets):
        for mine, theirs in zip(target.unstack(k, copy.deepcopy(net)).parameters(), net.parameters(), strict=True):
            assert torch.equal(mine, theirs)


def test_stacked_dense_networks_are_one_chain_and_others_are_not():
    # so the cases above check the written-out step for CartPole and autograd's for the image networks
    assert DenseChain.of_stacked(Stacked(replicates("cartpole")[0])) is not None
    assert DenseChain.of_stacked(Stacked(replicates("minatar")[0])) is None
    frozen = DenseChain.of_stacked(Stacked(replicates("cartpole", freeze_first=True)[0]))
    assert frozen is not None and frozen.trainable[0] is False and all(frozen.trainable[1:])


def test_a_groups_auto_encoders_trained_together_are_each_seeds_own_fit():
    # pretraining.fit_together against pretraining.fit seed by seed: the same initial weights, corpus and batch
    # order per seed (a last batch of 10 included), so the same models and logged losses within rounding
    spec = OmegaConf.create({"input_scale": 0.5, "decoder_output": "linear",
                             "encoder": [{"kind": "dense", "units": 16}, {"kind": "dense", "units": 8}]})  # fmt: skip
    cfg = OmegaConf.create({"epochs": 3, "batch_size": 30, "optimizer": "adam", "lr": 0.01, "augment": None})
    seeds = [3, 5, 8]
    corpora = [np.random.default_rng(seed).normal(size=(100, 4)).astype(np.float32) for seed in seeds]
    cpu, ae = torch.device("cpu"), AutoEncoding("ae")
    logged: dict[str, dict[int, list[float]]] = {"alone": {}, "together": {}}

    def logger(how: str, seed: int):
        return lambda metrics, epoch: logged[how].setdefault(seed, []).append(metrics["ae/loss"])

    alone = [pretraining.fit(ae, spec, corpus, cfg, seed, cpu, logger("alone", seed))
             for seed, corpus in zip(seeds, corpora, strict=True)]  # fmt: skip
    together = pretraining.fit_together(ae, spec, corpora, cfg, seeds, cpu, [logger("together", seed) for seed in seeds])
    for seed, mine, theirs in zip(seeds, together, alone, strict=True):
        for (name, p), q in zip(mine.named_parameters(), theirs.parameters(), strict=True):
            close(p, q, TOLERANCE, f"seed {seed}'s {name}")
        assert len(logged["together"][seed]) == cfg.epochs
        close(torch.tensor(logged["together"][seed]), torch.tensor(logged["alone"][seed]), TOLERANCE, f"seed {seed}'s loss")
    assert not torch.equal(together[0].encoder[0][0].weight, together[1].encoder[0][0].weight)  # each seed its own


def test_only_the_papers_dense_auto_encoder_in_fp32_pretrains_together_and_any_other_says_why_not():
    dense_net = OmegaConf.create({"input_scale": 1.0, "decoder_output": "linear", "encoder": [{"kind": "dense", "units": 4}]})
    conv = [{"kind": "conv", "filters": 2, "kernel": 3}, {"kind": "dense", "units": 4}]
    conv_net = OmegaConf.create({"input_scale": 1.0, "decoder_output": "linear", "decoder": "transposed", "encoder": conv})
    plain = OmegaConf.create({"augment": None})
    vectors, images = [np.zeros((6, 4), np.float32)] * 2, [np.zeros((6, 8, 8, 1), np.float32)] * 2
    assert pretraining.apart(AutoEncoding("ae"), dense_net, vectors, plain, "fp32") is None
    assert "not a chain of dense layers" in pretraining.apart(AutoEncoding("ae"), conv_net, images, plain, "fp32")
    assert "precision=bf16" in pretraining.apart(AutoEncoding("ae"), dense_net, vectors, plain, "bf16")
    flips = OmegaConf.create({"augment": {"flip": True}})
    assert "autoencoder.augment" in pretraining.apart(AutoEncoding("ae"), dense_net, vectors, flips, "fp32")
    assert "objective=denoising" in pretraining.apart(Denoising("denoising"), dense_net, vectors, plain, "fp32")
    uneven = [np.zeros((6, 4), np.float32), np.zeros((5, 4), np.float32)]
    assert "differ in size ([5, 6])" in pretraining.apart(AutoEncoding("ae"), dense_net, uneven, plain, "fp32")
