"""A disk cache of named arrays, keyed by everything that changes their content.

Each entry keeps the SHA-256 of every array file (`digests.json`): an entry that was cut short,
emptied or changed on disk is detected when it is read, set aside and built again.
"""

import fcntl
import json
import logging
import shutil
import tempfile
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from daqn.paths import file_sha256, json_digest

log = logging.getLogger(__name__)
DIGESTS = "digests.json"


def digest(key: dict) -> str:
    """The name of `key`'s cache entry, less its source: also the data set's digest in MLflow."""
    return json_digest(key, 16)


def _intact(entry: Path) -> bool:
    """Whether every array file of `entry` is the one written (its digest matches)."""
    try:
        expected = json.loads((entry / DIGESTS).read_text())
        found = {p.name for p in entry.glob("*.npy")}
        return found == set(expected) and all(file_sha256(entry / name) == sha for name, sha in expected.items())
    except (OSError, ValueError):
        return False


def _write(folder: Path, entry: Path, key: dict, arrays: dict[str, np.ndarray]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    # Written aside, then renamed into place: a crash or a parallel job never sees half an entry.
    staging = Path(tempfile.mkdtemp(prefix=entry.name + ".", dir=folder))
    for name, array in arrays.items():
        np.save(staging / f"{name}.npy", array)
    (staging / "key.json").write_text(json.dumps(key, indent=1))
    (staging / DIGESTS).write_text(json.dumps({p.name: file_sha256(p) for p in sorted(staging.glob("*.npy"))}, indent=1))
    try:
        staging.rename(entry)
    except OSError:  # another job finished the same entry first
        shutil.rmtree(staging)


@contextmanager
def _one_builder(folder: Path, entry: Path) -> Iterator[None]:
    """While held, no other process on this machine builds or checks `entry`: two jobs that need the same image set
    build it once, the second waiting for the first (an OS lock, released when its holder ends, however it ends)."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / f"{entry.name}.lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            log.info("another job is building %s: waiting for it rather than building it twice", entry.name)
            fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def cached_arrays(folder: Path, key: dict, build: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The arrays `build()` returns, stored once per `key` under `folder`; `images` comes back memory-mapped."""
    entry = folder / f"{key['source']}-{digest(key)}"
    with _one_builder(folder, entry):
        _ensure(folder, entry, key, build)
        try:
            return _read(entry)
        except (OSError, ValueError) as error:  # its digests match, but it holds no plain arrays (a pickled object)
            _set_aside(entry, f"its files are not plain arrays: {error}")
            _write(folder, entry, key, build())
            return _read(entry)


def _read(entry: Path) -> dict[str, np.ndarray]:
    """The entry's arrays, numbers only: an object array (which unpickling would build) is refused, never loaded."""
    return {p.stem: np.load(p, mmap_mode="r" if p.stem == "images" else None, allow_pickle=False) for p in entry.glob("*.npy")}


def _set_aside(entry: Path, why: str) -> None:
    damaged = entry.with_name(f"{entry.name}.damaged-{uuid.uuid4().hex[:8]}")
    log.warning("image cache entry %s is damaged (%s): set aside as %s, rebuilding", entry, why, damaged.name)
    entry.rename(damaged)


def _ensure(folder: Path, entry: Path, key: dict, build: Callable[[], dict[str, np.ndarray]]) -> None:
    if entry.exists() and not (entry / DIGESTS).exists():  # written before entries kept digests: adopted as it is
        (entry / DIGESTS).write_text(json.dumps({p.name: file_sha256(p) for p in sorted(entry.glob("*.npy"))}, indent=1))
    if entry.exists() and not _intact(entry):
        _set_aside(entry, "its files do not match their digests")
    if not entry.exists():
        _write(folder, entry, key, build())
