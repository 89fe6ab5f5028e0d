"""CartPole with a configurable failure angle: 12 deg as gym's code (which the paper ran) has it,
15 deg as the paper's text (gym's web page of the time) says. Its plug-in keeps every default
(random-policy observations to pretrain on, greedy episodes to test) but runs many envs as one
numpy array instead of one Python env each: the 100 test episodes of an evaluation cost 30% of
a paper-protocol job as Python envs."""

import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.classic_control.cartpole import CartPoleEnv, CartPoleVectorEnv
from gymnasium.utils import seeding
from gymnasium.vector.utils import batch_space

from daqn.envs.plugin import EnvPlugin


def _failure_angle(angle_limit_deg: float) -> float:
    return angle_limit_deg * 2 * math.pi / 360  # gymnasium's expression, so 12 deg is its threshold exactly


def _observation_space(angle_limit_deg: float, x_threshold: float) -> spaces.Box:
    # Twice the limits, as gymnasium does, so the failing observation stays in bounds.
    high = np.array([x_threshold * 2, np.inf, _failure_angle(angle_limit_deg) * 2, np.inf], dtype=np.float32)
    return spaces.Box(-high, high, dtype=np.float32)


class PaperCartPole(CartPoleEnv):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}  # noqa: RUF012  (gymnasium: per instance)

    def __init__(self, angle_limit_deg: float = 12.0, render_mode: str | None = None):
        super().__init__(render_mode=render_mode)
        self.theta_threshold_radians = _failure_angle(angle_limit_deg)
        self.observation_space = _observation_space(angle_limit_deg, self.x_threshold)

    def render(self) -> np.ndarray:
        """The cart and pole as gymnasium draws them (600x400, its geometry and colours), drawn with OpenCV:
        gymnasium's own render needs pygame, which nothing else here does."""
        import cv2

        assert self.state is not None, "reset first"
        x, _, theta, _ = (float(v) for v in self.state)
        width, height, cart_y = 600, 400, 300  # the cart's top, from the top of the picture
        scale = width / (2 * self.x_threshold)
        picture = np.full((height, width, 3), 255, np.uint8)
        cart_x = int(x * scale + width / 2)
        cv2.line(picture, (0, cart_y + 15), (width, cart_y + 15), (0, 0, 0), 1)
        cv2.rectangle(picture, (cart_x - 25, cart_y), (cart_x + 25, cart_y + 30), (0, 0, 0), -1)
        tip = (int(cart_x + scale * 2 * self.length * math.sin(theta)), int(cart_y - scale * 2 * self.length * math.cos(theta)))
        cv2.line(picture, (cart_x, cart_y), tip, (202, 152, 101), 10)
        cv2.circle(picture, (cart_x, cart_y), 5, (129, 132, 203), -1)
        return picture


class PaperCartPoleVector(CartPoleVectorEnv):
    """`num_envs` PaperCartPoles with their time limit, stepped together: what a SyncVectorEnv of
    them returns, float for float (gymnasium's vector CartPole computes the single env's numpy
    expressions on arrays), because each env keeps its own generator, seeded as SyncVectorEnv
    seeds its envs, for its first and every later start state (gymnasium's shares one)."""

    def __init__(
        self,
        num_envs: int = 1,
        angle_limit_deg: float = 12.0,
        max_episode_steps: int = 300,
        render_mode=None,
        first_episodes_only: bool = False,
    ):
        """`first_episodes_only` (test episodes, daqn.evaluate): an env that ends starts again from the shared
        generator, as gymnasium's vector CartPole does, not from its own: its first episode is SyncVectorEnv's,
        its later ones are not, and the per-env draws (most of an evaluation's time) are saved."""
        super().__init__(num_envs=num_envs, max_episode_steps=max_episode_steps, render_mode=render_mode)
        self.first_episodes_only = first_episodes_only
        self.theta_threshold_radians = _failure_angle(angle_limit_deg)
        self.single_observation_space = _observation_space(angle_limit_deg, self.x_threshold)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.generators: list[np.random.Generator] = []  # one per env, made by reset (the parent asserts a reset first)

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        if options:
            raise ValueError(f"{type(self).__name__} takes no reset options (got {options!r})")
        seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else seed or [None] * self.num_envs
        if len(seeds) != self.num_envs:
            raise ValueError(f"{len(seeds)} seeds for {self.num_envs} envs")
        self.generators = [seeding.np_random(s)[0] for s in seeds]
        state = np.stack([self._start_state(i) for i in range(self.num_envs)], axis=1)
        self.state = state  # type: ignore[assignment]  # gymnasium annotates it None
        self.steps = np.zeros(self.num_envs, dtype=np.int32)
        self.prev_done = np.zeros(self.num_envs, dtype=np.bool_)
        return state.T.astype(np.float32), {}

    def step(self, action):
        restarting = np.flatnonzero(self.prev_done) if not self.first_episodes_only else np.empty(0, dtype=np.intp)
        obs, reward, terminated, truncated, info = super().step(action)
        state = self.state
        assert state is not None, "reset first"  # the parent's step asserts it too
        # The parent restarted these envs from its shared generator; each starts from its own instead.
        for i in restarting:
            state[:, i] = self._start_state(int(i))
        obs[restarting] = state[:, restarting].T.astype(np.float32)
        return obs, reward.astype(np.float64), terminated, truncated, info  # float64 as SyncVectorEnv's

    def _start_state(self, i: int) -> np.ndarray:
        return self.generators[i].uniform(low=self.low, high=self.high, size=(4,))


class CartPole(EnvPlugin):
    protocol_id = "daqn/CartPole300-v1"

    def make_vec(self, num_envs: int) -> gym.vector.VectorEnv:
        return gym.make_vec(self.env.id, num_envs=num_envs, vectorization_mode="vector_entry_point", **self.gym_kwargs())

    def make_test_vec(self, num_envs: int) -> gym.vector.VectorEnv:
        return gym.make_vec(
            self.env.id, num_envs=num_envs, vectorization_mode="vector_entry_point", first_episodes_only=True, **self.gym_kwargs()
        )

    def gym_kwargs(self) -> dict:
        return {"angle_limit_deg": self.env.angle_limit_deg, "max_episode_steps": self.env.max_episode_steps}

    def action_names(self, env) -> list[str]:
        return ["push left", "push right"]
