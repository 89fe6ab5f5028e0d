"""The DQN training loop, CleanRL-style: one loop reads act -> step the env -> store -> learn ->
(episode end) -> log / evaluate / checkpoint, each a small named piece below. Everything a run
needs to continue lives in one TrainState. `game` is the gymnasium env trained on, as in the pipeline.

`semantics` (conf/semantics/: which loop a run reproduces) chooses between keras-rl's loop, which
the paper ran, and the standard one: whether an episode end adds a padding entry and one more
learning step, and whether a time-limit end is stored as terminal. Both switches are read in
`train`, where the loop uses them.
"""

import contextlib
import copy
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from omegaconf import DictConfig
from torch import nn

from daqn import dense, optim, stopwatch
from daqn.dqn import learner as dqn_update  # the module; `learner` names a Learner below
from daqn.dqn import replay as replays
from daqn.dqn.explore import Explorer
from daqn.nets import evaluating
from daqn.precision import Forward
from daqn.terminal import Progress

log = logging.getLogger(__name__)


RECENT = 100  # training episodes in `train/return_last100`: MinAtar's published measure (its moving average over 100)
RECENT_RETURN = f"train/return_last{RECENT}"


@dataclass
class TrainState:
    qnet: nn.Module
    target: nn.Module
    optimizer: torch.optim.Optimizer
    replay: replays.Replay
    rng: np.random.Generator  # exploration and replay sampling
    step: int = 0  # DQN steps done (keras-rl's `step` of the next action)
    updates: int = 0  # gradient steps done
    episodes: int = 0
    history: list = field(default_factory=list)  # (step, metrics) of every evaluation
    window: dict = field(default_factory=lambda: {"loss": [], "mean_q": [], "episode_reward": []})  # since the last log
    checkpointed: int = 0  # the step of the last checkpoint
    env_rng: Any = None  # the env's RNG at that checkpoint, an episode boundary: its next reset continues from it
    recent: deque = field(default_factory=lambda: deque(maxlen=RECENT))  # the last completed training episodes' returns

    def state_dict(self, with_replay: bool = True) -> dict:
        """Everything to continue; without the replay, a resumed run refills it (and is no longer exact)."""
        return {
            "qnet": own(self.qnet.state_dict()),
            "target": own(self.target.state_dict()),
            "optimizer": self.optimizer.state_dict(),
            "replay": self.replay.state_dict() if with_replay else None,
            "rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "step": self.step,
            "updates": self.updates,
            "episodes": self.episodes,
            "history": self.history,
            "window": self.window,
            "checkpointed": self.checkpointed,
            "env_rng": self.env_rng,
            "recent": list(self.recent),
        }

    def load_state_dict(self, state: dict) -> None:
        self.qnet.load_state_dict(state["qnet"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        if state["replay"] is not None:
            self.replay.load_state_dict(state["replay"])
        self.rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        self.step, self.updates, self.episodes = state["step"], state["updates"], state["episodes"]
        self.history, self.window = state["history"], state["window"]
        self.checkpointed, self.env_rng = state["checkpointed"], state["env_rng"]
        self.recent = deque(state.get("recent", []), maxlen=RECENT)


def own(weights: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The tensors of a state dict that views another's storage copied (a seed of a lockstep group, daqn.dqn.lockstep,
    holds slices of its group's stacked weights): saving a view would save the whole group's."""
    return {name: t.clone() if t._base is not None else t for name, t in weights.items()}


def init_state(
    qnet: nn.Module,
    game: gym.Env,
    agent: DictConfig,
    semantics: DictConfig,
    seed: int,
    frame_stack: int = 0,
    storage: torch.device | None = None,
    compile_optimizer: bool = False,
) -> TrainState:
    """A fresh training state; `frame_stack` > 1 stores stacked observations frame by frame (replay.FrameReplay),
    on the host or on device `storage` (replay.storage_for); `compile_optimizer`: optim.make's `compiled`."""
    target = copy.deepcopy(qnet).eval()  # the target network only ever predicts
    target.requires_grad_(False)
    space = game.observation_space
    assert space.shape is not None and space.dtype is not None, "DQN needs an observation space with a shape and dtype"
    return TrainState(
        qnet=qnet,
        target=target,
        optimizer=optim.make(
            agent.optimizer, qnet.parameters(), agent.lr, "agent", agent.get("optimizer_options"), compile_optimizer
        ),
        replay=replays.make(agent.memory, space.shape, space.dtype, semantics.sampling, frame_stack, storage),
        rng=np.random.default_rng(seed),
    )


@dataclass(frozen=True)
class Schedule:
    """When things happen, in DQN steps: the run's length, evaluations, log windows, checkpoints (0: none)."""

    steps: int
    eval_every: int
    log_every: int
    checkpoint_every: int = 0


class Pending:
    """One seed's losses still on the device (a gradient step's, or its `row` of a lockstep group's, daqn.dqn.lockstep),
    read into its log window by `settle`: one wait per log window, not one per update."""

    def __init__(self, state: TrainState):
        self.state = state
        self.entries: list[tuple[int, int, dict[str, torch.Tensor], int | None]] = []  # (step, update, losses, row)

    def add(self, step: int, update: int, losses: dict[str, torch.Tensor], row: int | None = None) -> None:
        self.entries.append((step, update, losses, row))

    def settle(self) -> None:
        """Read the pending losses into the log window. A loss that is not finite stops the run,
        naming the step and update it came from."""
        if not self.entries:
            return
        stacked = {key: torch.stack([out[key] if row is None else out[key][row] for _, _, out, row in self.entries])
                   for key in ("loss", "mean_q")}  # fmt: skip
        losses, mean_q = stacked["loss"].tolist(), stacked["mean_q"].tolist()
        for (step, number, _, _), loss in zip(self.entries, losses, strict=True):
            if not math.isfinite(loss):
                raise FloatingPointError(
                    f"the DQN loss became {loss} at step {step} (update {number}); "
                    "lower agent.lr or set agent.grad_clip / agent.delta_clip"
                )
        self.state.window["loss"] += losses
        self.state.window["mean_q"] += mean_q
        self.entries.clear()


class Learner:
    """The learning side of a step, keras-rl's `backward()` after a transition is stored: a gradient
    step when one is due, then the target network's sync. Losses stay on the device until `settle`
    reads them (Pending)."""

    def __init__(self, state: TrainState, agent: DictConfig, forward: Forward = contextlib.nullcontext):
        self.state = state
        self.device = next(state.qnet.parameters()).device
        self.due = Due(agent)
        self.batch_size = int(agent.batch_size)
        self.tau = float(agent.target_update)
        self.target_params: list[torch.Tensor] = list(state.target.parameters())
        self.online_params: list[torch.Tensor] = list(state.qnet.parameters())
        grad_clip = None if agent.grad_clip is None else float(agent.grad_clip)
        self.update = dqn_update.updater(
            state.qnet, state.target, state.optimizer, float(agent.gamma), bool(agent.double_dqn), float(agent.delta_clip),
            grad_clip, forward,
        )  # fmt: skip
        self.pending = Pending(state)
        self.settle = self.pending.settle

    def learn(self, step: int) -> None:
        """At keras-rl's step `step`: a gradient step when one is due (Due), then the hard target copy
        every `target_update` steps, or the soft one after every gradient step."""
        state = self.state
        if self.due.update(step, state):
            batch = state.replay.sample(self.batch_size, state.rng, self.device)
            losses = self.update(batch)
            state.updates += 1
            self.pending.add(step, state.updates, losses)
            if not self.due.hard_every:
                dqn_update.soft_update(self.target_params, self.online_params, self.tau)
        if self.due.copy(step):
            dqn_update.hard_update(state.target, state.qnet)


class Due:
    """When a seed learns, in keras-rl's steps: a gradient step if step > warmup and step % train_interval == 0
    (a replay without a complete transition, refilling after a resume without it, waits); the hard target
    copy every `target_update` steps (>= 1; below 1 it is a soft update's rate, after every gradient step)."""

    def __init__(self, agent: DictConfig):
        # Plain values: a config lookup per step costs as much as a small network's forward pass.
        self.warmup, self.train_interval = int(agent.warmup), int(agent.train_interval)
        self.hard_every = int(agent.target_update) if agent.target_update >= 1 else 0

    def update(self, step: int, state: TrainState) -> bool:
        return step > self.warmup and step % self.train_interval == 0 and len(state.replay) >= 2

    def copy(self, step: int) -> bool:
        return bool(self.hard_every) and step % self.hard_every == 0


class Actor:
    """The behaviour policy: the explorer's choice over the online network's Q values."""

    def __init__(self, state: TrainState, agent: DictConfig, n_actions: int):
        self.state, self.n_actions = state, n_actions
        self.explorer = Explorer(agent.exploration)
        self.device = next(state.qnet.parameters()).device
        self.network = dense.forward_of(state.qnet)

    @torch.inference_mode()
    def q_values(self, observation: np.ndarray, step: int) -> np.ndarray:
        with evaluating(self.state.qnet):
            q = self.network(torch.as_tensor(observation, device=self.device).unsqueeze(0))[0].cpu().numpy()
        return finite_q(q, step)

    def act(self, observation: np.ndarray, step: int, q_values: np.ndarray | None = None) -> int:
        """The action at `step`; `q_values`: the network's, computed already (a lockstep group's, for all its seeds at once)."""
        q = partial(self.q_values, observation, step) if q_values is None else partial(finite_q, q_values, step)
        return self.explorer.act(q, self.n_actions, step, self.state.rng)


def finite_q(q: np.ndarray, step: int) -> np.ndarray:
    if not np.isfinite(q).all():
        raise FloatingPointError(
            f"the Q-values at step {step} are {q.tolist()}: the network diverged; "
            "lower agent.lr or set agent.grad_clip / agent.delta_clip"
        )
    return q


def evaluate_now(state: TrainState, settle: Callable[[], None], evaluate: Callable[[nn.Module], dict], log_metrics,
                 steps: int, tested: dict | None = None) -> None:  # fmt: skip
    """Test the network as it is (in eval mode) and log the metrics at this step; `tested`: its metrics, where
    computed already (a lockstep group's evaluation, after each seed's `settle`)."""
    settle()  # no evaluation of a network whose loss already diverged
    if tested is None:
        with evaluating(state.qnet), stopwatch.stage("evaluation"):
            tested = evaluate(state.qnet)
    metrics = tested
    for name, value in metrics.items():
        if not math.isfinite(value):  # never a result: a sweep would average it
            raise FloatingPointError(f"{name} is {value} at step {state.step}: the test reward or the network is not finite")
    state.history.append((state.step, metrics))
    log_metrics(metrics, state.step)
    if state.recent:  # the behaviour policy's returns (exploration on), as MinAtar's figures plot them
        log_metrics({RECENT_RETURN: float(np.mean(state.recent)), f"{RECENT_RETURN}_episodes": len(state.recent)}, state.step)
    log.info("step %d/%d: %s", state.step, steps, "  ".join(f"{k}={v:.4g}" for k, v in metrics.items()))


def log_window(state: TrainState, settle: Callable[[], None], actor: Actor, log_metrics, steps_per_sec: float) -> None:
    """Means over the window since the last log (`train/episode_reward` over the episodes that ended in it)."""
    settle()
    metrics = {f"train/{k}": float(np.mean(v)) for k, v in state.window.items() if v}
    metrics |= {
        "train/exploration": actor.explorer.value(state.step),
        "train/episodes": state.episodes,
        "train/updates": state.updates,
        "perf/steps_per_sec": steps_per_sec,
    }
    log_metrics(metrics, state.step)
    state.window = {k: [] for k in state.window}


def first_observation(state: TrainState, game: gym.Env, seed: int, steps: int) -> np.ndarray | None:
    """A fresh run's first observation; a resumed one (at an episode boundary) gets None, and the
    env's RNG back, so its next reset draws what the run's next reset would have. A run resumed from
    its final checkpoint (killed while it logged its model) steps no more: its env is left alone."""
    if state.step == 0:
        return game.reset(seed=seed)[0]
    if state.step >= steps:
        return None
    game.unwrapped.np_random = np.random.Generator(np.random.PCG64())
    game.unwrapped.np_random.bit_generator.state = state.env_rng
    return None


class Replicate:
    """One seed's side of the loop, around its learning: `act` (act, step the env, store), then the learner's
    step, then `end_episode` (and keras-rl's post-episode learning), then `close_step` (log, evaluate, checkpoint).
    `train` runs one; daqn.dqn.lockstep runs K seeds' in lockstep, their learning batched."""

    def __init__(
        self,
        state: TrainState,
        game: gym.Env,
        agent: DictConfig,
        semantics: DictConfig,
        schedule: Schedule,
        evaluate: Callable[[nn.Module], dict],
        log_metrics: Callable[[dict, int], None],
        seed: int,
        checkpoint: Callable[[TrainState], None] | None,
        settle: Callable[[], None],
    ):
        self.state, self.game, self.schedule, self.evaluate, self.log_metrics = state, game, schedule, evaluate, log_metrics
        self.checkpoint, self.settle = checkpoint, settle
        self.timelimit_terminal = bool(semantics.timelimit_terminal)
        self.episode_end_update = bool(semantics.episode_end_update)
        self.actor = Actor(state, agent, int(game.action_space.n))  # type: ignore[attr-defined]
        if state.step == 0:
            evaluate_now(state, settle, evaluate, log_metrics, schedule.steps)
        self.obs = first_observation(state, game, seed, schedule.steps)
        self.episode_reward, self.restartable, self.ended = 0.0, True, False
        self.next_obs: np.ndarray | None = None
        self.info: dict = {}
        self.clock, self.clock_step = time.perf_counter(), state.step

    @property
    def done(self) -> bool:
        return self.state.step >= self.schedule.steps

    def observation(self) -> np.ndarray:
        """What the agent sees before its next action (a new episode's first observation after an end)."""
        if self.obs is None:
            self.obs, _ = self.game.reset()
        return self.obs

    def act(self, q_values: np.ndarray | None = None) -> int:
        """Act (on `q_values` where they are computed already), step the env and store the transition; the step it
        was (the learner's step number)."""
        state, step = self.state, self.state.step
        action = self.actor.act(self.observation(), step, q_values)
        assert self.obs is not None
        next_obs, reward, terminated, truncated, self.info = self.game.step(action)
        if not math.isfinite(reward):
            raise FloatingPointError(f"the env's reward at step {step} is {reward}")
        state.replay.add(self.obs, action, float(reward), next_obs, terminated or (truncated and self.timelimit_terminal))
        self.episode_reward += float(reward)
        self.obs, self.next_obs, self.ended = next_obs, next_obs, bool(terminated or truncated)
        return step

    def end_episode(self) -> bool:
        """After the step's learning: if its episode ended, count it and close it in the replay; whether keras-rl
        learns once more now (its post-episode backward(), after its step counter moved on)."""
        if not self.ended:
            return False
        state = self.state
        state.episodes += 1
        state.window["episode_reward"].append(self.episode_reward)
        state.recent.append(self.episode_reward)
        self.episode_reward = 0.0
        state.replay.end_episode(self.next_obs, padding=self.episode_end_update)
        self.obs = None  # the next step starts with a reset
        self.restartable = self.info.get("game_over", True)
        return self.episode_end_update

    def close_step(self) -> None:
        """The step done: log its window, evaluate and checkpoint when due."""
        self.count_step()
        self.finish_step()

    def count_step(self) -> None:
        """The step done, its window logged when due; `finish_step` follows (`testing` says whether it evaluates)."""
        state, schedule = self.state, self.schedule
        state.step += 1
        if state.step % schedule.log_every == 0 or state.step == schedule.steps:
            speed = (state.step - self.clock_step) / max(time.perf_counter() - self.clock, 1e-9)
            log_window(state, self.settle, self.actor, self.log_metrics, speed)

    @property
    def testing(self) -> bool:
        """Whether the step just counted is one the run evaluates at."""
        step, schedule = self.state.step, self.schedule
        return step % schedule.eval_every == 0 or step == schedule.steps

    def finish_step(self, tested: dict | None = None) -> None:
        """After `count_step`: evaluate when due (`tested`: the metrics, computed already by a lockstep group), then
        checkpoint when due."""
        state, schedule = self.state, self.schedule
        steps = schedule.steps
        if self.testing:
            evaluate_now(state, self.settle, self.evaluate, self.log_metrics, steps, tested)
        every = schedule.checkpoint_every
        due = every and state.step // every > state.checkpointed // every
        if self.checkpoint and due and self.obs is None and self.restartable and state.step < steps:
            self.save()
        if state.step % schedule.log_every == 0 or state.step % schedule.eval_every == 0:
            self.clock, self.clock_step = time.perf_counter(), state.step  # evaluation time is not training speed

    def save(self) -> None:
        """A checkpoint, taken between episodes: it holds numbers, and only of a run that has not diverged."""
        assert self.checkpoint is not None
        self.settle()
        self.state.checkpointed, self.state.env_rng = self.state.step, self.game.unwrapped.np_random.bit_generator.state
        self.checkpoint(self.state)

    def finish(self) -> None:
        """The last losses read; the final checkpoint (like every one, it holds all that resume restores)."""
        self.settle()
        if self.checkpoint:
            self.save()


def train(
    state: TrainState,
    game: gym.Env,
    agent: DictConfig,
    semantics: DictConfig,
    schedule: Schedule,
    evaluate: Callable[[nn.Module], dict],
    log_metrics: Callable[[dict, int], None],
    seed: int,
    checkpoint: Callable[[TrainState], None] | None = None,
    forward: Forward = contextlib.nullcontext,
) -> TrainState:
    """Run DQN from `state.step` to `schedule.steps`; evaluate at 0, every `eval_every` and at the end.

    Checkpoints are taken at the first episode boundary at or after every `checkpoint_every`
    steps (for one-step games, exactly there): the env is between episodes, so its RNG is all of
    its state, and a state resumed from a checkpoint continues exactly as the run would have.
    An episode may be one life of a longer game (info "game_over": False, daqn.envs.atari.EpisodicLife):
    a resumed run's fresh env starts a new game, so checkpoints wait for an episode that ends the game.

    Training metrics are means over each `log_every` window, so one-step RPS episodes do not log a
    point per step. The update's forward passes run in `forward` (daqn.precision).
    """
    learner = Learner(state, agent, forward)
    replicate = Replicate(state, game, agent, semantics, schedule, evaluate, log_metrics, seed, checkpoint, learner.settle)
    with Progress(schedule.steps, "DQN training", "steps", start=state.step) as progress:
        while not replicate.done:
            step = replicate.act()
            learner.learn(step)
            if replicate.end_episode():
                learner.learn(step + 1)
            replicate.close_step()
            progress.advance()
    replicate.finish()
    return state
