import itertools

import pytest
from hydra.errors import MissingConfigException

from daqn import pipeline
from daqn.errors import ConfigError
from tests.conftest import make_cfg, options

COMBINATIONS = list(itertools.product(options("env"), options("pretrain"), options("transfer")))


@pytest.mark.parametrize("env, pretrain, transfer", COMBINATIONS)
def test_every_combination_composes_and_validates_or_names_valid_corpora(env, pretrain, transfer):
    cfg = make_cfg(f"env={env}", f"pretrain={pretrain}", f"transfer={transfer}")
    assert cfg.env.name == env and cfg.pretrain.corpus == pretrain
    assert cfg.agent and cfg.autoencoder  # specialised by the env choice
    if pretrain == "none" or pretrain in cfg.env.corpora:
        pipeline.validate(cfg)
    else:
        valid = ", ".join(["none", *cfg.env.corpora])
        with pytest.raises(ConfigError, match=f"pretrain={pretrain} .* env={env}; valid: {valid}"):
            pipeline.validate(cfg)


def test_cartpole_defaults_follow_the_paper():
    cfg = make_cfg()
    # 12 deg: what gym's CartPole code, which the paper ran, used (the paper's "15" is gym's web page)
    assert (cfg.env.angle_limit_deg, cfg.env.max_episode_steps, cfg.train.steps, cfg.eval.episodes) == (12, 300, 3000, 100)
    assert cfg.semantics.name == "keras_rl" and cfg.semantics.init == "keras" and cfg.semantics.episode_end_update
    assert (cfg.pretrain.corpus, cfg.pretrain.samples, cfg.autoencoder.epochs) == ("all", 10_000, 25)
    assert cfg.agent.exploration.kind == "boltzmann" and cfg.agent.optimizer == "adam" and cfg.agent.double_dqn


def test_unknown_choice_lists_available_options():
    with pytest.raises(MissingConfigException) as error:
        make_cfg("pretrain=imagenet")
    assert all(option in str(error.value) for option in options("pretrain"))


@pytest.mark.parametrize("override, message", [
    ("train.steps=0", "must be positive"),
    ("device=cuda:3", "valid here: cpu"),
    ("semantics.sampling=prioritised", "semantics.sampling='prioritised'; valid: keras_rl, uniform"),
    ("semantics.init=orthogonal", "semantics.init='orthogonal'; valid: keras, torch"),
    ("agent.batch_size=0", "agent.batch_size=0 must be at least 1"),
    ("agent.memory=16", "at most agent.memory=16"),
])
def test_bad_values_are_rejected_before_work(override, message):
    with pytest.raises(ConfigError, match=message):
        pipeline.validate(make_cfg(override))
