"""Observations of a random-policy agent: pretraining data that needs no reward."""

import gymnasium as gym
import numpy as np

from daqn.terminal import Progress


def random_policy_observations(vec: gym.vector.VectorEnv, samples: int, seed: int) -> np.ndarray:
    """`samples` observations from the envs of `vec` acting uniformly at random (seeded)."""
    vec.action_space.seed(seed)
    obs, _ = vec.reset(seed=seed)
    chunks, total = [obs], len(obs)
    with Progress(samples, "random-policy corpus", "observations", start=min(total, samples)) as progress:
        while total < samples:
            obs, *_ = vec.step(vec.action_space.sample())
            chunks.append(obs)
            total += len(obs)
            progress.advance(min(len(obs), samples - progress.done))
    return np.concatenate(chunks)[:samples]
