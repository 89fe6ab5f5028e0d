"""MinAtar (Young & Tian 2019): five Atari-like games on a 10x10 grid, one binary channel per kind of object.

`gym.make("daqn/MinAtar-Breakout-v0")` is the game as the MinAtar paper runs it: the `minatar` package's
own `Environment` (sticky actions with probability 0.1, difficulty ramping, all 6 actions; the
minimal set with `minimal_action_set=True`), observations (10, 10, channels) uint8 0/1, channels last
as every DAQN image. Its randomness is gymnasium's: `reset(seed=...)` seeds `np_random`, and the game
draws from that same generator, so a checkpoint of `env.unwrapped.np_random` resumes the game's
randomness too. The plug-in pretrains on random-policy observations (`pretrain=all`) and tests greedy
episodes scored by MinAtar's reward.
"""

import colorsys
from typing import Literal

import gymnasium as gym
import numpy as np
from minatar import Environment
from omegaconf import DictConfig

from daqn.envs import MINATAR_GAMES as GAMES
from daqn.envs.plugin import EnvPlugin
from daqn.errors import ConfigError

# MinAtar's own action meanings (minatar/environment.py: 'n', 'l', 'u', 'r', 'd', 'f')
ACTIONS = ("NOOP", "LEFT", "UP", "RIGHT", "DOWN", "FIRE")


class MinAtarGame(gym.Env):
    """One MinAtar game; observations (10, 10, channels) uint8. `sticky_action_prob` and `difficulty_ramping`
    are MinAtar's own (defaults as its paper); `minimal_action_set` keeps only the actions that do something."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012  (gymnasium: per instance)

    def __init__(
        self,
        game: str,
        sticky_action_prob: float = 0.1,
        difficulty_ramping: bool = True,
        minimal_action_set: bool = False,
        render_mode: Literal["rgb_array"] | None = None,
    ):
        if game not in GAMES:
            raise ValueError(f"game={game!r}; valid: {', '.join(GAMES)}")
        self.game = Environment(game, sticky_action_prob=sticky_action_prob, difficulty_ramping=difficulty_ramping)
        self.actions = self.game.minimal_action_set() if minimal_action_set else list(range(self.game.num_actions()))
        self.action_space = gym.spaces.Discrete(len(self.actions))
        self.observation_space = gym.spaces.Box(0, 1, self.game.state_shape(), np.uint8)
        self.render_mode = render_mode
        self.np_random = np.random.default_rng()  # unseeded until the first seeded reset, as gymnasium's own

    @property
    def np_random(self) -> np.random.Generator:
        return self._np_random  # type: ignore[return-value]

    @np_random.setter
    def np_random(self, generator: np.random.Generator) -> None:
        """The game's draws (sticky actions, spawns) come from this generator's bit stream: MinAtar calls
        the legacy RandomState API, which a RandomState over the same bit generator provides."""
        self._np_random = generator
        self.game.random = self.game.env.random = np.random.RandomState(generator.bit_generator)

    def get_action_meanings(self) -> list[str]:
        return [ACTIONS[a] for a in self.actions]

    def _observation(self) -> np.ndarray:
        return self.game.state().astype(np.uint8)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.np_random = self.np_random  # rebinds the game's draws to the freshly seeded generator
        self.game.reset()
        # A sticky action never carries over from the previous episode: 1.0.15 keeps it, MinAtar's later
        # code resets it (its tests/test_sticky_reset.py)
        self.game.last_action = 0
        return self._observation(), {}

    def step(self, action):
        reward, terminated = self.game.act(self.actions[int(action)])
        return self._observation(), float(reward), bool(terminated), False, {}

    def render(self):
        """The grid in colour, one hue per channel (the first channel set wins), black where none is; 16x16 pixels a cell."""
        state = self.game.state()
        channels = state.shape[-1]
        palette = np.array([(0, 0, 0)] + [colorsys.hsv_to_rgb(i / channels, 0.7, 1.0) for i in range(channels)]) * 255
        cells = np.where(state.any(-1), state.argmax(-1) + 1, 0)
        return np.kron(palette.astype(np.uint8)[cells], np.ones((16, 16, 1), np.uint8))


class MinAtar(EnvPlugin):
    def check_settings(self, evaluation: DictConfig) -> None:
        if self.env.game not in GAMES:
            raise ConfigError(f"env.game={self.env.game!r}; valid: {', '.join(GAMES)}")
        super().check_settings(evaluation)

    def gym_kwargs(self) -> dict:
        return {
            "sticky_action_prob": self.env.sticky_action_prob,
            "difficulty_ramping": self.env.difficulty_ramping,
            "minimal_action_set": self.env.minimal_action_set,
            "max_episode_steps": self.env.max_episode_steps,
        }

    def observations_source(self, corpus: str) -> str:
        return f"random-policy steps of {self.env.id} (MinAtar {self.env.game})"
