import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from daqn import envs
from tests.conftest import make_cfg


def test_paper_cartpole_passes_gymnasium_checker():
    check_env(envs.plugin(make_cfg().env).make().unwrapped, skip_render_check=True)


def test_pole_limit_is_configurable_and_defaults_to_twelve_degrees():
    def terminates_at(angle_deg, limit):
        env = envs.plugin(make_cfg(f"env.angle_limit_deg={limit}").env).make()
        env.reset(seed=0)
        env.unwrapped.state = np.array([0.0, 0.0, math.radians(angle_deg), 0.0])
        return env.step(0)[2]

    assert not terminates_at(13.5, 15)   # past gym's 12 deg, inside the paper's wording of 15 deg
    assert terminates_at(16.0, 15)
    assert terminates_at(13.5, 12)
    assert envs.plugin(make_cfg().env).make().unwrapped.theta_threshold_radians == pytest.approx(math.radians(12))


def test_episodes_are_truncated_at_max_episode_steps():
    env = envs.plugin(make_cfg("env.max_episode_steps=7").env).make()
    env.reset(seed=0)
    env.unwrapped.theta_threshold_radians = math.pi  # never fails: only the time limit ends it
    env.unwrapped.x_threshold = 1e9
    ends = [env.step(0)[2:4] for _ in range(7)]
    assert ends[-1] == (False, True) and all(e == (False, False) for e in ends[:-1])
    assert isinstance(envs.plugin(make_cfg().env).make_vec(2), gym.vector.VectorEnv)
