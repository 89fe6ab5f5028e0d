"""One seed's training state and its bookkeeping: everything a run needs to continue (TrainState, which a checkpoint
holds), when things happen (Schedule), when it learns (Due) and its losses not yet read (Pending). The training loop
(daqn.dqn.loop) and a lockstep group's learning (daqn.dqn.lockstep) both keep a seed's numbers here."""

import copy
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from omegaconf import DictConfig
from torch import nn

from daqn import optim
from daqn.dqn import replay as replays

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
        stacked = {
            key: torch.stack([out[key] if row is None else out[key][row] for _, _, out, row in self.entries])
            for key in ("loss", "mean_q")
        }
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
