"""Greedy evaluation on separately seeded environments."""

import numpy as np
import torch
from omegaconf import DictConfig
from torch import nn

from daqn import envs


class GreedyEpisodes:
    """Mean and std of the return of `episodes` greedy episodes, run side by side in a vector env.

    The same start seeds are used at every evaluation, so curves compare policies, not luck.
    """

    def __init__(self, env_cfg: DictConfig, episodes: int, seed: int):
        self.envs = envs.make_vec(env_cfg, episodes)
        self.seeds = [seed + i for i in range(episodes)]

    @torch.no_grad()
    def __call__(self, qnet: nn.Module) -> dict[str, float]:
        device = next(qnet.parameters()).device
        obs, _ = self.envs.reset(seed=self.seeds)
        returns = np.zeros(len(self.seeds))
        done = np.zeros(len(self.seeds), dtype=bool)
        while not done.all():
            actions = qnet(torch.as_tensor(obs, device=device)).argmax(dim=1).cpu().numpy()
            obs, reward, terminated, truncated, _ = self.envs.step(actions)
            returns += np.where(done, 0.0, reward)
            done |= terminated | truncated
        return {"eval/reward": float(returns.mean()), "eval/reward_std": float(returns.std())}

    def close(self) -> None:
        self.envs.close()
