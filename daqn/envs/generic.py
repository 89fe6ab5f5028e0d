"""Any registered gymnasium env with discrete actions (`env=gym env.id=...`): what its spaces say decides the network.

A 1-D `Box` of observations (vectors) gets the dense encoder `env.vector_network`, its input scaled by the space's
bounds where they are finite; a 3-D `Box` (height x width x channels: images) gets the convolutional encoder
`env.image_network`, after gymnasium's own wrappers for the settings in `env.image` (`ResizeObservation`,
`GrayscaleObservation`, `FrameStackObservation`), uint8 pixels scaled to [0, 1]. Anything else (continuous actions,
`Dict`, `Tuple`, `MultiDiscrete`, a 2-D `Box`) is one error line before any work. `env.kwargs` go to `gym.make`;
`env.wrappers` (Hydra `_target_`s with their arguments) wrap the env, in order, before the image settings.
A researcher's own env is `env.id=my_module:MyEnv-v0`: gymnasium imports the module, which registers the id.
"""

import functools
import re
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from omegaconf import DictConfig, OmegaConf

from daqn.envs.plugin import EnvPlugin
from daqn.errors import ConfigError, positive_int, shown

SUPPORTED = "a Discrete action space and a Box of observations: 1-D (vectors) or height x width x channels (images)"
# gymnasium's ids whose dynamics DAQN also steps as one numpy array (daqn.envs.cartpole.PaperCartPoleVector: gymnasium's
# CartPole equations at its 12-degree limit, each env with SyncVectorEnv's own seeding), with their time limits
ARRAY_ENVS = {"CartPole-v1": 500, "CartPole-v0": 200}


