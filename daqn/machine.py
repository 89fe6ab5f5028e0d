"""Which machine a run ran on. The same seed takes another path on another CPU (oneDNN picks its
kernels per instruction set), so every DQN run records its CPU, instruction-set level, GPU and
library versions, and a verdict says which machines its runs came from."""

import functools
import platform
from pathlib import Path

import numpy as np
import torch

from daqn.study.naming import CPU_TAG, GPU_TAG, ISA_TAG


@functools.cache
def _cpuinfo() -> tuple[str, set[str]]:
    """The CPU's model name and flags, from /proc/cpuinfo where there is one."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor() or platform.machine(), set()
    fields = dict(line.split(":", 1) for line in text.splitlines() if ":" in line)
    fields = {k.strip(): v.strip() for k, v in fields.items()}
    return fields.get("model name", platform.machine()), set(fields.get("flags", "").split())


def isa() -> str:
    """The widest instruction set torch's CPU kernels use here, AMX named where the CPU has it."""
    _, flags = _cpuinfo()
    level = torch.backends.cpu.get_cpu_capability()  # DEFAULT, AVX2, AVX512 (torch's dispatch level)
    return f"{level}+AMX" if "amx_tile" in flags else level


def tags(device: torch.device) -> dict[str, str]:
    tags = {CPU_TAG: _cpuinfo()[0], ISA_TAG: isa(), "machine.torch": torch.__version__, "machine.numpy": np.__version__}
    if device.type == "cuda":
        tags[GPU_TAG] = torch.cuda.get_device_name(device)
    return tags
