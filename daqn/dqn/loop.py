"""The DQN training loop, CleanRL-style, for K >= 1 seeds (a job's seats; K = 1 is the ordinary job): one loop
reads act -> step the env -> store -> learn -> (episode end) -> log / evaluate / checkpoint, each a small named piece
below. Everything a seed needs to continue lives in its TrainState (daqn.dqn.state). `game` is the gymnasium env
trained on, as in the pipeline.

Each seed stays a replicate (its own env, exploration, replay, network, evaluations, checkpoints and run); a group of
K > 1 seeds shares only the arithmetic: its learning is batched (daqn.dqn.lockstep), its Q-values for acting come
from one forward pass and its greedy evaluations are played together (daqn.evaluate.Together). One seed learns alone
(`Learner`), with the same loop around it.

`semantics` (conf/semantics/: which loop a run reproduces) chooses between keras-rl's loop, which
the paper ran, and the standard one: whether an episode end adds a padding entry and one more
learning step, and whether a time-limit end is stored as terminal. Both switches are read in
`Replicate`, where the loop uses them.
"""

import contextlib
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Protocol, TypeVar

import gymnasium as gym
import numpy as np
import torch
from omegaconf import DictConfig
from torch import nn

from daqn import dense, stopwatch
from daqn.dqn import learner as dqn_update  # the module; `learner` names a seat's Learner below
from daqn.dqn.explore import Explorer
from daqn.dqn.lockstep import GroupLearner
from daqn.dqn.state import RECENT_RETURN, Due, Pending, Schedule, TrainState
from daqn.evaluate import Together
from daqn.nets import evaluating
from daqn.precision import Forward
from daqn.terminal import Progress

log = logging.getLogger(__name__)
T = TypeVar("T")


@dataclass
class Seat:
    """One seed of a job: its state, the env it trains on, how it is tested, where its metrics and checkpoints go."""

    state: TrainState
    game: gym.Env
    evaluate: Callable[[nn.Module], dict]
    log_metrics: Callable[[dict, int], None]
    seed: int
    checkpoint: Callable[[TrainState], None] | None = None


class Learning(Protocol):
    """The learning side of K seeds' steps (keras-rl's `backward()` after a transition is stored): `Learner` for one
    seed, lockstep.GroupLearner for a group."""

    def q_values(self, seeds: Sequence[int], observations: np.ndarray) -> np.ndarray: ...

    def learn(self, due: Sequence[tuple[int, int]]) -> None: ...

    def settle(self, k: int) -> Callable[[], None]: ...

    def release(self) -> None: ...


class Learner:
    """One seed's learning: a gradient step when one is due, then the target network's sync. Losses stay on the
    device until `settle` reads them (Pending)."""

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
            state.qnet,
            state.target,
            state.optimizer,
            float(agent.gamma),
            bool(agent.double_dqn),
            float(agent.delta_clip),
            grad_clip,
            forward,
        )
        self.network = dense.forward_of(state.qnet)
        self.pending = Pending(state)

    @torch.inference_mode()
    def q_values(self, seeds: Sequence[int], observations: np.ndarray) -> np.ndarray:
        """Its Q-values of observations [1, n, ...], in eval mode: [1, n, actions]."""
        with evaluating(self.state.qnet):
            return self.network(torch.as_tensor(observations[0], device=self.device)).cpu().numpy()[None]

    def learn(self, due: Sequence[tuple[int, int]]) -> None:
        """At keras-rl's step of each (seed, step) in `due`: a gradient step when one is due (Due), then the hard
        target copy every `target_update` steps, or the soft one after every gradient step."""
        state = self.state
        for _, step in due:
            if self.due.update(step, state):
                batch = state.replay.sample(self.batch_size, state.rng, self.device)
                losses = self.update(batch)
                state.updates += 1
                self.pending.add(step, state.updates, losses)
                if not self.due.hard_every:
                    dqn_update.soft_update(self.target_params, self.online_params, self.tau)
            if self.due.copy(step):
                dqn_update.hard_update(state.target, state.qnet)

    def settle(self, k: int) -> Callable[[], None]:
        return self.pending.settle

    def release(self) -> None:
        """Its networks hold their own weights already."""


