"""Uniform experience replay over preallocated arrays (observations keep their own dtype)."""

import numpy as np
import torch


class ReplayMemory:
    def __init__(self, capacity: int, obs_shape: tuple[int, ...], obs_dtype: np.dtype):
        self.capacity = int(capacity)
        self.obs = np.zeros((self.capacity, *obs_shape), dtype=obs_dtype)
        self.next_obs = np.zeros_like(self.obs)
        self.action = np.zeros(self.capacity, dtype=np.int64)
        self.reward = np.zeros(self.capacity, dtype=np.float32)
        # Only a true terminal stops bootstrapping; a time-limit end (truncation) does not.
        self.terminal = np.zeros(self.capacity, dtype=np.float32)
        self.size = 0
        self.cursor = 0

    def add(self, obs, action: int, reward: float, next_obs, terminated: bool) -> None:
        i = self.cursor
        self.obs[i], self.action[i], self.reward[i] = obs, action, reward
        self.next_obs[i], self.terminal[i] = next_obs, float(terminated)
        self.cursor = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator, device: torch.device) -> dict[str, torch.Tensor]:
        idx = rng.integers(0, self.size, size=batch_size)
        arrays = {
            "obs": self.obs[idx], "action": self.action[idx], "reward": self.reward[idx],
            "next_obs": self.next_obs[idx], "terminal": self.terminal[idx],
        }
        return {k: torch.from_numpy(v).to(device) for k, v in arrays.items()}

    def __len__(self) -> int:
        return self.size

    def state_dict(self) -> dict:
        n = self.size
        return {
            "capacity": self.capacity, "size": n, "cursor": self.cursor,
            "obs": self.obs[:n].copy(), "next_obs": self.next_obs[:n].copy(), "action": self.action[:n].copy(),
            "reward": self.reward[:n].copy(), "terminal": self.terminal[:n].copy(),
        }

    def load_state_dict(self, state: dict) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(f"replay capacity {state['capacity']} in checkpoint, {self.capacity} in config")
        n = self.size = state["size"]
        self.cursor = state["cursor"]
        for key in ("obs", "next_obs", "action", "reward", "terminal"):
            getattr(self, key)[:n] = state[key]
