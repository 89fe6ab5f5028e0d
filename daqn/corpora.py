"""What an encoder is pretrained on: one class per kind of corpus, one `conf/pretrain/` file per corpus.

A corpus is built once from its config group (`Corpus.of(cfg.pretrain)`, Hydra's `_target_`) and
answers for itself: its observations for an env, what it reads beyond the config (its
fingerprint, part of every identity that depends on it), and where it comes from. Adding a
corpus: a YAML file (`EnvObservations` with a name the env offers in `env.corpora`), or, for
data from elsewhere, a class here (or anywhere `_target_` can name) and its YAML file.
"""

from dataclasses import dataclass

import hydra
import numpy as np
from omegaconf import DictConfig, OmegaConf

from daqn.data import mnist
from daqn.data.subset import subset
from daqn.envs.plugin import EnvPlugin
from daqn.errors import ConfigError, positive_int


@dataclass(frozen=True)
class Corpus:
    """Reward-free observations to pretrain on. `corpus` (the YAML key every run's params and tags
    carry) is its name: the `pretrain=` option."""

    corpus: str
    samples: int

    @property
    def name(self) -> str:
        return self.corpus

    @property
    def pretrains(self) -> bool:
        """Whether there is anything to pretrain on (plain DQN's `none` has not)."""
        return True

    @staticmethod
    def of(pretrain: DictConfig) -> "Corpus":
        """The corpus `pretrain` describes (its `objective` is the objective's: daqn.objectives)."""
        section = OmegaConf.to_container(pretrain, resolve=True)
        assert isinstance(section, dict)
        section.pop("objective", None)
        corpus = hydra.utils.instantiate(section)
        if not isinstance(corpus, Corpus):
            raise ConfigError(f"pretrain._target_={pretrain.get('_target_')!r} does not build a daqn.corpora.Corpus")
        return corpus

    def check_offered(self, plugin: EnvPlugin) -> None:
        """Refuse, before any work, a corpus the env of `plugin` cannot pretrain on (naming the valid ones)."""
        valid = ["none", *plugin.env.corpora]
        if self.name not in valid:
            raise ConfigError(f"pretrain={self.name} makes no sense for env={plugin.env.name}; valid: {', '.join(valid)}")
        positive_int(self.samples, "pretrain.samples")

    def observations(self, plugin: EnvPlugin, seed: int) -> np.ndarray:
        """At most `samples` observations shaped like the env's, drawn under `seed`."""
        raise NotImplementedError

    def fingerprint(self, plugin: EnvPlugin) -> dict:
        """What the corpus reads beyond the config (files, generator versions)."""
        raise NotImplementedError

    def stride(self, plugin: EnvPlugin) -> int | None:
        """How far apart two consecutive observations of one rollout lie in the corpus; None: no time order."""
        return None

    def source(self, plugin: EnvPlugin) -> str:
        """Where it comes from: a path, or how it is made (its MLflow data set's source)."""
        raise NotImplementedError


@dataclass(frozen=True)
class NoCorpus(Corpus):
    """Plain DQN: nothing to pretrain on; the encoder starts from random weights."""

    @property
    def pretrains(self) -> bool:
        return False

    def check_offered(self, plugin: EnvPlugin) -> None:
        pass


@dataclass(frozen=True)
class EnvObservations(Corpus):
    """What the env itself shows without rewards, under `name`: random-policy observations, or
    for a camera game, its training images of some classes (EnvPlugin.observations)."""

    def observations(self, plugin: EnvPlugin, seed: int) -> np.ndarray:
        return plugin.observations(self.name, self.samples, seed)

    def fingerprint(self, plugin: EnvPlugin) -> dict:
        return plugin.env_fingerprint()

    def stride(self, plugin: EnvPlugin) -> int | None:
        return plugin.observations_stride(self.name)

    def source(self, plugin: EnvPlugin) -> str:
        return plugin.observations_source(self.name)


@dataclass(frozen=True)
class Mnist(Corpus):
    """MNIST's training digits (an unrelated domain), resized to the env's square images, grey -> RGB."""

    file: str | None = None  # None: mnist.npz in the data cache (daqn.data.mnist)

    def check_offered(self, plugin: EnvPlugin) -> None:
        super().check_offered(plugin)
        mnist.load_digits(mnist.location(self.file))  # a corrupt or foreign file is refused now, not mid-run

    def observations(self, plugin: EnvPlugin, seed: int) -> np.ndarray:
        digits = subset(mnist.load_digits(mnist.location(self.file)), self.samples, seed)
        return mnist.as_rgb_images(digits, plugin.env.image_size)

    def fingerprint(self, plugin: EnvPlugin) -> dict:
        return {"mnist_sha256": mnist.digest(mnist.location(self.file))}

    def source(self, plugin: EnvPlugin) -> str:
        return str(mnist.location(self.file))
