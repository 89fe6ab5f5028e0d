"""Policies that ignore what they see, as Q-networks an evaluator can play: the floors a trained agent must clear."""

import torch
from torch import nn


class UniformQ(nn.Module):
    """Q values drawn uniformly at random for every observation: argmax is a uniform random action."""

    def __init__(self, n_actions: int, seed: int):
        super().__init__()
        self.n_actions = n_actions
        self.anchor = nn.Parameter(torch.zeros(0))  # tells evaluators the device
        self.generator = torch.Generator().manual_seed(seed)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.rand(len(obs), self.n_actions, generator=self.generator)


class ConstantQ(nn.Module):
    """Q values that put one action first for every observation: the policy that always plays it."""

    def __init__(self, n_actions: int, action: int):
        super().__init__()
        self.q = nn.Parameter(nn.functional.one_hot(torch.tensor(action), n_actions).float(), requires_grad=False)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.q.expand(len(obs), -1)
