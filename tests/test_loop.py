import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.wrappers import TimeLimit
from omegaconf import OmegaConf

from daqn.dqn import learner, loop
from daqn.dqn import state as dqn_state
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


STANDARD = make_cfg("pretrain=none", "semantics=standard").semantics
KERAS_RL = make_cfg("pretrain=none", "semantics=keras_rl").semantics


def agent(**changes):
    return OmegaConf.merge(make_cfg("pretrain=none").agent, changes)


def make_state(env, agent_cfg, semantics=STANDARD):
    cfg = make_cfg("pretrain=none")
    qnet = QNetwork(cfg.env.network, env.observation_space.shape, env.action_space.n)
    return dqn_state.init_state(qnet, env, agent_cfg, semantics, seed=0)


def alone(state, env, agent_cfg, semantics, schedule, evaluate, log_metrics, seed=0, checkpoint=None):
    """loop.train of one seat, as a job of one seed trains it."""
    loop.train([loop.Seat(state, env, evaluate, log_metrics, seed, checkpoint)], agent_cfg, semantics, schedule)


def train(state, env, agent_cfg, steps, log_every=None, semantics=STANDARD):
    logged = []
    schedule = dqn_state.Schedule(steps, eval_every=steps, log_every=log_every or steps)
    alone(state, env, agent_cfg, semantics, schedule, lambda q: {"eval/x": 0.0}, lambda m, s: logged.append((s, m)))
    return logged


def run(env, agent_cfg, steps, log_every=None, semantics=STANDARD):
    state = make_state(env, agent_cfg, semantics)
    return state, train(state, env, agent_cfg, steps, log_every, semantics)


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
    final = next(m for s, m in logged if s == 12 and "train/loss" in m)
    assert {"train/loss", "train/mean_q", "train/exploration", "perf/steps_per_sec"} <= set(final)
    assert [s for s, m in logged if "eval/x" in m] == [0, 12]


