"""Optimisers by name, shared by every trainer (DQN, auto-encoder, pre-experiment classifiers)."""

import math
from collections.abc import Callable, Iterable

import torch

from daqn.errors import ConfigError

OPTIMIZERS: dict[str, Callable[..., torch.optim.Optimizer]] = {
    "adam": torch.optim.Adam,
    "sgd": torch.optim.SGD,
    "rmsprop": torch.optim.RMSprop,
}


FUSED = {"adam", "sgd"}


def check(name: str, lr: object, where: str) -> None:
    """Refuse an unknown optimiser or a learning rate that is not a positive, finite number; `where` names the config key."""
    if name not in OPTIMIZERS:
        raise ConfigError(f"{where}.optimizer={name!r}; valid: {', '.join(OPTIMIZERS)}")
    if isinstance(lr, bool) or not isinstance(lr, (int, float)) or not 0 < lr < math.inf:
        raise ConfigError(f"{where}.lr={lr!r}; it must be a positive, finite number")


def make(name: str, params: Iterable[torch.nn.Parameter], lr: float, where: str = "optimizer") -> torch.optim.Optimizer:
    """The optimiser over the trainable parameters only (frozen transferred layers stay as copied)."""
    check(name, lr, where)
    # One kernel per step over all tensors, not a Python loop over them (CPU's default): fused where
    # PyTorch has it (Adam, SGD; a third of foreach's time on a small network, rounding in the last
    # bits differently), else foreach (the loop's arithmetic, bit for bit).
    kernel = {"fused": True} if name in FUSED else {"foreach": True}
    return OPTIMIZERS[name]([p for p in params if p.requires_grad], lr=lr, **kernel)


def descend(optimizer: torch.optim.Optimizer, loss: torch.Tensor) -> float:
    """One gradient step on `loss` (gradients reset first); the loss's value."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    return loss.item()
