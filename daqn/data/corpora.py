"""Pretraining corpora: which data `pretrain=<corpus>` means for each env."""

import numpy as np
from omegaconf import DictConfig

from daqn.data.rollouts import random_policy_observations
from daqn.errors import ConfigError


def check(pretrain: DictConfig, env_cfg: DictConfig) -> None:
    valid = ["none", *env_cfg.corpora]
    if pretrain.corpus not in valid:
        raise ConfigError(
            f"pretrain={pretrain.corpus} makes no sense for env={env_cfg.name}; valid: {', '.join(valid)}"
        )
    if pretrain.corpus != "none" and (not isinstance(pretrain.samples, int) or pretrain.samples < 1):
        raise ConfigError(f"pretrain.samples={pretrain.samples!r}; it must be a positive integer")


def load(pretrain: DictConfig, env_cfg: DictConfig, seed: int) -> np.ndarray:
    """The corpus as an array of observations shaped like the env's (at most `pretrain.samples`)."""
    check(pretrain, env_cfg)
    if env_cfg.name == "cartpole" and pretrain.corpus == "all":
        return random_policy_observations(env_cfg, pretrain.samples, seed)
    raise ConfigError(f"no loader for pretrain={pretrain.corpus} on env={env_cfg.name}")
