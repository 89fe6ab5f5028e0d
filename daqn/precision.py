"""The arithmetic of the conv networks' training (`precision`): fp32, or bf16 where the CPU has it.

`bf16` runs the forward passes of the DQN update and of pretraining under autocast (bfloat16
matrix and convolution kernels: AMX / AVX-512 bf16 on this CPU, tensor cores on a GPU), with the
weights in channels-last, the layout oneDNN's bf16 convolutions want (an NHWC observation
arrives in it already). The weights stay fp32 (the optimiser updates fp32 masters) and the losses
are computed in fp32 (autocast's own rule for MSE, Huber and cross-entropy); backward runs
outside the autocast region. Networks of dense layers alone keep their written-out fp32 path
(daqn.dense): `bf16` changes nothing there.
"""

import contextlib
from collections.abc import Callable
from contextlib import AbstractContextManager
from functools import partial
from typing import TypeVar

import torch
from torch import nn

from daqn.errors import ConfigError

PRECISIONS = ("fp32", "bf16")
Forward = Callable[[], AbstractContextManager]
M = TypeVar("M", bound=nn.Module)


def check(precision: str) -> None:
    if precision not in PRECISIONS:
        raise ConfigError(f"precision={precision!r}; valid: {', '.join(PRECISIONS)}")


def forward(precision: str, device: torch.device) -> Forward:
    """The context a training forward pass runs in."""
    if precision == "fp32":
        return contextlib.nullcontext
    return partial(torch.autocast, device_type=device.type, dtype=torch.bfloat16)


def prepare(module: M, precision: str) -> M:
    """A conv network's weights in channels-last under bf16 (in place; parameters stay the same objects)."""
    if precision == "bf16" and any(isinstance(m, nn.Conv2d | nn.ConvTranspose2d) for m in module.modules()):
        module.to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # a documented keyword its stubs lack
    return module
