"""Greedy evaluation on data the agent does not train on.

Episodic envs (CartPole): returns of greedy episodes on separately seeded envs.
The RPS game: the greedy win ratio over test trials drawn from the held-out test split.
Each training seed evaluates on its own block of episode seeds (or trials), disjoint from every
other seed's, and the same block for every method of that seed, so methods stay paired.
"""

from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig
from torch import nn

from daqn import envs
from daqn.data.images import HANDS
from daqn.envs.rps import outcome
from daqn.nets import evaluating


def episode_seeds(seed: int, episodes: int, offset: int) -> list[int]:
    """Start seeds of the evaluation episodes of training seed `seed`: block `seed` of size `episodes`."""
    start = offset + seed * episodes
    return list(range(start, start + episodes))


class GreedyEpisodes:
    """Mean and std of the return of `episodes` greedy episodes, run side by side in a vector env.

    The same start seeds are used at every evaluation, so curves compare policies, not luck.
    """

    def __init__(self, env_cfg: DictConfig, seeds: list[int]):
        self.envs = envs.make_vec(env_cfg, len(seeds))
        self.seeds = seeds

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

    def artifacts(self, qnet: nn.Module, out: Path) -> list[Path]:
        return []

    def close(self) -> None:
        self.envs.close()


@torch.no_grad()
def greedy_hands(qnet: nn.Module, images: np.ndarray, batch: int = 256) -> np.ndarray:
    device = next(qnet.parameters()).device
    with evaluating(qnet):
        chosen = [qnet(torch.as_tensor(np.asarray(images[i : i + batch]), device=device)).argmax(dim=1).cpu().numpy()
                  for i in range(0, len(images), batch)]
    return np.concatenate(chosen)


class WinRatio:
    """Greedy win ratio over `trials` rounds whose opponents are test-split hand images.

    The trials (which test image, in which order) are fixed by `seed`, so every evaluation
    of every method of one training seed plays the same rounds.
    """

    def __init__(self, env_cfg: DictConfig, trials: int, seed: int):
        images, labels = envs.image_set(env_cfg).split("test", HANDS)
        if len(images) == 0:
            raise ValueError("the test split holds no hand images to evaluate on")
        pick = np.random.default_rng(seed).integers(len(images), size=trials)
        self.unique, self.inverse = np.unique(pick, return_inverse=True)  # each image is classified once
        self.images, self.opponents = images[self.unique], labels[pick]

    def _chosen(self, qnet: nn.Module) -> np.ndarray:
        return greedy_hands(qnet, self.images)[self.inverse]

    def __call__(self, qnet: nn.Module) -> dict[str, float]:
        result = outcome(self.opponents, self._chosen(qnet))
        return {"eval/win_ratio": float((result == 1).mean()), "eval/draw_ratio": float((result == 0).mean()),
                "eval/reward": float(result.mean())}

    def confusion(self, qnet: nn.Module) -> np.ndarray:
        """Counts of (opponent's hand, chosen hand) over the trials."""
        counts = np.zeros((3, 3), dtype=np.int64)
        np.add.at(counts, (self.opponents, self._chosen(qnet)), 1)
        return counts

    def artifacts(self, qnet: nn.Module, out: Path) -> list[Path]:
        counts = self.confusion(qnet)
        path = out / "confusion.csv"
        rows = [",".join(["opponent\\chosen", *HANDS])] + [",".join([h, *map(str, row)]) for h, row in zip(HANDS, counts)]
        path.write_text("\n".join(rows) + "\n")
        return [path]

    def close(self) -> None:
        pass


def for_env(cfg: DictConfig) -> GreedyEpisodes | WinRatio:
    if cfg.env.name == "rps":
        return WinRatio(cfg.env, cfg.eval.trials, cfg.eval.seed_offset + cfg.seed)
    return GreedyEpisodes(cfg.env, episode_seeds(cfg.seed, cfg.eval.episodes, cfg.eval.seed_offset))