class StackedOnChannels(gym.ObservationWrapper):
    """FrameStackObservation's (k, H, W, C) as one picture of k*C channels, (H, W, k*C): what the encoder reads."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        space = env.observation_space
        assert isinstance(space, spaces.Box) and len(space.shape) == 4
        self.observation_space = spaces.Box(self.observation(space.low), self.observation(space.high), dtype=space.dtype)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        k, h, w, c = observation.shape
        return np.ascontiguousarray(np.moveaxis(observation, 0, 2).reshape(h, w, k * c))


class Gym(EnvPlugin):
    def gym_kwargs(self) -> dict:
        kwargs = dict(OmegaConf.to_container(self.env.kwargs, resolve=True) or {})  # type: ignore[arg-type]
        if self.env.max_episode_steps is not None:
            kwargs["max_episode_steps"] = int(self.env.max_episode_steps)
        return kwargs

    def wrappers(self) -> list[Callable[[gym.Env], gym.Wrapper]]:
        """`env.wrappers`, then the image settings' gymnasium wrappers, in the order they apply."""
        import hydra

        chain: list[Callable[[gym.Env], gym.Wrapper]] = []
        for k, spec in enumerate(self.env.wrappers or []):
            target = spec.get("_target_") if isinstance(spec, DictConfig) else None
            try:
                cls = hydra.utils.get_class(str(target))
            except Exception as error:  # hydra raises ImportError or ValueError, wrapped
                raise ConfigError(f"env.wrappers[{k}]._target_={shown(target)} is not a class ({error})") from None
            if not (isinstance(cls, type) and issubclass(cls, gym.Wrapper)):
                raise ConfigError(f"env.wrappers[{k}]._target_={shown(target)} is not a gymnasium wrapper class")
            arguments = {str(key): value for key, value in spec.items() if key != "_target_"}
            arguments = OmegaConf.to_container(OmegaConf.create(arguments), resolve=True)  # type: ignore[assignment]
            chain.append(functools.partial(cls, **arguments))
        image = self.env.image
        if image.size is not None:
            height, width = image.size if OmegaConf.is_list(image.size) else (image.size, image.size)
            chain.append(functools.partial(gym.wrappers.ResizeObservation, shape=(int(height), int(width))))
        if image.grayscale:
            chain.append(functools.partial(gym.wrappers.GrayscaleObservation, keep_dim=True))
        if positive_int(image.frame_stack, "env.image.frame_stack") > 1:
            chain += [functools.partial(gym.wrappers.FrameStackObservation, stack_size=int(image.frame_stack)), StackedOnChannels]
        return chain

    def _wrapped(self, env: gym.Env) -> gym.Env:
        for wrap in self.wrappers():
            env = wrap(env)
        return env

    def _made(self, **extra) -> gym.Env:
        """gym.make with the config's arguments; one it refuses names the argument."""
        try:
            env = gym.make(self.env.id, **self.gym_kwargs(), **extra)
        except TypeError as error:
            key = re.search(r"argument '(\w+)'", str(error))
            named = f"env.kwargs.{key.group(1)}" if key else f"env.kwargs={dict(self.env.kwargs)}"
            raise ConfigError(f"{named}: gym.make({self.env.id}) refuses it ({error})") from None
        return self._wrapped(env)

    def make(self) -> gym.Env:
        return self._made()

    def make_vec(self, num_envs: int) -> gym.vector.VectorEnv:
        return self._vector(num_envs)

    def make_test_vec(self, num_envs: int) -> gym.vector.VectorEnv:
        return self._vector(num_envs, first_episodes_only=True)

    def _vector(self, num_envs: int, first_episodes_only: bool = False) -> gym.vector.VectorEnv:
        """gymnasium's SyncVectorEnv of the env; for an env DAQN steps as one array (ARRAY_ENVS) with nothing
        wrapping it, that array env, which returns what the SyncVectorEnv would, float for float, several times faster."""
        limit, wrappers = ARRAY_ENVS.get(self.env.id), self.wrappers()
        if limit is not None and not self.env.kwargs and not wrappers:
            steps = int(self.env.max_episode_steps or limit)
            return gym.make_vec(
                "daqn/CartPole300-v1",
                num_envs=num_envs,
                vectorization_mode="vector_entry_point",
                angle_limit_deg=12.0,
                max_episode_steps=steps,
                first_episodes_only=first_episodes_only,
            )
        return gym.make_vec(self.env.id, num_envs=num_envs, vectorization_mode="sync", wrappers=wrappers, **self.gym_kwargs())

    def film_env(self) -> gym.Env:
        return self._made(render_mode="rgb_array")

    def can_film(self) -> bool:
        env = gym.make(self.env.id, **self.gym_kwargs())
        try:
            return "rgb_array" in env.metadata.get("render_modes", [])
        finally:
            env.close()

    def settle(self) -> None:
        """The network this env's spaces call for, written into `env.network` before anything reads or logs it."""
        env = self.make()
        try:
            observations, actions = env.observation_space, env.action_space
        finally:
            env.close()
        if not isinstance(actions, spaces.Discrete):
            raise ConfigError(f"env.id={self.env.id} has actions {actions}; DAQN needs {SUPPORTED} (DQN picks one action)")
        if not (isinstance(observations, spaces.Box) and len(observations.shape) in (1, 3)):
            raise ConfigError(
                f"env.id={self.env.id} observes {observations}; DAQN takes {SUPPORTED}, or add env.wrappers "
                "that make one (e.g. gymnasium.wrappers.FlattenObservation)"
            )
        image = len(observations.shape) == 3
        chosen = OmegaConf.to_container(self.env.image_network if image else self.env.vector_network, resolve=True)
        self.env.network = OmegaConf.create(chosen | {"input_scale": input_scale(observations)})  # type: ignore[operator]


def input_scale(space: spaces.Box) -> float:
    """What the encoder multiplies its input by: uint8 pixels to [0, 1]; else the inverse of the largest finite bound,
    so that every coordinate lies in [-1, 1] (1 where a bound is infinite: the observations are fed as they are)."""
    if space.dtype == np.uint8:
        return 1 / 255
    bounds = np.abs(np.concatenate([space.low.ravel(), space.high.ravel()]))
    if not np.all(np.isfinite(bounds)) or bounds.max() == 0:
        return 1.0
    return float(1 / bounds.max())
