"""Environment factory: one gymnasium id per paper experiment, built from the env config."""

import gymnasium as gym
from omegaconf import DictConfig

from daqn.errors import ConfigError

gym.register(id="daqn/CartPole-v1", entry_point="daqn.envs.cartpole:PaperCartPole", max_episode_steps=300)


def _kwargs(env_cfg: DictConfig) -> dict:
    if env_cfg.name == "cartpole":
        return {"angle_limit_deg": env_cfg.angle_limit_deg, "max_episode_steps": env_cfg.max_episode_steps}
    raise ConfigError(f"env={env_cfg.name} has no environment builder; valid: cartpole")


def make(env_cfg: DictConfig) -> gym.Env:
    return gym.make(env_cfg.id, **_kwargs(env_cfg))


def make_vec(env_cfg: DictConfig, num_envs: int) -> gym.vector.VectorEnv:
    return gym.make_vec(env_cfg.id, num_envs=num_envs, vectorization_mode="sync", **_kwargs(env_cfg))
