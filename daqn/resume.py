"""Finding a command's own earlier run, and continuing it: nothing is lost on a crash, nothing runs twice.

A DQN run is tagged `run_key`, a hash of its resolved config less where it is tracked, its thread
count and the `resume` switch. Running the same command again finds that run: a finished one is
reported, not repeated; an unfinished one (crashed, killed, preempted) continues from the
`checkpoint.pt` it last uploaded, in the same MLflow run.
"""

import hashlib
import json
import logging
from pathlib import Path

import torch
from mlflow.entities import Run as StoredRun
from mlflow.exceptions import MlflowException
from omegaconf import DictConfig, OmegaConf

from daqn.dqn import loop
from daqn.errors import ConfigError
from daqn.tracking import runs, store

log = logging.getLogger(__name__)

CHECKPOINT = "checkpoint.pt"


def identity(cfg: DictConfig) -> dict:
    """What a run is: its resolved config, less where it is tracked, how and where it is launched,
    how many threads compute it and whether it resumes."""
    resolved = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(resolved, dict)
    return {k: v for k, v in resolved.items() if k not in ("tracking", "launch", "threads", "resume")}


def run_key(cfg: DictConfig) -> str:
    """The tag by which the same command finds its own earlier run."""
    return hashlib.sha256(json.dumps(identity(cfg), sort_keys=True, default=str).encode()).hexdigest()[:20]


def previous_run(cfg: DictConfig, key: str) -> StoredRun | None:
    """The newest DQN run of this config, whatever its status (None with `resume=false`)."""
    return store.find_run(cfg.tracking, {"stage": "dqn", "run_key": key}, finished=False) if cfg.resume else None


def checkpoint_of(previous: StoredRun, cfg: DictConfig, out: Path) -> dict | None:
    """The last checkpoint of an unfinished run, checked against the config; None if it uploaded none."""
    try:
        path = store.download(previous.info.run_id, CHECKPOINT, out, cfg.tracking.uri)
    except (MlflowException, OSError) as error:
        log.warning("MLflow run %s has no checkpoint to resume from (%s); starting a new run", previous.info.run_id, error)
        return None
    saved = torch.load(path, map_location="cpu", weights_only=False)
    current = identity(cfg)
    differing = sorted(k for k in set(saved["config"]) | set(current) if saved["config"].get(k) != current.get(k))
    if differing:
        raise ConfigError(
            f"the checkpoint of MLflow run {previous.info.run_id} differs from the config in: {', '.join(differing)}"
        )
    return saved


def save_checkpoint(state: loop.TrainState, cfg: DictConfig, out: Path, run: runs.Run) -> None:
    """Written aside, then renamed (a crash mid-write leaves the previous one whole); then uploaded
    (replacing the last), so that the same command can resume the run on any machine that reaches the store."""
    partial = out / f"{CHECKPOINT}.partial"
    torch.save({"state": state.state_dict(with_replay=cfg.train.checkpoint_replay), "config": identity(cfg)}, partial)
    partial.replace(out / CHECKPOINT)
    run.log_artifact(out / CHECKPOINT)


def already_finished(cfg: DictConfig, previous: StoredRun, method: str) -> dict:
    """The result of the finished run this config describes, reported; the command does not run it again."""
    final = {k: v for k, v in previous.data.metrics.items() if k.startswith("eval/")}
    print(
        f"\n{method} seed {cfg.seed} on {cfg.env.name} already finished as MLflow run {previous.info.run_id} "
        f"in experiment {cfg.tracking.experiment}: " + ", ".join(f"{k}={v:.4g}" for k, v in final.items())
        + "\nNot run again; resume=false runs it anew.\n",
        flush=True,
    )  # fmt: skip
    return {"run_id": previous.info.run_id, "method": method, "step": cfg.train.steps, "already_finished": True, **final}
