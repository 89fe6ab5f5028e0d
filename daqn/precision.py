"""The arithmetic of the conv networks' training (`precision`): fp32, or bf16 where the CPU has it.

`bf16` runs the forward passes of the DQN update and of pretraining under autocast (bfloat16
matrix and convolution kernels: AMX / AVX-512 bf16 on this CPU, tensor cores on a GPU), with the
weights in channels-last, the layout oneDNN's bf16 convolutions want (an NHWC observation
arrives in it already). The weights stay fp32 (the optimiser updates fp32 masters) and the losses
are computed in fp32 (autocast's own rule for MSE, Huber and cross-entropy); backward runs
outside the autocast region. Networks of dense layers alone keep their written-out fp32 path
(daqn.dense): `bf16` changes nothing there.

Only hardware with bfloat16 units gains: elsewhere oneDNN emulates it, and a conv DQN step was
7-10x slower than fp32 on an AVX2 CPU (benchmarks.speed, 2026-12-16), so a job warns (`warning`).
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


def check_precision(precision: str) -> None:
    if precision not in PRECISIONS:
        raise ConfigError(f"precision={precision!r}; valid: {', '.join(PRECISIONS)}")


def native(device: torch.device) -> bool:
    """Whether `device` computes bfloat16 in hardware: a GPU that does, a CPU with AMX or AVX-512 bf16."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported(including_emulation=False)
    # torch.cpu's probes of the CPU's instruction sets (private names, public since PyTorch 2.3)
    return torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()


def warning(precision: str, device: torch.device, network: nn.Module) -> str | None:
    """What a job says before it trains a conv network in bf16 on a device that would emulate it, or None."""
    if precision != "bf16" or not convolutional(network) or native(device):
        return None
    if device.type == "cpu":
        where = f"this CPU ({torch.backends.cpu.get_cpu_capability()}), which has neither AMX nor AVX-512 bf16"
    else:
        where = f"{device}, which has no bfloat16 arithmetic"
    return f"precision=bf16 on {where}: it is emulated, several times slower than precision=fp32"


def forward(precision: str, device: torch.device) -> Forward:
    """The context a training forward pass runs in."""
    if precision == "fp32":
        return contextlib.nullcontext
    return partial(torch.autocast, device_type=device.type, dtype=torch.bfloat16)


def convolutional(module: nn.Module) -> bool:
    return any(isinstance(m, nn.Conv2d | nn.ConvTranspose2d) for m in module.modules())


def prepare(module: M, precision: str) -> M:
    """A conv network's weights in channels-last under bf16 (in place; parameters stay the same objects)."""
    if precision == "bf16" and convolutional(module):
        module.to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # a documented keyword its stubs lack
    return module
