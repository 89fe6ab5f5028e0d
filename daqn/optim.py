"""Optimisers by name, shared by every trainer (DQN, auto-encoder, pre-experiment classifiers)."""

import inspect
import math
import shutil
from collections.abc import Callable, Iterable, Mapping

import torch

from daqn.errors import ConfigError

OPTIMIZERS: dict[str, Callable[..., torch.optim.Optimizer]] = {
    "adam": torch.optim.Adam,
    "sgd": torch.optim.SGD,
    "rmsprop": torch.optim.RMSprop,
}


FUSED = {"adam", "sgd"}


# Set by `make` itself, not by a config's `optimizer_options`
OWN_ARGUMENTS = ("params", "lr", "fused", "foreach")


def options_of(name: str) -> list[str]:
    """The keyword arguments of optimiser `name` that a config may set (`optimizer_options`)."""
    return [p for p in inspect.signature(OPTIMIZERS[name]).parameters if p not in OWN_ARGUMENTS]


def check_optimizer(name: str, lr: object, where: str, options: Mapping | None = None) -> None:
    """Refuse an unknown optimiser, a learning rate that is not a positive, finite number, or an option the
    optimiser does not take; `where` names the config section."""
    if name not in OPTIMIZERS:
        raise ConfigError(f"{where}.optimizer={name!r}; valid: {', '.join(OPTIMIZERS)}")
    if isinstance(lr, bool) or not isinstance(lr, (int, float)) or not 0 < lr < math.inf:
        raise ConfigError(f"{where}.lr={lr!r}; it must be a positive, finite number")
    unknown = sorted(set(options or {}) - set(options_of(name)))
    if unknown:
        valid = ", ".join(options_of(name))
        raise ConfigError(f"{where}.optimizer_options.{unknown[0]}: {name} has no such option; valid: {valid}")


def make(
    name: str,
    params: Iterable[torch.Tensor],
    lr: float,
    where: str = "optimizer",
    options: Mapping | None = None,
    compiled: bool = False,
) -> torch.optim.Optimizer:
    """The optimiser over the trainable parameters only (frozen transferred layers stay as copied), with
    PyTorch's defaults but where `options` (a config's `optimizer_options`) says otherwise; `compiled`:
    an optimiser without a fused kernel takes its step under torch.compile (`compile_optimizer`)."""
    check_optimizer(name, lr, where, options)
    # One kernel per step over all tensors, not a Python loop over them (CPU's default): fused where
    # PyTorch has it (Adam, SGD; a third of foreach's time on a small network, rounding in the last
    # bits differently), else foreach (the loop's arithmetic, bit for bit).
    kernel = {"fused": True} if name in FUSED else {"foreach": True}
    optimizer = OPTIMIZERS[name]([p for p in params if p.requires_grad], lr=lr, **kernel, **dict(options or {}))
    if compiled and name not in FUSED:
        # foreach still passes over the weights once per operation (centered RMSprop: about nine);
        # inductor fuses them into one loop: a MinAtar DQN step 5.9 -> 5.1 ms (benchmarks.speed --only levers).
        optimizer.step = torch.compile(optimizer.step)  # type: ignore[method-assign, assignment]
    return optimizer


def check_compiler() -> None:
    """torch.compile on a CPU builds C++ with the compiler inductor is set to ($CXX, else g++): refuse
    before any work without one."""
    from torch._inductor import config as inductor

    compiler = inductor.cpp.cxx[-1]
    if shutil.which(compiler) is None:
        raise ConfigError(f"compile_optimizer=true needs a C++ compiler for torch.compile; {compiler!r} is not on PATH")


def descend(optimizer: torch.optim.Optimizer, loss: torch.Tensor) -> float:
    """One gradient step on `loss` (gradients reset first); the loss's value."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    return loss.item()
