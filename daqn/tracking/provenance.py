"""Where a run comes from: the code's git commit, the command that ran and the overrides that made its config."""

import contextlib
import functools
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from mlflow.tracking.context.registry import resolve_tags
from mlflow.utils.mlflow_tags import MLFLOW_GIT_COMMIT, MLFLOW_SOURCE_NAME

from daqn import paths


@functools.cache
def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=paths.ROOT, capture_output=True, text=True, check=True)
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


_REPLICATE: list[int] = []  # the seed of a lockstep group (launch.group) whose run is being written, if any


def hydra_overrides() -> list[str]:
    """The command line's overrides; for one seed of a lockstep group, the ones its own job would have had."""
    given = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
    if not _REPLICATE:
        return given
    own = [o for o in given if not o.startswith(("seed=", "launch.group="))]
    return [f"seed={_REPLICATE[-1]}", *own]


@contextlib.contextmanager
def replicate(seed: int) -> Iterator[None]:
    """While one seed of a lockstep group plans or records its run: overrides as its own job's."""
    _REPLICATE.append(seed)
    try:
        yield
    finally:
        _REPLICATE.pop()


def source_tags() -> dict[str, str]:
    """MLflow's own source fields (user, source type and name, git commit), which its UI shows:
    the entry script relative to the project (`run.py`), and the project's commit, whichever
    worker process (Ray, submitit) the job runs in."""
    tags = resolve_tags()
    script = Path(sys.argv[0]).resolve()
    if script.is_file():
        tags[MLFLOW_SOURCE_NAME] = str(script.relative_to(paths.ROOT)) if script.is_relative_to(paths.ROOT) else str(script)
    tags[MLFLOW_GIT_COMMIT] = git_commit()
    return tags