class OneStepGame(gym.Env):
    """Like the RPS game: every step ends the episode (reward 1 for action 0)."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (4,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.ones(4, np.float32), {}

    def step(self, action):
        return np.ones(4, np.float32), float(action == 0), True, False, {}


def test_keras_rl_trains_twice_per_one_step_episode_and_half_its_replay_is_padding():
    steps, warmup = 40, 5
    keras, _ = run(OneStepGame(), agent(warmup=warmup, memory=1000), steps=steps, semantics=KERAS_RL)
    # keras-rl: backward at step k (k > warmup), then the post-episode backward at k + 1
    expected = sum(k > warmup for k in range(steps)) + sum(k + 1 > warmup for k in range(steps))
    assert keras.updates == expected == 2 * steps - 2 * warmup - 1
    assert len(keras.replay) == 2 * steps
    assert keras.replay.padding[: 2 * steps].tolist() == [False, True] * steps
    standard, _ = run(OneStepGame(), agent(warmup=warmup, memory=1000), steps=steps, semantics=STANDARD)
    assert standard.updates == steps - warmup - 1 and not standard.replay.padding.any()


def test_keras_rl_post_episode_update_also_soft_updates_the_target(monkeypatch):
    taus = []
    monkeypatch.setattr(learner, "soft_update", lambda t, o, tau: taus.append(tau))
    state, _ = run(TimeLimit(Corridor(), 5), agent(target_update=0.01, warmup=2), steps=20, semantics=KERAS_RL)
    assert len(taus) == state.updates == sum(k > 2 for k in range(20)) + 4  # four episode ends, one more each


def test_keras_rl_stores_a_time_limit_end_as_terminal():
    state, _ = run(TimeLimit(Corridor(), 3), agent(warmup=100), steps=9, semantics=KERAS_RL)
    real = ~state.replay.padding[: len(state.replay)]
    assert state.replay.terminal[: len(state.replay)][real].tolist() == [0, 0, 1] * 3
    flipped = OmegaConf.merge(KERAS_RL, {"timelimit_terminal": False})
    state, _ = run(TimeLimit(Corridor(), 3), agent(warmup=100), steps=9, semantics=flipped)
    assert not state.replay.terminal.any()


class DropoutNet(torch.nn.Module):
    """Records whether it ran in training mode, per call."""

    def __init__(self):
        super().__init__()
        self.linear, self.modes = torch.nn.Linear(4, 2), []

    def forward(self, x):
        self.modes.append(self.training)
        return self.linear(torch.nn.functional.dropout(x.float(), 0.5, self.training))


def test_acting_and_evaluation_run_in_eval_mode_and_updates_in_train_mode():
    env, cfg = TimeLimit(Corridor(), 50), agent(warmup=3, double_dqn=True)
    net = DropoutNet()
    state = dqn_state.init_state(net, env, cfg, STANDARD, seed=0)
    evaluated_in_training_mode = []

    def evaluate(qnet):
        evaluated_in_training_mode.append(qnet.training)
        return {}

    alone(state, env, cfg, STANDARD, dqn_state.Schedule(6, 6, 6), evaluate=evaluate, log_metrics=lambda m, s: None, seed=0)
    assert evaluated_in_training_mode == [False, False]  # at step 0 and at the end
    # per step: act (eval); from step 4 on also the Double-DQN argmax (eval) and the loss forward (train)
    assert net.modes == [False] * 4 + [False, False, True] * 2
    assert not state.target.training


def test_a_loss_that_stops_being_finite_stops_the_run_and_names_the_step(monkeypatch):
    env = TimeLimit(Corridor(), 50)
    state = make_state(env, agent(warmup=10))
    real_updater = learner.updater

    def blowing_up_at_the_fifth(*args, **kwargs):
        update = real_updater(*args, **kwargs)

        def blows_up_at_the_fifth(batch):
            out = update(batch)
            return out | {"loss": torch.tensor(float("nan"))} if state.updates == 4 else out

        return blows_up_at_the_fifth

    monkeypatch.setattr(learner, "updater", blowing_up_at_the_fifth)
    with pytest.raises(FloatingPointError, match=r"the DQN loss became nan at step 15 \(update 5\)"):
        train(state, env, agent(warmup=10), 40)


def test_a_checkpoint_without_its_replay_resumes_by_refilling_it():
    env, cfg, saved = TimeLimit(Corridor(), 20), agent(warmup=5), []

    def run(state, steps, checkpoint=None):
        alone(state, env, cfg, STANDARD, dqn_state.Schedule(steps, steps, steps, checkpoint_every=30),
              evaluate=lambda q: {"eval/x": 0.0}, log_metrics=lambda m, s: None, seed=0, checkpoint=checkpoint)  # fmt: skip

    state = make_state(env, cfg)
    run(state, 60, checkpoint=lambda s: saved.append((s.state_dict(with_replay=False), len(s.replay))))
    light, stored = saved[0]  # the first checkpoint, at an episode boundary past step 30
    assert light["replay"] is None and stored > 0
    resumed = make_state(env, cfg)
    resumed.load_state_dict(light)
    assert len(resumed.replay) == 0 and resumed.step == light["step"]
    updates = resumed.updates
    run(resumed, light["step"] + 20)  # the first step after resuming refills the replay; training goes on
    assert len(resumed.replay) == 20 and resumed.updates == updates + 19  # one step waits for a second transition


class Lives(Corridor):
    """Episodes of 10 steps, each one life of a game of three (info "game_over" as daqn.envs.atari.EpisodicLife says it)."""

    def __init__(self):
        super().__init__(terminate_at=10)
        self.lives = 3

    def step(self, action):
        obs, reward, terminated, truncated, _ = super().step(action)
        if terminated:
            self.lives = self.lives - 1 or 3
        return obs, reward, terminated, truncated, {"game_over": terminated and self.lives == 3}


def test_checkpoints_wait_for_an_episode_that_ends_the_game():
    env, cfg, saved = Lives(), agent(warmup=5), []
    state = make_state(env, cfg)
    alone(state, env, cfg, STANDARD, dqn_state.Schedule(100, 100, 100, checkpoint_every=15), evaluate=lambda q: {"eval/x": 0.0},
          log_metrics=lambda m, s: None, seed=0, checkpoint=lambda s: saved.append(s.step))  # fmt: skip
    assert saved == [30, 60, 90, 100]  # not at 20, 40, 50, 70, 80: lives of a game that goes on; 100: the end


def test_the_last_100_training_returns_are_logged_at_each_evaluation_and_resume_with_the_state():
    env = Corridor(terminate_at=3)  # every episode returns 3.0
    cfg = agent(warmup=2)
    state, logged = make_state(env, cfg), []
    alone(state, env, cfg, STANDARD, dqn_state.Schedule(30, eval_every=10, log_every=10), lambda q: {"eval/x": 0.0},
          lambda m, s: logged.append((s, m)), seed=0)  # fmt: skip
    recent = {s: m for s, m in logged if dqn_state.RECENT_RETURN in m}
    assert sorted(recent) == [10, 20, 30]  # at each evaluation once an episode has ended (none by step 0)
    assert recent[30] == {dqn_state.RECENT_RETURN: 3.0, f"{dqn_state.RECENT_RETURN}_episodes": 10}
    again = make_state(env, cfg)
    again.load_state_dict(state.state_dict())
    assert list(again.recent) == list(state.recent) and again.recent.maxlen == dqn_state.RECENT
