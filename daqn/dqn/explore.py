"""Exploration policies with keras-rl's semantics (rl/policy.py); the test policy is greedy."""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from omegaconf import DictConfig

from daqn.errors import ConfigError, number_in

KINDS = ("boltzmann", "eps_greedy")


def check_exploration(cfg: DictConfig) -> None:
    """Refuse an unknown policy or settings it cannot act with (`agent.exploration`)."""
    if cfg.kind not in KINDS:
        raise ConfigError(f"agent.exploration.kind={cfg.kind!r}; valid: {', '.join(KINDS)}")
    if cfg.kind == "boltzmann":
        number_in(cfg.tau, "agent.exploration.tau", 1e-12, float("inf"))
    else:
        for key in ("eps_start", "eps_end"):
            number_in(cfg[key], f"agent.exploration.{key}", 0.0, 1.0)


def boltzmann_probabilities(q: np.ndarray, tau: float, clip: tuple[float, float]) -> np.ndarray:
    """keras-rl BoltzmannQPolicy: p ∝ exp(clip(q / tau)); the clip keeps exp finite."""
    weights = np.exp(np.clip(q.astype(np.float64) / tau, clip[0], clip[1]))
    return weights / weights.sum()


def linear_schedule(start: float, end: float, steps: int, step: int) -> float:
    """keras-rl LinearAnnealedPolicy: from `start` to `end` over `steps`, then held at `end`."""
    if steps <= 0:
        return end
    return start + (end - start) * min(step, steps) / steps


@dataclass
class Explorer:
    cfg: DictConfig

    def __post_init__(self):
        check_exploration(self.cfg)
        # Plain values: `act` runs every step, and a config lookup costs microseconds.
        self.boltzmann = self.cfg.kind == "boltzmann"
        if self.boltzmann:
            self.tau, self.clip = float(self.cfg.tau), (float(self.cfg.clip[0]), float(self.cfg.clip[1]))
        else:
            self.schedule = (float(self.cfg.eps_start), float(self.cfg.eps_end), int(self.cfg.eps_steps))

    def value(self, step: int) -> float:
        """The exploration parameter at `step`: Boltzmann tau or epsilon."""
        if self.boltzmann:
            return self.tau
        return linear_schedule(*self.schedule, step)

    def act(self, q_values: Callable[[], np.ndarray], n_actions: int, step: int, rng: np.random.Generator) -> int:
        """The action at `step`; `q_values` is called only when the choice needs them (not for an
        epsilon-greedy random action, which then costs no forward pass)."""
        if self.boltzmann:
            p = boltzmann_probabilities(q_values(), self.tau, self.clip)
            return int(rng.choice(n_actions, p=p))
        if rng.random() < self.value(step):
            return int(rng.integers(n_actions))
        return int(np.argmax(q_values()))
