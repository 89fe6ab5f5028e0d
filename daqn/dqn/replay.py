"""Experience replay over preallocated arrays (observations keep their own dtype).

Two sampling rules (`semantics.sampling`):
- `uniform`: indices drawn with replacement over every stored transition.
- `keras_rl`: keras-rl's SequentialMemory.sample: distinct indices while there are enough,
  never the newest transition (keras-rl has not stored its next state yet), and an index that
  lands on a padding entry is redrawn (with replacement, so a batch may repeat one).

Padding entries are what keras-rl's post-episode `backward(0., terminal=False)` stores: they
take a slot of the capacity and are never returned. (keras-rl itself does not check the oldest
entry of a full ring for padding, so about one draw in its capacity can be a junk transition;
that quirk is not copied.)
"""

from typing import NamedTuple

import numpy as np
import torch

from daqn.errors import ConfigError

SAMPLING = ("keras_rl", "uniform")


class Batch(NamedTuple):
    """Sampled transitions as tensors on the training device (one row per transition)."""

    obs: torch.Tensor  # observations, in their stored dtype
    action: torch.Tensor  # int64
    reward: torch.Tensor  # float32
    next_obs: torch.Tensor
    terminal: torch.Tensor  # float32: 1 = the target does not bootstrap


class ReplayMemory:
    def __init__(self, capacity: int, obs_shape: tuple[int, ...], obs_dtype: np.dtype, sampling: str = "uniform"):
        if sampling not in SAMPLING:
            raise ConfigError(f"semantics.sampling={sampling!r}; valid: {', '.join(SAMPLING)}")
        self.capacity = int(capacity)
        self.sampling = sampling
        self.obs = np.zeros((self.capacity, *obs_shape), dtype=obs_dtype)
        self.next_obs = np.zeros_like(self.obs)
        self.action = np.zeros(self.capacity, dtype=np.int64)
        self.reward = np.zeros(self.capacity, dtype=np.float32)
        self.terminal = np.zeros(self.capacity, dtype=np.float32)  # 1 = the target does not bootstrap
        self.padding = np.zeros(self.capacity, dtype=bool)
        self.size = 0
        self.cursor = 0

    def _advance(self) -> int:
        i = self.cursor
        self.cursor = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        return i

    def add(self, obs, action: int, reward: float, next_obs, terminal: bool) -> None:
        i = self._advance()
        self.obs[i], self.action[i], self.reward[i] = obs, action, reward
        self.next_obs[i], self.terminal[i], self.padding[i] = next_obs, float(terminal), False

    def add_padding(self) -> None:
        self.padding[self._advance()] = True

    def _slots(self, logical: np.ndarray) -> np.ndarray:
        """Array slots of logical positions (0 = the oldest entry)."""
        return (self.cursor - self.size + logical) % self.capacity

    def _indices(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        span = self.size - (self.sampling == "keras_rl")  # keras-rl: not the newest, its next state is not stored yet
        if self.sampling == "keras_rl" and span >= batch_size:
            logical = rng.choice(span, size=batch_size, replace=False)
        else:  # keras-rl too falls back to drawing with replacement while the memory is small
            logical = rng.integers(0, span, size=batch_size)
        while (bad := self.padding[self._slots(logical)]).any():
            logical[bad] = rng.integers(0, span, size=int(bad.sum()))
        return self._slots(logical)

    def sample(self, batch_size: int, rng: np.random.Generator, device: torch.device) -> Batch:
        idx = self._indices(batch_size, rng)
        arrays = (self.obs[idx], self.action[idx], self.reward[idx], self.next_obs[idx], self.terminal[idx])
        return Batch(*(torch.from_numpy(a).to(device) for a in arrays))

    def __len__(self) -> int:
        return self.size

    def state_dict(self) -> dict:
        n = self.size
        return {
            "capacity": self.capacity,
            "size": n,
            "cursor": self.cursor,
            "obs": self.obs[:n].copy(),
            "next_obs": self.next_obs[:n].copy(),
            "action": self.action[:n].copy(),
            "reward": self.reward[:n].copy(),
            "terminal": self.terminal[:n].copy(),
            "padding": self.padding[:n].copy(),
        }

    def load_state_dict(self, state: dict) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(f"replay capacity {state['capacity']} in checkpoint, {self.capacity} in config")
        n = self.size = state["size"]
        self.cursor = state["cursor"]
        for key in ("obs", "next_obs", "action", "reward", "terminal", "padding"):
            getattr(self, key)[:n] = state[key]
