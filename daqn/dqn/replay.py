"""Experience replay over preallocated arrays (observations keep their own dtype).

Two sampling rules (`semantics.sampling`):
- `uniform`: indices drawn with replacement over every stored transition.
- `keras_rl`: keras-rl's SequentialMemory.sample: distinct indices while there are enough,
  never the newest transition (keras-rl has not stored its next state yet), and an index that
  lands on a padding entry is redrawn (with replacement, so a batch may repeat one).

Padding entries are what keras-rl's post-episode `backward(0., terminal=False)` stores: they
take a slot of the capacity and are never returned, as keras-rl's own memory never returns one
(driven RPS-style and CartPole-style, it returned no bad sample in about 108k draws).

Two memories: `ReplayMemory` stores each transition's observation and next observation whole;
`FrameReplay`, for observations that stack the last K frames (Atari), stores each frame once
and rebuilds both stacks from indices, as keras-rl's SequentialMemory and DQN Zoo do.

Where the observations live (`storage`): host arrays (numpy), or tensors on a device (a GPU's memory,
the uint8 frames as the env gives them), where a batch is gathered by indices without copying
observations across. The indices, padding and terminal flags stay on the host either way: the same
draws give the same batches, bit for bit.
"""

from collections.abc import Callable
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
    next_obs: torch.Tensor | None  # None when no row bootstraps (one-step games): nothing would read it
    terminal: torch.Tensor  # float32: 1 = the target does not bootstrap
    bootstraps: bool = True  # whether any row bootstraps, known on the host (asking the device would wait for it)


class Replay:
    """The ring of slots both memories share: per-transition fields, padding, and the sampling rule."""

    newest_sampled = True  # whether `uniform` may return the newest slot (its next state is stored with it)

    def __init__(self, capacity: int, sampling: str, storage: torch.device | None = None):
        if sampling not in SAMPLING:
            raise ConfigError(f"semantics.sampling={sampling!r}; valid: {', '.join(SAMPLING)}")
        self.capacity = int(capacity)
        self.sampling = sampling
        self.storage = storage  # None: observations in host arrays; else tensors on this device
        self.action = np.zeros(self.capacity, dtype=np.int64)
        self.reward = np.zeros(self.capacity, dtype=np.float32)
        self.terminal = np.zeros(self.capacity, dtype=np.float32)  # 1 = the target does not bootstrap
        self.padding = np.zeros(self.capacity, dtype=bool)
        self.size = 0
        self.cursor = 0

    def _observations(self, shape: tuple[int, ...], dtype: np.dtype):
        """A zeroed array of `shape` where this memory keeps observations."""
        if self.storage is None:
            return np.zeros(shape, dtype=dtype)
        return torch.zeros(shape, dtype=torch.from_numpy(np.zeros(0, dtype)).dtype, device=self.storage)

    def _put(self, observation) -> object:
        """An observation as the storage holds it (one small copy to a device per stored frame)."""
        return observation if self.storage is None else torch.as_tensor(np.asarray(observation)).to(self.storage)

    def _at(self, slots: np.ndarray):
        """Indices into the observations: numpy on the host, a tensor on the storage's device."""
        return slots if self.storage is None else torch.from_numpy(slots).to(self.storage)

    def _advance(self) -> int:
        i = self.cursor
        self.cursor = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        return i

    def _slots(self, logical: np.ndarray) -> np.ndarray:
        """Array slots of logical positions (0 = the oldest entry)."""
        return (self.cursor - self.size + logical) % self.capacity

    def _logical(self, batch_size: int, rng: np.random.Generator, low: int = 0) -> np.ndarray:
        """Logical positions of a batch, in [low, size), by the sampling rule; never padding."""
        newest_out = self.sampling == "keras_rl" or not self.newest_sampled
        span = self.size - newest_out - low
        if span < 1:
            raise ValueError(f"the replay holds no transition to sample yet ({self.size} entries)")
        if self.sampling == "keras_rl" and span >= batch_size:
            logical = rng.choice(span, size=batch_size, replace=False)
        else:  # keras-rl too falls back to drawing with replacement while the memory is small
            logical = rng.integers(0, span, size=batch_size)
        logical += low
        while (bad := self.padding[self._slots(logical)]).any():
            logical[bad] = low + rng.integers(0, span, size=int(bad.sum()))
        return logical

    def add(self, obs, action: int, reward: float, next_obs, terminal: bool) -> None:
        raise NotImplementedError

    def end_episode(self, next_obs, padding: bool) -> None:
        """An episode ended after the newest transition; `padding` stores keras-rl's padding entry."""
        raise NotImplementedError

    def sample(self, batch_size: int, rng: np.random.Generator, device: torch.device) -> Batch:
        raise NotImplementedError

    def _batch(self, obs: np.ndarray, idx: np.ndarray, next_obs: Callable[[], np.ndarray], device: torch.device) -> Batch:
        """The batch of slots `idx`; `next_obs` gathers their next observations, if any row bootstraps."""
        terminal = self.terminal[idx]
        bootstraps = bool((terminal == 0).any())
        obs_t, action, reward, terminal_t = (
            torch.as_tensor(a).to(device) for a in (obs, self.action[idx], self.reward[idx], terminal)
        )
        next_obs_t = torch.as_tensor(next_obs()).to(device) if bootstraps else None
        return Batch(obs_t, action, reward, next_obs_t, terminal_t, bootstraps=bootstraps)

    def __len__(self) -> int:
        return self.size

    @property
    def nbytes(self) -> int:
        """Bytes the memory's arrays take at full capacity."""
        return sum(a.nbytes for a in vars(self).values() if isinstance(a, (np.ndarray, torch.Tensor)))

    _STORED: tuple[str, ...] = ("action", "reward", "terminal", "padding")

    def state_dict(self) -> dict:
        """The stored entries as host arrays, wherever they live (a checkpoint reads the same either way)."""
        n = self.size
        return {"capacity": self.capacity, "size": n, "cursor": self.cursor} | {
            key: _host(getattr(self, key)[:n]) for key in self._STORED
        }

    def load_state_dict(self, state: dict) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(f"replay capacity {state['capacity']} in checkpoint, {self.capacity} in config")
        n = self.size = state["size"]
        self.cursor = state["cursor"]
        for key in self._STORED:
            stored = getattr(self, key)
            stored[:n] = state[key] if isinstance(stored, np.ndarray) else torch.as_tensor(state[key]).to(stored.device)


