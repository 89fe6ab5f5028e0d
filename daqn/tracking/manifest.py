"""A checkpoint's manifest (`checkpoint.json` beside `checkpoint.pt`): its DQN step and SHA-256,
so that a damaged copy is known before it is read (daqn.resume) and an older one never replaces a
newer (daqn.tracking.runs.upload)."""

import json
from pathlib import Path

from daqn.paths import file_sha256

CHECKPOINT = "checkpoint.pt"
MANIFEST = "checkpoint.json"


def write(checkpoint: Path, step: int) -> Path:
    """`checkpoint.json` beside a checkpoint: its DQN step and SHA-256, so a damaged copy is known
    before it is read and an older one never replaces a newer (daqn.tracking.runs.upload)."""
    manifest = checkpoint.with_name(MANIFEST)
    partial = manifest.with_name(f"{MANIFEST}.partial")
    partial.write_text(json.dumps({"step": step, "sha256": file_sha256(checkpoint)}))
    partial.replace(manifest)
    return manifest


def step_of(manifest: Path) -> int:
    """The step a checkpoint manifest names (-1 for none or a damaged one)."""
    try:
        return int(json.loads(manifest.read_text())["step"])
    except (OSError, ValueError, KeyError, TypeError):
        return -1
