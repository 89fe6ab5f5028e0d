"""A researcher's own envs, as a package of theirs would hold them: importing it registers them with gymnasium, so
`env=gym env.id=tests.my_envs:Maze-v0` finds them (gymnasium imports the module before it looks the id up)."""

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class Maze(gym.Env):
    """A corridor of `length` cells: walk right to the exit (+1), each step costs 0.01; the agent sees its cell."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012  (gymnasium's convention)

    def __init__(self, length: int = 8, render_mode=None):
        self.length, self.render_mode = length, render_mode
        self.observation_space = spaces.Box(0.0, float(length), (2,), np.float32)
        self.action_space = spaces.Discrete(2)
        self.cell = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.cell = int(self.np_random.integers(0, self.length // 2))
        return self._seen(), {}

    def _seen(self):
        return np.array([self.cell, self.length - self.cell], np.float32)

    def step(self, action):
        self.cell = int(np.clip(self.cell + (1 if action == 1 else -1), 0, self.length))
        done = self.cell == self.length
        return self._seen(), 1.0 if done else -0.01, done, False, {}

    def render(self):
        picture = np.full((16, 16 * (self.length + 1), 3), 240, np.uint8)
        picture[:, 16 * self.cell : 16 * (self.cell + 1)] = (200, 60, 60)
        return picture


class Pixels(Maze):
    """The same corridor seen as a 48x48 colour picture (uint8): the convolutional encoder's case."""

    def __init__(self, length: int = 8, render_mode=None):
        super().__init__(length, render_mode)
        self.observation_space = spaces.Box(0, 255, (48, 48, 3), np.uint8)

    def _seen(self):
        picture = np.zeros((48, 48, 3), np.uint8)
        picture[:, : 48 * self.cell // self.length] = 255
        return picture


class Rooms(Maze):
    """The corridor seen as a dict of named parts: a space DAQN does not take without a wrapper that flattens it."""

    def __init__(self, length: int = 8, render_mode=None):
        super().__init__(length, render_mode)
        self.observation_space = spaces.Dict({"cell": spaces.Box(0.0, float(length), (2,), np.float32)})

    def _seen(self):
        return {"cell": super()._seen()}


gym.register("Maze-v0", entry_point=Maze, max_episode_steps=50)
gym.register("Pixels-v0", entry_point=Pixels, max_episode_steps=50)
gym.register("Rooms-v0", entry_point=Rooms, max_episode_steps=50)
