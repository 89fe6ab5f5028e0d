"""The DQN training loop. Everything a run needs to continue lives in one TrainState.

`semantics` (conf/semantics/) chooses between keras-rl's loop, which the paper ran, and the
standard one: whether an episode end adds a padding entry and one more training step, and
whether a time-limit end is stored as terminal.
"""

import copy
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from omegaconf import DictConfig
from torch import nn

from daqn import optim, stopwatch
from daqn.dense import DenseChain
from daqn.dqn import learner
from daqn.dqn import replay as replays
from daqn.dqn.explore import Explorer
from daqn.nets import evaluating
from daqn.terminal import Progress

log = logging.getLogger(__name__)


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

    def state_dict(self, with_replay: bool = True) -> dict:
        """Everything to continue; without the replay, a resumed run refills it (and is no longer exact)."""
        return {
            "qnet": self.qnet.state_dict(),
            "target": self.target.state_dict(),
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


def init_state(
    qnet: nn.Module, env: gym.Env, agent: DictConfig, semantics: DictConfig, seed: int, frame_stack: int = 0
) -> TrainState:
    """A fresh training state; `frame_stack` > 1 stores stacked observations frame by frame (replay.FrameReplay)."""
    target = copy.deepcopy(qnet).eval()  # the target network only ever predicts
    target.requires_grad_(False)
    space = env.observation_space
    assert space.shape is not None and space.dtype is not None, "DQN needs an observation space with a shape and dtype"
    return TrainState(
        qnet=qnet,
        target=target,
        optimizer=optim.make(agent.optimizer, qnet.parameters(), agent.lr, where="agent"),
        replay=replays.make(agent.memory, space.shape, space.dtype, semantics.sampling, frame_stack),
        rng=np.random.default_rng(seed),
    )


def _device(module: nn.Module) -> torch.device:
    return next(module.parameters()).device


def train(
    state: TrainState,
    env: gym.Env,
    agent: DictConfig,
    semantics: DictConfig,
    steps: int,
    evaluate: Callable[[nn.Module], dict],
    log_metrics: Callable[[dict, int], None],
    eval_every: int,
    log_every: int,
    seed: int,
    checkpoint: Callable[[TrainState], None] | None = None,
    checkpoint_every: int = 0,
) -> TrainState:
    """Run DQN from `state.step` to `steps`; evaluate at 0, every `eval_every` and at the end.

    Checkpoints are taken at the first episode boundary at or after every `checkpoint_every`
    steps (for one-step games, exactly there): the env is between episodes, so its RNG is all of
    its state, and a state resumed from a checkpoint continues exactly as the run would have.

    Training metrics are means over each `log_every` window (`train/episode_reward` over the
    episodes that ended in it), so one-step RPS episodes do not log a point per step.

    A training step at keras-rl's `step` k happens when k > warmup and k % train_interval == 0;
    with `semantics.episode_end_update` an episode end runs one more at k + 1 (keras-rl's
    post-episode backward, after its step counter moved on), after storing a padding entry.
    """
    explorer = Explorer(agent.exploration)
    device = _device(state.qnet)
    hard_every = int(agent.target_update) if agent.target_update >= 1 else 0
    # Plain values: a config lookup per step costs as much as a small network's forward pass.
    warmup, train_interval, batch_size = int(agent.warmup), int(agent.train_interval), int(agent.batch_size)
    gamma, double_dqn, delta_clip = float(agent.gamma), bool(agent.double_dqn), float(agent.delta_clip)
    grad_clip = None if agent.grad_clip is None else float(agent.grad_clip)
    tau = float(agent.target_update)
    target_params: list[torch.Tensor] = list(state.target.parameters())
    online_params: list[torch.Tensor] = list(state.qnet.parameters())
    timelimit_terminal, episode_end_update = bool(semantics.timelimit_terminal), bool(semantics.episode_end_update)
    update = learner.updater(state.qnet, state.target, state.optimizer, gamma, double_dqn, delta_clip, grad_clip)

    pending: list[tuple[int, int, dict[str, torch.Tensor]]] = []  # (step, update, losses) not read from the device yet

    def settle() -> None:
        """Read the pending losses into the window: one wait for the device per window, not one per
        update. A loss that is not finite stops the run, naming the step and update it came from."""
        if not pending:
            return
        losses, mean_q = (torch.stack([out[key] for _, _, out in pending]).tolist() for key in ("loss", "mean_q"))
        for (step, number, _), loss in zip(pending, losses, strict=True):
            if not math.isfinite(loss):
                raise FloatingPointError(
                    f"the DQN loss became {loss} at step {step} (update {number}); "
                    "lower agent.lr or set agent.grad_clip / agent.delta_clip"
                )
        state.window["loss"] += losses
        state.window["mean_q"] += mean_q
        pending.clear()

    def run_evaluation():
        settle()  # no evaluation of a network whose loss already diverged
        with evaluating(state.qnet), stopwatch.stage("evaluation"):
            metrics = evaluate(state.qnet)
        state.history.append((state.step, metrics))
        log_metrics(metrics, state.step)
        log.info("step %d/%d: %s", state.step, steps, "  ".join(f"{k}={v:.4g}" for k, v in metrics.items()))

    def backward(step: int) -> None:
        """keras-rl's backward after storing: maybe a gradient step, then the target update."""
        # A replay that holds no complete transition (refilling after a resume without it) waits.
        if step > warmup and step % train_interval == 0 and len(state.replay) >= 2:
            batch = state.replay.sample(batch_size, state.rng, device)
            out = update(batch)
            state.updates += 1
            pending.append((step, state.updates, out))
            if not hard_every:
                learner.soft_update(target_params, online_params, tau)
        if hard_every and step % hard_every == 0:
            learner.hard_update(state.target, state.qnet)

    n_actions = int(env.action_space.n)  # type: ignore[attr-defined]

    acting = DenseChain.of(state.qnet) or state.qnet  # a dense chain's forward skips the module calls

    @torch.inference_mode()
    def q_values(observation: np.ndarray) -> np.ndarray:
        with evaluating(state.qnet):
            return acting(torch.as_tensor(observation, device=device).unsqueeze(0))[0].cpu().numpy()

    obs: np.ndarray | None
    if state.step == 0:
        run_evaluation()
        obs, _ = env.reset(seed=seed)
    else:  # resumed at an episode boundary: the next reset draws what the run's next reset would have
        env.unwrapped.np_random = np.random.Generator(np.random.PCG64())
        env.unwrapped.np_random.bit_generator.state = state.env_rng
        obs = None
    episode_reward = 0.0
    # An episode may be one life of a longer game (info "game_over": False, daqn.envs.atari.EpisodicLife):
    # a resumed run's fresh env starts a new game, so checkpoints wait for an episode that ends the game.
    restartable = True
    clock, clock_step = time.perf_counter(), state.step
    with Progress(steps, "DQN training", "steps", start=state.step) as progress:
        while state.step < steps:
            step = state.step
            if obs is None:
                obs, _ = env.reset()
            action = explorer.act(partial(q_values, obs), n_actions, step, state.rng)
            next_obs, reward, terminated, truncated, info = env.step(action)
            terminal = terminated or (truncated and timelimit_terminal)
            state.replay.add(obs, action, float(reward), next_obs, terminal)
            episode_reward += float(reward)
            backward(step)

            obs = next_obs
            if terminated or truncated:
                state.episodes += 1
                state.window["episode_reward"].append(episode_reward)
                episode_reward = 0.0
                state.replay.end_episode(next_obs, padding=episode_end_update)
                if episode_end_update:
                    backward(step + 1)
                obs = None  # the next step starts with a reset
                restartable = info.get("game_over", True)
            state.step = step + 1
            progress.advance()

            if state.step % log_every == 0 or state.step == steps:
                settle()
                elapsed = time.perf_counter() - clock
                metrics = {f"train/{k}": float(np.mean(v)) for k, v in state.window.items() if v}
                metrics |= {
                    "train/exploration": explorer.value(state.step),
                    "train/episodes": state.episodes,
                    "train/updates": state.updates,
                    "perf/steps_per_sec": (state.step - clock_step) / max(elapsed, 1e-9),
                }
                log_metrics(metrics, state.step)
                state.window = {k: [] for k in state.window}
            if state.step % eval_every == 0 or state.step == steps:
                run_evaluation()
            due = checkpoint_every and state.step // checkpoint_every > state.checkpointed // checkpoint_every
            if checkpoint and due and obs is None and restartable and state.step < steps:
                settle()  # a checkpoint holds numbers, and only of a run that has not diverged
                state.checkpointed, state.env_rng = state.step, env.unwrapped.np_random.bit_generator.state
                checkpoint(state)
            if state.step % log_every == 0 or state.step % eval_every == 0:
                clock, clock_step = time.perf_counter(), state.step  # evaluation time is not training speed
    settle()
    if checkpoint:
        state.checkpointed = state.step
        checkpoint(state)
    return state
