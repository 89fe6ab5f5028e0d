"""A disk cache of named arrays, keyed by everything that changes their content."""

import hashlib
import json
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np


def digest(key: dict) -> str:
    """The name of `key`'s cache entry, less its source: also the data set's digest in MLflow."""
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def cached_arrays(folder: Path, key: dict, build: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The arrays `build()` returns, stored once per `key` under `folder`; `images` comes back memory-mapped."""
    entry = folder / f"{key['source']}-{digest(key)}"
    if not entry.exists():
        arrays = build()
        folder.mkdir(parents=True, exist_ok=True)
        # Written aside, then renamed into place: a crash or a parallel job never sees half an entry.
        staging = Path(tempfile.mkdtemp(prefix=entry.name + ".", dir=folder))
        for name, array in arrays.items():
            np.save(staging / f"{name}.npy", array)
        (staging / "key.json").write_text(json.dumps(key, indent=1))
        try:
            staging.rename(entry)
        except OSError:  # another job finished the same entry first
            shutil.rmtree(staging)
    return {p.stem: np.load(p, mmap_mode="r" if p.stem == "images" else None) for p in entry.glob("*.npy")}
