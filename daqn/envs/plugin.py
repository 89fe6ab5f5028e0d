"""What DAQN asks of an environment, and the answers that fit most gymnasium envs.

An environment is one module in daqn/envs/ that subclasses EnvPlugin, overriding what differs,
plus conf/env/<name>.yaml, whose `env.plugin` names the class ("module:Class") and which holds
the env's protocol and network. The defaults fit an episodic env whose pretraining corpus
(`pretrain=all`) is random-policy observations and whose test is greedy episodes.
"""

from pathlib import Path

import gymnasium as gym
import numpy as np
from omegaconf import DictConfig

from daqn.data.rollouts import random_policy_observations
from daqn.errors import ConfigError, positive_int
from daqn.evaluate import Evaluator, GreedyEpisodes, episode_seeds
from daqn.tracking import datasets


class EnvPlugin:
    def __init__(self, env: DictConfig):
        self.env = env  # the `env` section of the config

    def gym_kwargs(self) -> dict:
        """Keyword arguments of `gym.make(env.id, ...)` that the config chooses."""
        return {}

    def make(self) -> gym.Env:
        return gym.make(self.env.id, **self.gym_kwargs())

    def make_vec(self, num_envs: int) -> gym.vector.VectorEnv:
        return gym.make_vec(self.env.id, num_envs=num_envs, vectorization_mode="sync", **self.gym_kwargs())

    def frame_stack(self) -> int:
        """How many frames an observation stacks on its last axis (0: none): the replay stores frames once."""
        return 0

    def check(self, cfg: DictConfig) -> None:
        """Refuse, before any work, a config this env cannot run (the whole config is given)."""
        valid = ["none", *self.env.corpora]
        if cfg.pretrain.corpus not in valid:
            raise ConfigError(f"pretrain={cfg.pretrain.corpus} makes no sense for env={self.env.name}; valid: {', '.join(valid)}")
        if cfg.pretrain.corpus != "none":
            positive_int(cfg.pretrain.samples, "pretrain.samples")
        positive_int(cfg.eval.every, "eval.every")
        self.check_evaluation(cfg.eval)

    def check_evaluation(self, evaluation: DictConfig) -> None:
        """The `eval` settings this env's evaluator reads."""
        positive_int(evaluation.episodes, "eval.episodes")

    def corpus(self, pretrain: DictConfig, seed: int) -> np.ndarray:
        """The observations `pretrain.corpus` names, shaped like the env's (at most `pretrain.samples`)."""
        vec = self.make_vec(self.env.collect_envs)
        try:
            return random_policy_observations(vec, pretrain.samples, seed)
        finally:
            vec.close()

    def corpus_fingerprint(self, pretrain: DictConfig) -> dict:
        """What the corpus is read from beyond the config (files, generator versions), for the AE reuse key.
        Observations of the env itself need none: its code and config say it all."""
        return {}

    def env_fingerprint(self) -> dict:
        """What the env itself reads beyond the config (an image set's files or generator version)."""
        return {}

    def data_fingerprint(self, pretrain: DictConfig) -> dict:
        """Everything a run reads beyond its config, part of its identity (daqn.resume): the env's
        own data and, when it pretrains, its corpus's (`corpus`, which its protocol leaves out)."""
        corpus = {"corpus": self.corpus_fingerprint(pretrain)} if pretrain.corpus != "none" else {}
        return {"env": self.env_fingerprint()} | corpus

    def action_names(self, env: gym.Env) -> list[str]:
        """What each action means (a logged model's metadata), by the env's own names where it has them."""
        meanings = getattr(env.unwrapped, "get_action_meanings", None)
        return list(meanings()) if meanings else [str(a) for a in range(env.action_space.n)]  # type: ignore[attr-defined]

    def corpus_source(self, pretrain: DictConfig) -> str:
        """Where `pretrain.corpus` comes from: a path, or how it is made (its MLflow data set's source)."""
        return f"random-policy steps of {self.env.id}"

    def data_sets(self) -> list[datasets.Record]:
        """The env's own data (an image set), recorded as inputs of its DQN runs."""
        return []

    def reconstruction_inputs(self, corpus: np.ndarray) -> np.ndarray | None:
        """Observations whose reconstructions the auto-encoder run shows as an image grid (images only)."""
        return corpus[:8] if corpus.ndim == 4 else None

    def evaluator(self, cfg: DictConfig) -> Evaluator:
        seeds = episode_seeds(cfg.seed, cfg.eval.episodes, cfg.eval.seed_offset)
        return GreedyEpisodes(self.make_vec, seeds)

    def artifacts(self, out: Path) -> list[Path]:
        """Files that show what the agent sees (written to `out`), logged with the DQN run."""
        return []