def learner_for(
    states: Sequence[TrainState], agent: DictConfig, forward: Forward = contextlib.nullcontext, compile_optimizer: bool = False
) -> Learning:
    """One seed's Learner, or K > 1 seeds' GroupLearner (their updates batched). `compile_optimizer`: a group's
    one optimiser compiled (a seed's own was built so by state.init_state)."""
    if len(states) == 1:
        return Learner(states[0], agent, forward)
    return GroupLearner(states, agent, forward, compile_optimizer)


class Acting:
    """The Q-values K seeds act on at one step, computed on first need for all of them in one forward pass: a step
    on which every seed explores (an epsilon-greedy random action) costs no forward pass."""

    def __init__(self, learner: Learning, seeds: Sequence[int], observations: Sequence[np.ndarray]):
        self.learner, self.seeds, self.observations = learner, list(seeds), observations
        self.computed: np.ndarray | None = None

    def of(self, row: int) -> Callable[[], np.ndarray]:
        """Row `row`'s Q-values, as the explorer asks for them."""

        def q_values() -> np.ndarray:
            if self.computed is None:
                self.computed = self.learner.q_values(self.seeds, np.stack(self.observations)[:, None])[:, 0]
            return self.computed[row]

        return q_values


class Actor:
    """The behaviour policy: the explorer's choice over the online network's Q values."""

    def __init__(self, state: TrainState, agent: DictConfig, n_actions: int):
        self.state, self.n_actions = state, n_actions
        self.explorer = Explorer(agent.exploration)

    def act(self, step: int, q_values: Callable[[], np.ndarray]) -> int:
        """The action at `step`; `q_values`: the network's, asked for only when the choice needs them."""
        return self.explorer.act(lambda: finite_q(q_values(), step), self.n_actions, step, self.state.rng)


def finite_q(q: np.ndarray, step: int) -> np.ndarray:
    if not np.isfinite(q).all():
        raise FloatingPointError(
            f"the Q-values at step {step} are {q.tolist()}: the network diverged; "
            "lower agent.lr or set agent.grad_clip / agent.delta_clip"
        )
    return q


