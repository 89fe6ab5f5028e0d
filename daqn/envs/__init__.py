"""Environment factory: one gymnasium id per paper experiment, built from the env config."""

import functools

import gymnasium as gym
from omegaconf import DictConfig, OmegaConf

from daqn.data import images
from daqn.errors import ConfigError

gym.register(id="daqn/CartPole-v1", entry_point="daqn.envs.cartpole:PaperCartPole", max_episode_steps=300)
gym.register(id="daqn/RockPaperScissors-v0", entry_point="daqn.envs.rps:RockPaperScissorsEnv")

ENVS = ("cartpole", "rps")


@functools.lru_cache(maxsize=4)
def _image_set(images_yaml: str, size: int) -> images.ImageSet:
    return images.load(OmegaConf.create(images_yaml), size)


def image_set(env_cfg: DictConfig) -> images.ImageSet:
    """The env's image set (loaded once per process and config)."""
    return _image_set(OmegaConf.to_yaml(env_cfg.images, resolve=True), env_cfg.image_size)


def _kwargs(env_cfg: DictConfig) -> dict:
    if env_cfg.name == "cartpole":
        return {"angle_limit_deg": env_cfg.angle_limit_deg, "max_episode_steps": env_cfg.max_episode_steps}
    if env_cfg.name == "rps":
        # Opponents show hands from the training split only; background images are not opponents.
        hand_images, hand_labels = image_set(env_cfg).split("train", images.HANDS)
        return {"images": hand_images, "labels": hand_labels}
    raise ConfigError(f"env={env_cfg.name} has no environment builder; valid: {', '.join(ENVS)}")


def make(env_cfg: DictConfig) -> gym.Env:
    return gym.make(env_cfg.id, **_kwargs(env_cfg))


def make_vec(env_cfg: DictConfig, num_envs: int) -> gym.vector.VectorEnv:
    return gym.make_vec(env_cfg.id, num_envs=num_envs, vectorization_mode="sync", **_kwargs(env_cfg))
