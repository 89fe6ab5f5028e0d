"""Greedy evaluation on episodes the agent does not train on.

An env's plug-in (daqn.envs) picks its evaluator: greedy episodes on separately seeded envs
(the default, here), or its own (the RPS win ratio on held-out images). Each training seed
evaluates on its own block of episode seeds, disjoint from every other seed's and the same
for every method of that seed, so methods stay paired.
"""

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from daqn import dense


class Evaluator(Protocol):
    """Scores a Q-network's greedy policy; `eval/reward` is the headline metric of every env."""

    def __call__(self, qnet: nn.Module) -> dict[str, float]: ...

    def artifacts(self, qnet: nn.Module, out: Path) -> list[Path]:
        """Files that explain the final score (written to `out`), logged with the run."""
        ...

    def close(self) -> None: ...


def episode_seeds(seed: int, episodes: int, offset: int) -> list[int]:
    """Start seeds of the evaluation episodes of training seed `seed`: block `seed` of size `episodes`."""
    start = offset + seed * episodes
    return list(range(start, start + episodes))


CHUNK = 100  # episodes played side by side at most: any eval.episodes fits in memory, 100 at a time


class GreedyEpisodes:
    """Mean and std of the return of greedy episodes, one per seed, run side by side in vector envs
    of at most `chunk` envs (`make_vec(n)` makes one of n; one is made per size and kept).

    The same start seeds are used at every evaluation, so curves compare policies, not luck.
    With `epsilon` > 0 each action is a uniformly random one with that probability (keras-rl's
    v0.2.x test policy on Atari), drawn from the episode's own generator, seeded with its start seed,
    so that one episode played again alone (daqn.video.Episode, a film) takes the same actions.
    With `clipped_reward`, `eval/reward` sums the rewards clipped to [-1, 1], as keras-rl's test()
    summed them after the Atari example's processor (Breakout: bricks broken, the paper's unit),
    and `eval/score` sums the game's own points beside it.
    """

    def __init__(
        self,
        make_vec: Callable[[int], gym.vector.VectorEnv],
        seeds: list[int],
        epsilon: float = 0.0,
        clipped_reward: bool = False,
        chunk: int = CHUNK,
    ):
        self.make_vec, self.seeds, self.epsilon, self.clipped_reward = make_vec, seeds, epsilon, clipped_reward
        self.chunks = [seeds[i : i + chunk] for i in range(0, len(seeds), chunk)]
        self.vectors: dict[int, gym.vector.VectorEnv] = {}

    def _vector(self, size: int) -> gym.vector.VectorEnv:
        if size not in self.vectors:
            self.vectors[size] = self.make_vec(size)
        return self.vectors[size]

    def play(self, greedy: Callable[[np.ndarray], np.ndarray], seeds: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """The returns of the episodes started from `seeds`, as played and with rewards clipped to [-1, 1];
        `greedy`: the greedy actions of a batch of observations, one per episode."""
        envs = self._vector(len(seeds))
        obs, _ = envs.reset(seed=seeds)  # type: ignore[arg-type]  # gymnasium takes one seed per env
        returns, clipped = np.zeros(len(seeds)), np.zeros(len(seeds))
        done = np.zeros(len(seeds), dtype=bool)
        rngs = [np.random.default_rng(seed) for seed in seeds] if self.epsilon > 0 else []  # a greedy test draws none
        n_actions = int(envs.single_action_space.n)  # type: ignore[attr-defined]
        while not done.all():
            actions = greedy(obs)
            if self.epsilon > 0:  # each episode's draws in the order Episode.play makes them
                actions = np.array(
                    [rng.integers(n_actions) if rng.random() < self.epsilon else a for rng, a in zip(rngs, actions, strict=True)]
                )
            obs, reward, terminated, truncated, _ = envs.step(actions)
            returns += np.where(done, 0.0, reward)
            clipped += np.where(done, 0.0, np.clip(reward, -1.0, 1.0))
            done |= terminated | truncated
        return returns, clipped

    def metrics(self, returns: np.ndarray, clipped: np.ndarray) -> dict[str, float]:
        """The evaluation's metrics from its episodes' returns (as played, and clipped)."""
        if self.clipped_reward:
            return {
                "eval/reward": float(clipped.mean()),
                "eval/reward_std": float(clipped.std()),
                "eval/score": float(returns.mean()),
                "eval/score_std": float(returns.std()),
            }
        return {"eval/reward": float(returns.mean()), "eval/reward_std": float(returns.std())}

    @torch.no_grad()
    def returns(self, qnet: nn.Module) -> tuple[np.ndarray, np.ndarray]:
        """Every episode's return under `qnet`, as played and clipped to [-1, 1], in the order of `seeds`."""
        device, forward = next(qnet.parameters()).device, dense.forward_of(qnet)

        def greedy(obs: np.ndarray) -> np.ndarray:
            return forward(torch.as_tensor(obs, device=device)).argmax(dim=1).cpu().numpy()

        played = [self.play(greedy, chunk) for chunk in self.chunks]
        returns, clipped = (np.concatenate(parts) for parts in zip(*played, strict=True))
        return returns, clipped

    def __call__(self, qnet: nn.Module) -> dict[str, float]:
        return self.metrics(*self.returns(qnet))

    def artifacts(self, qnet: nn.Module, out: Path) -> list[Path]:
        return []

    def close(self) -> None:
        for envs in self.vectors.values():
            envs.close()


def played_episodes(evaluators: Sequence[object]) -> list[GreedyEpisodes]:
    """The GreedyEpisodes each evaluator plays (itself, or what a wrapper such as video.Filmed wraps), where it plays one."""
    return [inner for e in evaluators if isinstance(inner := getattr(e, "evaluator", e), GreedyEpisodes)]


GROUP_ENVS = 1000  # a lockstep group's episodes played side by side at most: its seeds' blocks, a part at a time


class Together:
    """A lockstep group's greedy evaluations (daqn.dqn.lockstep) played as one: every seed's episodes, from its own
    start seeds, in one vector env, their actions from one batched forward pass of the seeds' networks, so that a
    group tests at about one seed's cost per step of play. A seed's metrics are those its own evaluation computes
    from the same episodes, its network's greedy actions batched (equal but for float rounding). `evaluators` may
    wrap their GreedyEpisodes (`.evaluator`, as video.Filmed does): the wrapper's `scored(qnet, metrics)` follows."""

    def __init__(self, evaluators: Sequence[object], networks: Sequence[nn.Module]):
        self.wrappers, self.networks = list(evaluators), list(networks)
        self.episodes = played_episodes(evaluators)
        assert len(self.episodes) == len(self.wrappers), "GreedyEpisodes or a wrapper of one each (Together.of checks)"
        first = self.episodes[0]
        self.size = len(first.seeds)
        self.played = GreedyEpisodes(first.make_vec, [], first.epsilon, first.clipped_reward)  # vector envs by size

    @classmethod
    def of(cls, evaluators: Sequence[object], networks: Sequence[nn.Module]) -> "Together | None":
        """Together for two or more evaluators of the same GreedyEpisodes settings, each of one chunk; else None
        (each seed evaluates alone)."""
        episodes = played_episodes(evaluators)
        if len(episodes) < 2 or len(episodes) < len(evaluators):
            return None
        kinds = {(e.epsilon, e.clipped_reward, len(e.seeds), len(e.chunks)) for e in episodes}
        return cls(evaluators, networks) if len(kinds) == 1 and len(episodes[0].chunks) == 1 else None

    @torch.no_grad()
    def __call__(self, rows: Sequence[int], q_values: Callable[[Sequence[int], np.ndarray], np.ndarray]) -> dict[int, dict]:
        """The metrics of the seeds `rows` (indices into the evaluators); `q_values(rows, observations)`: their
        networks' Q-values of observations [rows, n, ...], as [rows, n, actions]."""
        scores: dict[int, dict] = {}
        per = max(1, GROUP_ENVS // self.size)
        for start in range(0, len(rows), per):
            part = list(rows[start : start + per])

            def greedy(obs: np.ndarray, part: list[int] = part) -> np.ndarray:
                q = q_values(part, obs.reshape(len(part), self.size, *obs.shape[1:]))
                return q.argmax(axis=-1).reshape(-1)

            returns, clipped = self.played.play(greedy, [s for k in part for s in self.episodes[k].seeds])
            for j, k in enumerate(part):
                block = slice(j * self.size, (j + 1) * self.size)
                metrics = self.episodes[k].metrics(returns[block], clipped[block])
                scored = getattr(self.wrappers[k], "scored", None)
                scores[k] = metrics if scored is None else scored(self.networks[k], metrics)
        return scores

    def close(self) -> None:
        self.played.close()