def evaluate_now(
    state: TrainState,
    settle: Callable[[], None],
    evaluate: Callable[[nn.Module], dict],
    log_metrics,
    steps: int,
    tested: dict | None = None,
) -> None:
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
    step, then `end_episode` (and keras-rl's post-episode learning), then `count_step` (log) and `finish_step`
    (evaluate, checkpoint). `train` runs K >= 1 of them, their learning batched where K > 1."""

    def __init__(self, seat: Seat, agent: DictConfig, semantics: DictConfig, schedule: Schedule, settle: Callable[[], None]):
        state, game = seat.state, seat.game
        self.state, self.game, self.schedule, self.evaluate, self.log_metrics = (
            state,
            game,
            schedule,
            seat.evaluate,
            seat.log_metrics,
        )
        self.checkpoint, self.settle = seat.checkpoint, settle
        self.timelimit_terminal = bool(semantics.timelimit_terminal)
        self.episode_end_update = bool(semantics.episode_end_update)
        self.actor = Actor(state, agent, int(game.action_space.n))  # type: ignore[attr-defined]
        if state.step == 0:
            evaluate_now(state, settle, seat.evaluate, seat.log_metrics, schedule.steps)
        self.obs = first_observation(state, game, seat.seed, schedule.steps)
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

    def act(self, q_values: Callable[[], np.ndarray]) -> int:
        """Act (on `q_values`, asked for only when the choice needs them), step the env and store the transition; the
        step it was (the learner's step number)."""
        state, step = self.state, self.state.step
        action = self.actor.act(step, q_values)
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
        """After `count_step`: evaluate when due (`tested`: the metrics, computed already for a lockstep group), then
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
    seats: Sequence[Seat],
    agent: DictConfig,
    semantics: DictConfig,
    schedule: Schedule,
    failed: Callable[[int, Exception], None] | None = None,
    forward: Forward = contextlib.nullcontext,
    compile_optimizer: bool = False,
) -> list[int]:
    """Run DQN for each seat from its `state.step` to `schedule.steps`; evaluate at 0, every `eval_every` and at the
    end. K > 1 seats train in lockstep, each seed's steps in the same order as its own run's, from wherever its state
    is (a resumed seed may be at another step). The seats that finished, by index.

    A seat whose own work raises (its loss or test reward not finite, its run's logging) is handed to
    `failed(k, error)` and drops out; the others go on (`failed` may raise to stop them all; without one, the error
    is raised).

    Checkpoints are taken at the first episode boundary at or after every `checkpoint_every`
    steps (for one-step games, exactly there): the env is between episodes, so its RNG is all of
    its state, and a state resumed from a checkpoint continues exactly as the run would have.
    An episode may be one life of a longer game (info "game_over": False, daqn.envs.atari.EpisodicLife):
    a resumed run's fresh env starts a new game, so checkpoints wait for an episode that ends the game.

    Training metrics are means over each `log_every` window, so one-step RPS episodes do not log a
    point per step. The update's forward passes run in `forward` (daqn.precision).
    """
    learner = learner_for([seat.state for seat in seats], agent, forward, compile_optimizer)
    together = Together.of([seat.evaluate for seat in seats], [seat.state.qnet for seat in seats])
    replicates: dict[int, Replicate] = {}  # the seats still in: one that fails leaves

    def alone(k: int, work: Callable[[], T]) -> T | None:
        try:
            return work()
        except Exception as error:  # one seed's failure is its own; failed() re-raises what is not
            replicates.pop(k, None)
            if failed is None:
                raise
            failed(k, error)
            return None

    def still(steps: list[tuple[int, int]]) -> list[tuple[int, int]]:
        return [(k, step) for k, step in steps if k in replicates]

    for k, seat in enumerate(seats):  # a fresh seed's first evaluation is in here
        if isinstance(made := alone(k, partial(Replicate, seat, agent, semantics, schedule, learner.settle(k))), Replicate):
            replicates[k] = made
    label = "DQN training" if len(seats) == 1 else f"DQN training, {len(seats)} seeds in lockstep"
    start = sum(seat.state.step for seat in seats)
    with Progress(schedule.steps * len(seats), label, "steps", start=start) as progress:
        while active := [k for k, r in replicates.items() if not r.done]:
            observed = {k: obs for k in active if (obs := alone(k, replicates[k].observation)) is not None}
            acting = Acting(learner, list(observed), list(observed.values()))
            stepped = [
                (k, step)
                for row, k in enumerate(observed)
                if isinstance(step := alone(k, partial(replicates[k].act, acting.of(row))), int)
            ]
            learner.learn(still(stepped))
            ends = [(k, step + 1) for k, step in still(stepped) if alone(k, replicates[k].end_episode)]
            learner.learn(still(ends))
            for k, _ in still(stepped):
                alone(k, replicates[k].count_step)
            testing = [k for k, _ in still(stepped) if replicates[k].testing]
            for k in testing:  # no evaluation of a seed whose loss diverged: it drops out here
                alone(k, replicates[k].settle)
            tested = tested_together(together, learner, [k for k in testing if k in replicates])
            for k, _ in still(stepped):
                alone(k, partial(replicates[k].finish_step, tested.get(k)))
            progress.advance(len(stepped))
    for k, replicate in list(replicates.items()):
        alone(k, replicate.finish)
    if together is not None:
        together.close()
    learner.release()
    return list(replicates)


def tested_together(together: Together | None, learner: Learning, rows: list[int]) -> dict[int, dict]:
    """The evaluations due of seeds `rows`, played as one (evaluate.Together), or {} where they cannot be: each of
    them then evaluates alone (a failure of the joint evaluation included, so that a seed's own fails it alone)."""
    if together is None or len(rows) < 2:
        return {}
    try:
        with stopwatch.stage("evaluation"):
            return together(rows, learner.q_values)
    except Exception as error:
        log.warning("the seeds' joint evaluation failed (%s: %s); each evaluates alone", type(error).__name__, error)
        return {}
