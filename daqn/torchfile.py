"""Writing and reading the files DAQN keeps with torch (checkpoints, Q-networks, auto-encoder weights).

Writing: a full disk or an unwritable folder is said in one line, with the space left, not as a
C++ stream error. Reading runs no code from the file: `torch.load(weights_only=True)`, PyTorch's
restricted unpickler, which builds only tensors, containers and primitives, with exactly the numpy
types our checkpoints hold allowed besides (the replay's arrays, the RNG states' and counters'
numpy scalars). A file that asks for anything else (a planted payload) or that is cut short is
refused with one line naming it.
"""

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch

from daqn.errors import ConfigError, UnwritableFile

# What numpy arrays and scalars unpickle through: rebuilding them runs no code of the file's choosing.
NUMPY_GLOBALS = [
    np._core.multiarray._reconstruct,  # type: ignore[attr-defined]
    np._core.multiarray.scalar,  # type: ignore[attr-defined]
    np.ndarray,
    np.dtype,
    *(type(np.dtype(name)) for name in ("bool", "uint8", "int32", "int64", "uint64", "float32", "float64")),
]


class UnreadableFile(ConfigError):
    """A file that is not one DAQN wrote, is damaged, or asks to run code; it was not loaded."""


def load(path: Path, what: str) -> Any:
    """The contents of `path`, a `what` (e.g. "checkpoint") torch.save wrote, loaded with weights only."""
    try:
        with torch.serialization.safe_globals(NUMPY_GLOBALS):
            return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises UnpicklingError, RuntimeError, EOFError, ... for refused or cut files
        reason = str(error).strip().splitlines()[0][:200] if str(error).strip() else type(error).__name__
        raise UnreadableFile(
            f"{path} is not a {what} DAQN wrote, or it is damaged ({reason}); it was not loaded and nothing in it ran"
        ) from error


def save(obj: Any, path: Path, what: str) -> Path:
    """`obj` saved to `path` with torch.save; a failed write (full disk) raises UnwritableFile naming it."""
    try:
        torch.save(obj, path)
    except (RuntimeError, OSError) as error:
        path.unlink(missing_ok=True)  # no half-written file left to be mistaken for a whole one
        free = shutil.disk_usage(path.parent).free / 2**20
        raise UnwritableFile(
            f"could not write the {what} {path} ({str(error).splitlines()[0][:120]}); {free:.0f} MiB free there: "
            "free some space and run the same command again (the run resumes from its last checkpoint)"
        ) from error
    return path