def _host(entries) -> np.ndarray:
    return entries.cpu().numpy().copy() if isinstance(entries, torch.Tensor) else entries.copy()


class ReplayMemory(Replay):
    _STORED = (*Replay._STORED, "obs", "next_obs")

    def __init__(self, capacity: int, obs_shape: tuple[int, ...], obs_dtype: np.dtype, sampling: str = "uniform", storage=None):
        super().__init__(capacity, sampling, storage)
        self.obs = self._observations((self.capacity, *obs_shape), obs_dtype)
        self.next_obs = self._observations((self.capacity, *obs_shape), obs_dtype)

    def add(self, obs, action: int, reward: float, next_obs, terminal: bool) -> None:
        i = self._advance()
        self.obs[i], self.action[i], self.reward[i] = self._put(obs), action, reward
        self.next_obs[i], self.terminal[i], self.padding[i] = self._put(next_obs), float(terminal), False

    def add_padding(self) -> None:
        self.padding[self._advance()] = True

    def end_episode(self, next_obs, padding: bool) -> None:
        if padding:
            self.add_padding()

    def sample(self, batch_size: int, rng: np.random.Generator, device: torch.device) -> Batch:
        idx = self._slots(self._logical(batch_size, rng))
        at = self._at(idx)
        return self._batch(self.obs[at], idx, lambda: self.next_obs[at], device)


