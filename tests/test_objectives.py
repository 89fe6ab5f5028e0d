"""Pretraining objectives: each one learns, hands over only its encoder, and is part of the reuse key."""

import mlflow
import numpy as np
import pytest
import torch

from daqn import envs, pipeline, pretraining, validation
from daqn.corpora import Corpus
from daqn.errors import ConfigError
from daqn.nets import QNetwork
from daqn.objectives import Objective
from daqn.transfer import Transfer
from tests.conftest import TINY, make_cfg, options
from tests.test_rps import SMALL

OBJECTIVES = options("objective")


def pretrain(*overrides, epochs=6):
    """The objective's model fitted on a small corpus of the config's env, and the per-epoch terms it logged."""
    cfg = make_cfg(*overrides, f"autoencoder.epochs={epochs}", "autoencoder.optimizer=adam", "autoencoder.lr=0.003")
    plugin, corpus = envs.plugin(cfg.env), Corpus.of(cfg.pretrain)
    observations = corpus.observations(plugin, seed=0)
    logged: list[dict] = []
    model = pretraining.fit(
        Objective.of(cfg.pretrain.objective), cfg.env.network, observations, cfg.autoencoder, 0, torch.device("cpu"),
        lambda metrics, step: logged.append(metrics), cfg.semantics.init, corpus.stride(plugin),
    )  # fmt: skip
    return cfg, model, logged


def test_the_objectives_offered_are_the_four_of_the_study():
    assert OBJECTIVES == ["ae", "contrastive", "denoising", "vae"]


@pytest.mark.parametrize("objective", OBJECTIVES)
def test_each_objective_s_loss_falls_on_a_small_random_policy_corpus(objective):
    _, _, logged = pretrain("env=cartpole", f"objective={objective}", "pretrain.samples=512")
    losses = [epoch["ae/loss"] for epoch in logged]
    assert len(losses) == 6 and all(np.isfinite(losses))
    assert losses[-1] < losses[0]
    if objective == "vae":
        assert {"ae/reconstruction", "ae/kl"} <= set(logged[0])  # both terms of the ELBO, logged apart


@pytest.mark.parametrize("objective", ["contrastive", "denoising"])
def test_image_objectives_learn_from_photos_without_time_order(tmp_path, objective):
    overrides = [*SMALL, f"env.images.cache={tmp_path / 'cache'}", "pretrain=all", f"objective={objective}"]
    if objective == "denoising":
        overrides.append("pretrain.objective.noise=masking")
    cfg, _, logged = pretrain(*overrides, epochs=4)
    assert Corpus.of(cfg.pretrain).stride(envs.plugin(cfg.env)) is None  # photographs: augmented positives
    assert logged[-1]["ae/loss"] < logged[0]["ae/loss"]


def test_temporal_positives_need_a_corpus_with_time_order(tmp_path):
    with pytest.raises(ConfigError, match="positives=temporal, but this corpus has no time order; valid: auto, augmented"):
        pretrain(
            *SMALL, f"env.images.cache={tmp_path / 'cache'}", "objective=contrastive", "pretrain.objective.positives=temporal"
        )


@pytest.mark.parametrize("objective", OBJECTIVES)
def test_transfer_copies_the_trained_encoder_and_never_the_objective_s_head(objective):
    cfg, model, _ = pretrain("env=cartpole", f"objective={objective}", "pretrain.samples=256", epochs=1)
    torch.manual_seed(1)
    qnet = QNetwork(cfg.env.network, (4,), 2)
    head_before = {k: v.clone() for k, v in qnet.head.state_dict().items()}
    Transfer.of(cfg.transfer, qnet.encoder).copy(model.encoder, qnet.encoder)
    for key, value in model.encoder.state_dict().items():
        torch.testing.assert_close(qnet.encoder.state_dict()[key], value)
    for key, value in qnet.head.state_dict().items():
        torch.testing.assert_close(value, head_before[key])
    own = {k for k in model.state_dict() if not k.startswith(("encoder.", "preprocess."))}
    assert own and not own & set(qnet.state_dict())  # decoder, projection or log-variance head: left behind


def key(*overrides):
    cfg = make_cfg(*overrides)
    return pretraining.cache_key(cfg, Corpus.of(cfg.pretrain).fingerprint(envs.plugin(cfg.env)))


def test_the_reuse_key_differs_per_objective_and_per_value_but_the_corpus_does_not():
    keys = {o: key(f"objective={o}") for o in OBJECTIVES}
    assert len(set(keys.values())) == len(OBJECTIVES)
    assert key("objective=vae", "pretrain.objective.beta=4") != keys["vae"]
    assert key("objective=contrastive", "pretrain.objective.temperature=0.5") != keys["contrastive"]
    corpus = {o: pretraining.corpus_key(make_cfg(f"objective={o}"), {}) for o in OBJECTIVES}
    assert len(set(corpus.values())) == 1  # the same observations, whatever is learnt from them


def test_a_bad_objective_value_is_refused_before_any_work_naming_the_valid_ones():
    with pytest.raises(ConfigError, match=r"pretrain.objective.noise='salt'; valid: gaussian, masking"):
        validation.validate(make_cfg("objective=denoising", "pretrain.objective.noise=salt"))
    with pytest.raises(ConfigError, match=r"pretrain.objective.positives='future'; valid: auto, temporal, augmented"):
        validation.validate(make_cfg("objective=contrastive", "pretrain.objective.positives=future"))


@pytest.mark.integration
@pytest.mark.parametrize("objective", ["vae", "contrastive"])
def test_a_daqn_job_names_and_tags_its_objective_on_both_runs(store, objective):
    experiment = f"test-objective-{objective}"
    result = pipeline.run_job(
        make_cfg(*TINY, f"objective={objective}", f"tracking.uri={store}", f"tracking.experiment={experiment}")
    )
    client = mlflow.MlflowClient(store)
    run = client.get_run(result["run_id"])
    assert result["method"] == f"daqn-all+{objective}" == run.data.tags["method"]
    pretraining = client.get_run(run.data.tags["pretrain_run_id"])
    assert run.data.tags["objective"] == pretraining.data.tags["objective"] == objective
    assert pretraining.info.run_name == f"{objective}-all-seed0"
    assert "ae/loss" in pretraining.data.metrics


def test_plain_dqn_is_one_replicate_whatever_the_pretraining_settings_say():
    from daqn import resume

    def run_key(*overrides):
        cfg = make_cfg(*overrides)
        return resume.run_key(cfg, resume.data_fingerprint(envs.plugin(cfg.env), Corpus.of(cfg.pretrain)))

    dqn = {run_key("pretrain=none", f"objective={o}") for o in OBJECTIVES} | {run_key("pretrain=none", "autoencoder.epochs=3")}
    assert len(dqn) == 1  # a sweep over objectives runs its dqn arm once per seed
    assert run_key("pretrain=all", "objective=vae") != run_key("pretrain=all")
