"""CartPole with a configurable failure angle: 12 deg as gym's code (which the paper ran) has it,
15 deg as the paper's text (gym's web page of the time) says. Its plug-in keeps every default:
random-policy observations to pretrain on, greedy episodes to test."""

import math

import numpy as np
from gymnasium import spaces
from gymnasium.envs.classic_control.cartpole import CartPoleEnv

from daqn.envs.plugin import EnvPlugin


class PaperCartPole(CartPoleEnv):
    def __init__(self, angle_limit_deg: float = 12.0, render_mode: str | None = None):
        super().__init__(render_mode=render_mode)
        self.theta_threshold_radians = angle_limit_deg * 2 * math.pi / 360
        # Twice the limit, as gymnasium does, so the failing observation stays in bounds.
        high = np.array(
            [self.x_threshold * 2, np.inf, self.theta_threshold_radians * 2, np.inf],
            dtype=np.float32,
        )
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)


class CartPole(EnvPlugin):
    def gym_kwargs(self) -> dict:
        return {"angle_limit_deg": self.env.angle_limit_deg, "max_episode_steps": self.env.max_episode_steps}

    def action_names(self, env) -> list[str]:
        return ["push left", "push right"]
