"""Pretraining corpora: which data `pretrain=<corpus>` means for each env.

CartPole: observations of a random-policy agent. RPS: images of the training split (all
four classes, or background only) or MNIST digits. Test images never reach pretraining.
"""

from pathlib import Path

import numpy as np
from omegaconf import DictConfig

from daqn import envs
from daqn.data import mnist, synthetic
from daqn.data.images import CLASSES, folder_fingerprint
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


def _subset(images: np.ndarray, samples: int, seed: int) -> np.ndarray:
    """At most `samples` items, a seeded random subset kept in index order."""
    if len(images) <= samples:
        return np.asarray(images)
    return np.asarray(images[np.sort(np.random.default_rng(seed).choice(len(images), samples, replace=False))])


def load(pretrain: DictConfig, env_cfg: DictConfig, seed: int) -> np.ndarray:
    """The corpus as an array of observations shaped like the env's (at most `pretrain.samples`)."""
    check(pretrain, env_cfg)
    corpus = pretrain.corpus
    if env_cfg.name == "cartpole":
        return random_policy_observations(env_cfg, pretrain.samples, seed)
    if corpus == "mnist":
        return mnist.as_rgb_images(_subset(mnist.load_digits(pretrain.file), pretrain.samples, seed), env_cfg.image_size)
    classes = CLASSES if corpus == "all" else ("background",)
    images, _ = envs.image_set(env_cfg).split("train", classes)
    if len(images) == 0:
        raise ConfigError(f"pretrain={corpus}: the image set has no training images of {', '.join(classes)}")
    return _subset(images, pretrain.samples, seed)


def data_fingerprint(pretrain: DictConfig, env_cfg: DictConfig) -> dict:
    """What the corpus is read from, beyond the config: the MNIST file's content, the user photo
    folder's files (names, sizes, modification times) or the image generator's version."""
    if pretrain.corpus == "mnist":
        return {"mnist_sha256": mnist.digest(pretrain.file)}
    if env_cfg.get("images") is None:  # observations of the env itself: its code and config say it all
        return {}
    if env_cfg.images.path:
        folder = Path(env_cfg.images.path).expanduser().resolve()
        return {"photos": folder_fingerprint(folder) if folder.is_dir() else []}
    return {"generator_version": synthetic.VERSION}
