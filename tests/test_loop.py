import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import TimeLimit
from omegaconf import OmegaConf

from daqn.dqn import learner, loop
from daqn.nets import QNetwork
from tests.conftest import make_cfg


class Corridor(gym.Env):
    """Observation = step count; terminates at `terminate_at` (None: never, only time limits end it)."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (4,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, terminate_at=None):
        self.terminate_at, self.t = terminate_at, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(4, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.full(4, self.t, np.float32), 1.0, self.t == self.terminate_at, False, {}


def agent(**changes):
    return OmegaConf.merge(make_cfg("pretrain=none").agent, changes)


def make_state(env, agent_cfg):
    cfg = make_cfg("pretrain=none")
    return loop.init_state(QNetwork(cfg.env.network, env.observation_space.shape, env.action_space.n), env, agent_cfg, seed=0)


def train(state, env, agent_cfg, steps, log_every=None):
    logged = []
    loop.train(state, env, agent_cfg, steps, evaluate=lambda q: {"eval/x": 0.0},
               log_metrics=lambda m, s: logged.append((s, m)), eval_every=steps, log_every=log_every or steps, seed=0)
    return logged


def run(env, agent_cfg, steps, log_every=None):
    state = make_state(env, agent_cfg)
    return state, train(state, env, agent_cfg, steps, log_every)


@pytest.mark.parametrize("warmup", [0, 5, 12])
def test_training_starts_only_after_warmup_step(warmup):
    env = TimeLimit(Corridor(), 50)
    assert run(env, agent(warmup=warmup), steps=warmup + 1)[0].updates == 0  # step == warmup: no update
    assert run(env, agent(warmup=warmup), steps=warmup + 2)[0].updates == 1  # step == warmup + 1: first one


def test_train_interval_counts_steps_past_warmup():
    state, _ = run(TimeLimit(Corridor(), 50), agent(warmup=3, train_interval=4), steps=30)
    assert state.updates == sum(1 for t in range(30) if t > 3 and t % 4 == 0)


def test_hard_target_update_every_n_steps(monkeypatch):
    env, cfg = TimeLimit(Corridor(), 50), agent(target_update=7, warmup=2)
    state, copied_at = make_state(env, cfg), []
    original = learner.hard_update
    monkeypatch.setattr(learner, "hard_update", lambda t, o: (copied_at.append(state.step), original(t, o)))
    train(state, env, cfg, steps=30)
    assert copied_at == [0, 7, 14, 21, 28]


def test_soft_target_update_follows_every_gradient_step(monkeypatch):
    taus = []
    monkeypatch.setattr(learner, "soft_update", lambda t, o, tau: taus.append(tau))
    state, _ = run(TimeLimit(Corridor(), 50), agent(target_update=0.05, warmup=2), steps=20)
    assert taus == [0.05] * state.updates and state.updates == 17


def test_time_limit_end_is_not_terminal_but_true_termination_is():
    truncating, _ = run(TimeLimit(Corridor(), 3), agent(warmup=100), steps=9)
    assert truncating.episodes == 3
    assert truncating.replay.terminal[:9].tolist() == [0.0] * 9
    terminating, _ = run(TimeLimit(Corridor(terminate_at=3), 50), agent(warmup=100), steps=9)
    assert terminating.replay.terminal[:9].tolist() == [0, 0, 1] * 3
    # next_obs of the last transition of an episode is its final observation, not the reset one
    assert terminating.replay.next_obs[2].tolist() == [3.0] * 4


def test_episode_rewards_and_training_metrics_are_logged_per_window():
    _, logged = run(TimeLimit(Corridor(), 3), agent(warmup=2), steps=12, log_every=6)
    episode_rewards = [(s, m["train/episode_reward"]) for s, m in logged if "train/episode_reward" in m]
    assert episode_rewards == [(6, 3.0), (12, 3.0)]  # two 3-step episodes end in each 6-step window
    final = [m for s, m in logged if s == 12 and "train/loss" in m][0]
    assert {"train/loss", "train/mean_q", "train/exploration", "perf/steps_per_sec"} <= set(final)
    assert [s for s, m in logged if "eval/x" in m] == [0, 12]
