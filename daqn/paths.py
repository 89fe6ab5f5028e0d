"""Where DAQN keeps things, whatever the working directory: its configs and sweeps, the data cache, the local store;
and the one way a kept file, or a value, is fingerprinted."""

import hashlib
import json
import os
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent  # the project checkout (run.py, conf/, sweeps/)
CONF = ROOT / "conf"
SWEEPS = ROOT / "sweeps"


def cache(configured: str | None = None) -> Path:
    """`configured`, else $DAQN_CACHE, else <project>/.cache/daqn (where `make setup` puts MNIST)."""
    return Path(configured or os.environ.get("DAQN_CACHE") or ROOT / ".cache" / "daqn").expanduser()


def cores() -> int:
    """The CPU cores this process may use (its affinity, as a scheduler or container sets it)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def file_sha256(path: Path) -> str:
    """The SHA-256 of a file's bytes (read in chunks): how a kept file is known to be the one written."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def json_digest(value: object, length: int = 20) -> str:
    """The SHA-256 of a value's canonical JSON (sorted keys; anything else as its str), cut to `length`
    hex digits: every identity, reuse and cache key is one (their lengths are as first released, so
    stored keys still match: 16 for the corpus and the image cache, 20 for the rest)."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()[:length]


def new_token() -> str:
    """The `daqn_sweep_token` resolver (cached: one value per composed config, copied into its jobs')."""
    return uuid.uuid4().hex
