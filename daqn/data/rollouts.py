"""Observations of a random-policy agent: pretraining data that needs no reward."""

import numpy as np
from omegaconf import DictConfig

from daqn import envs


def random_policy_observations(env_cfg: DictConfig, samples: int, seed: int) -> np.ndarray:
    """`samples` observations from `env.collect_envs` vector envs acting uniformly at random."""
    vec = envs.make_vec(env_cfg, env_cfg.collect_envs)
    vec.action_space.seed(seed)
    obs, _ = vec.reset(seed=seed)
    chunks, total = [obs], len(obs)
    while total < samples:
        obs, *_ = vec.step(vec.action_space.sample())
        chunks.append(obs)
        total += len(obs)
    vec.close()
    return np.concatenate(chunks)[:samples]