class FrameReplay(Replay):
    """Observations (H, W, K) that stack the last K frames on the last axis, each frame stored once.

    Slot i holds the newest frame of transition i's observation; its next observation is the stack
    ending at slot i + 1, which is the next transition of the episode or, at an episode end, an
    entry holding the final observation's frame (a padding entry: keras-rl's, under `keras_rl`).
    Those end entries are the only padding, so they also mark where episodes start: frames at or
    before one belong to an earlier episode and read as zeros, as the env's zero-padded stack shows them.
    """

    newest_sampled = False  # the newest transition's next frame is not stored yet
    _STORED = (*Replay._STORED, "frames")

    def __init__(self, capacity: int, obs_shape: tuple[int, ...], obs_dtype: np.dtype, sampling: str = "uniform", storage=None):
        super().__init__(capacity, sampling, storage)
        *frame_shape, self.stack = obs_shape
        self.frames = self._observations((self.capacity, *frame_shape), obs_dtype)

    def add(self, obs, action: int, reward: float, next_obs, terminal: bool) -> None:
        i = self._advance()
        self.frames[i], self.action[i], self.reward[i] = self._put(np.asarray(obs)[..., -1]), action, reward
        self.terminal[i], self.padding[i] = float(terminal), False

    def end_episode(self, next_obs, padding: bool) -> None:
        """The final observation's frame, which the episode's last transition needs as its next state."""
        i = self._advance()
        self.frames[i], self.padding[i] = self._put(np.asarray(next_obs)[..., -1]), True

    def _stacks(self, logical: np.ndarray):
        """The (B, H, W, K) observations ending at `logical`, zeros before each episode's first frame
        (which frames to keep is worked out on the host; the frames are gathered where they live)."""
        back = logical[:, None] - (self.stack - 1) + np.arange(self.stack)  # (B, K), oldest frame first
        slots = self._slots(back)
        # Frame j belongs to the newest frame's episode unless an episode end lies at j or after it,
        # before the newest (which may itself be its episode's end entry).
        ended = self.padding[slots[:, :-1]]
        ended_since = np.flip(np.logical_or.accumulate(np.flip(ended, 1), 1), 1)
        keep = np.concatenate([~ended_since, np.ones((len(logical), 1), bool)], 1) & (back >= 0)
        if self.storage is None:
            return np.moveaxis(self.frames[slots] * keep[:, :, None, None].astype(self.frames.dtype), 1, -1)
        mask = self._at(keep[:, :, None, None]).to(self.frames.dtype)
        return torch.movedim(self.frames[self._at(slots)] * mask, 1, -1)

    def sample(self, batch_size: int, rng: np.random.Generator, device: torch.device) -> Batch:
        # Once the ring has wrapped, the oldest K - 1 slots' earlier frames are overwritten: not sampled.
        low = self.stack - 1 if self.size == self.capacity else 0
        logical = self._logical(batch_size, rng, low)
        return self._batch(self._stacks(logical), self._slots(logical), lambda: self._stacks(logical + 1), device)


def make(
    capacity: int,
    obs_shape: tuple[int, ...],
    obs_dtype: np.dtype,
    sampling: str,
    frame_stack: int,
    storage: torch.device | None = None,
) -> Replay:
    """The memory for an env's observations: FrameReplay when they stack `frame_stack` > 1 frames;
    observations on the host, or on device `storage`."""
    if frame_stack > 1:
        if obs_shape[-1] != frame_stack:
            raise ConfigError(f"env.frame_stack={frame_stack} but observations have shape {obs_shape} (stack last)")
        return FrameReplay(capacity, obs_shape, obs_dtype, sampling, storage)
    return ReplayMemory(capacity, obs_shape, obs_dtype, sampling, storage)


STORAGE = ("auto", "host", "device")


def storage_for(choice: str, device: torch.device) -> torch.device | None:
    """Where `replay_storage=choice` keeps observations for training on `device`: auto puts them on a GPU
    and keeps them on the host for a CPU (where host arrays are the device's memory already)."""
    if choice not in STORAGE:
        raise ConfigError(f"replay_storage={choice!r}; valid: {', '.join(STORAGE)}")
    if choice == "device" or (choice == "auto" and device.type != "cpu"):
        return device
    return None


def bytes_per_transition(obs_shape: tuple[int, ...], obs_dtype: np.dtype, frame_stack: int) -> int:
    """What `make` stores per slot: the observations (twice, or one frame of a stack) and the fields."""
    item = np.dtype(obs_dtype).itemsize
    observations = 2 * int(np.prod(obs_shape)) * item if frame_stack <= 1 else int(np.prod(obs_shape[:-1])) * item
    return observations + 8 + 4 + 4 + 1  # action int64, reward and terminal float32, padding bool


def check_fits(
    capacity: int, obs_shape: tuple[int, ...], obs_dtype: np.dtype, frame_stack: int, available: int, replicates: int = 1
) -> None:
    """Refuse a memory of `capacity` slots (one for each of `replicates` seeds trained in one process) that needs more
    than `available` bytes, naming the sizes."""
    per = bytes_per_transition(obs_shape, obs_dtype, frame_stack)
    if replicates > 1 and replicates * capacity * per > available:
        raise ConfigError(
            f"launch.seeds_per_process={replicates}: {replicates} replays of agent.memory={capacity} need about "
            f"{replicates * capacity * per / 2**30:.1f} GiB; this machine has {available / 2**30:.1f} GiB available: "
            f"at most launch.seeds_per_process={max(1, available // (capacity * per))}"
        )
    if capacity * per > available:
        raise ConfigError(
            f"agent.memory={capacity} needs about {capacity * per / 2**30:.1f} GiB ({per:,} bytes per transition); "
            f"this machine has {available / 2**30:.1f} GiB available: at most agent.memory={available // per:,}"
        )
