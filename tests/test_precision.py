"""precision=bf16: the conv networks' forward passes in bfloat16, fp32 weights and losses."""

import copy

import numpy as np
import pytest
import torch

from daqn import optim, pipeline, precision, pretraining, validation
from daqn.dqn import learner, replay
from daqn.errors import ConfigError
from daqn.nets import QNetwork
from daqn.objectives import Objective
from tests.conftest import make_cfg
from tests.test_rps import SMALL


def rps_update(arithmetic: str):
    """One DQN update of the RPS network on a fixed batch, under `arithmetic`: the loss and the weights after."""
    cfg = make_cfg(*SMALL)
    torch.manual_seed(0)
    qnet = precision.prepare(QNetwork(cfg.env.network, (36, 36, 3), 3), arithmetic)
    target = copy.deepcopy(qnet).requires_grad_(False)
    opt = optim.make("sgd", qnet.parameters(), 0.01)
    memory = replay.make(64, (36, 36, 3), np.dtype(np.uint8), "uniform", 0)
    rng = np.random.default_rng(0)
    for _ in range(64):
        image = rng.integers(0, 256, (36, 36, 3), dtype=np.uint8)
        memory.add(image, int(rng.integers(3)), 1.0, image, True)
    batch = memory.sample(32, rng, torch.device("cpu"))
    forward = precision.forward(arithmetic, torch.device("cpu"))
    out = learner.update(qnet, target, opt, batch, 0.99, False, 1.0, None, forward)
    return out["loss"], qnet


def test_bf16_updates_fp32_weights_in_channels_last_with_an_fp32_loss_close_to_fp32s():
    loss32, net32 = rps_update("fp32")
    loss16, net16 = rps_update("bf16")
    assert loss16.dtype == torch.float32 and all(p.dtype == torch.float32 for p in net16.parameters())
    conv = net16.encoder[0][0].weight
    assert conv.is_contiguous(memory_format=torch.channels_last) and not net32.encoder[0][0].weight.is_contiguous(
        memory_format=torch.channels_last
    )
    assert abs(float(loss16) - float(loss32)) < 0.02 * abs(float(loss32)) + 1e-3  # bfloat16 keeps ~3 significant digits
    changed = [float((a - b).detach().abs().max()) for a, b in zip(net16.parameters(), net32.parameters(), strict=True)]
    assert max(changed) < 1e-2  # the same step, to bfloat16's rounding


def test_bf16_pretraining_learns_as_fp32_does(tmp_path):
    cfg = make_cfg(*SMALL, f"env.images.cache={tmp_path / 'cache'}", "autoencoder.epochs=3", "autoencoder.augment=null")
    corpus = np.random.default_rng(0).integers(0, 256, (64, 36, 36, 3), dtype=np.uint8)
    losses = {}
    for arithmetic in ("fp32", "bf16"):
        logged: list[dict] = []
        pretraining.fit(
            Objective.of(cfg.pretrain.objective), cfg.env.network, corpus, cfg.autoencoder, 0, torch.device("cpu"),
            lambda m, s, out=logged: out.append(m), cfg.semantics.init, None, arithmetic,
        )  # fmt: skip
        losses[arithmetic] = [m["ae/loss"] for m in logged]
    assert losses["bf16"][-1] < losses["bf16"][0]
    np.testing.assert_allclose(losses["bf16"], losses["fp32"], rtol=0.05)


def test_an_unknown_precision_is_refused_naming_the_valid_ones():
    with pytest.raises(ConfigError, match=r"precision='fp8'; valid: fp32, bf16"):
        validation.validate(make_cfg("precision=fp8"))


def test_bf16_where_the_hardware_would_emulate_it_is_warned_of_before_a_conv_job_runs(monkeypatch, tmp_path, store, caplog):
    monkeypatch.setattr(precision, "native", lambda device: False)
    cfg = make_cfg("env=minatar", "precision=bf16", f"tracking.uri={store}")
    with caplog.at_level("WARNING", logger="daqn.pipeline"):
        pipeline.build(pipeline.plan(cfg, tmp_path))
    assert "precision=bf16 on this CPU" in caplog.text and "slower than precision=fp32" in caplog.text


def test_bf16_is_not_warned_of_where_it_changes_nothing_or_runs_in_hardware(monkeypatch):
    dense, conv = QNetwork(make_cfg().env.network, (4,), 2), QNetwork(make_cfg("env=minatar").env.network, (10, 10, 4), 6)
    cpu = torch.device("cpu")
    assert precision.warning("fp32", cpu, conv) is None
    monkeypatch.setattr(precision, "native", lambda device: False)
    assert precision.warning("bf16", cpu, dense) is None  # dense networks keep their fp32 path
    assert precision.warning("bf16", cpu, conv) is not None
    monkeypatch.setattr(precision, "native", lambda device: True)
    assert precision.warning("bf16", cpu, conv) is None
