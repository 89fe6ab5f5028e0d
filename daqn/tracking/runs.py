"""One MLflow run: the common tags, params within MLflow's limits, buffered metrics, artifacts.

Every run carries the tags the analysis groups by (env, corpus, seed, stage; DQN runs also
method, variant and transfer) and hangs under its sweep's parent run, if any.
"""

import time
from pathlib import Path
from typing import Any

import mlflow
from mlflow.entities import Metric, Param, RunStatus
from mlflow.utils.validation import MAX_METRICS_PER_BATCH, MAX_PARAM_VAL_LENGTH, MAX_PARAMS_TAGS_PER_BATCH
from omegaconf import DictConfig, OmegaConf

from daqn.tracking import naming, provenance, store, sweep


def flatten(cfg: DictConfig) -> dict[str, str]:
    """The resolved config as dotted keys, each value within MLflow's parameter limit."""
    flat: dict[str, str] = {}

    def walk(node: Any, prefix: str) -> None:
        if isinstance(node, dict) and node:
            for key, value in node.items():
                walk(value, f"{prefix}.{key}" if prefix else str(key))
        else:
            flat[prefix] = str(node)[:MAX_PARAM_VAL_LENGTH]

    walk(OmegaConf.to_container(cfg, resolve=True), "")
    return flat


class Run:
    """One MLflow run with buffered metrics: one database write per flush, not per point.

    The buffer is written at every evaluation (a point whose name starts with `eval/`), once it
    is older than `flush_seconds`, and when it is full: a running job shows live curves, and a
    crash loses at most those seconds of training metrics.
    """

    def __init__(
        self,
        client: mlflow.MlflowClient,
        experiment_id: str,
        name: str,
        tags: dict[str, str],
        flush_seconds: float = 5.0,
        run_id: str | None = None,
    ):
        self.client = client
        self.id = run_id or client.create_run(experiment_id, run_name=name, tags=tags).info.run_id
        self.flush_seconds = flush_seconds
        self._metrics: list[Metric] = []
        self._flushed_at = time.monotonic()
        self._stored: dict[str, int] = {}  # per metric, the last step the store holds (a resumed run)

    @classmethod
    def resume(cls, client: mlflow.MlflowClient, run_id: str) -> "Run":
        """The same run, RUNNING again; points the store already holds are not written twice."""
        run = cls(client, "", "", {}, run_id=run_id)
        for key in client.get_run(run_id).data.metrics:
            run._stored[key] = max(m.step for m in client.get_metric_history(run_id, key))
        client.update_run(run_id, status="RUNNING")
        return run

    def log_params(self, params: dict[str, str]) -> None:
        items = [Param(k, v) for k, v in params.items()]
        for i in range(0, len(items), MAX_PARAMS_TAGS_PER_BATCH):
            self.client.log_batch(self.id, params=items[i : i + MAX_PARAMS_TAGS_PER_BATCH])

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        now = int(time.time() * 1000)
        self._metrics += [Metric(k, float(v), now, int(step)) for k, v in metrics.items() if step > self._stored.get(k, -1)]
        stale = time.monotonic() - self._flushed_at >= self.flush_seconds
        if stale or len(self._metrics) >= MAX_METRICS_PER_BATCH or any(k.startswith("eval/") for k in metrics):
            self.flush()

    def flush(self) -> None:
        for i in range(0, len(self._metrics), MAX_METRICS_PER_BATCH):
            self.client.log_batch(self.id, metrics=self._metrics[i : i + MAX_METRICS_PER_BATCH])
        self._metrics = []
        self._flushed_at = time.monotonic()

    def log_artifact(self, path: Path, folder: str | None = None) -> None:
        self.flush()
        self.client.log_artifact(self.id, str(path), folder)

    def end(self, status: int = RunStatus.FINISHED) -> None:
        self.flush()
        self.client.set_terminated(self.id, RunStatus.to_string(status))

    def __enter__(self) -> "Run":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        """FINISHED, KILLED when the user stopped it (Ctrl-C, SIGTERM), FAILED on any other error."""
        if exc_type is None:
            self.end(RunStatus.FINISHED)
        elif issubclass(exc_type, (KeyboardInterrupt, SystemExit)):
            self.end(RunStatus.KILLED)
        else:
            self.end(RunStatus.FAILED)


def start_run(cfg: DictConfig, stage: str, name: str, tags: dict[str, str] | None = None) -> Run:
    """A run in the configured experiment with the common tags, under the sweep's parent if any."""
    client, experiment_id = store.client_for(cfg.tracking)
    job = sweep.job_context()
    base = {"env": cfg.env.name, "seed": str(cfg.seed), "stage": stage, "git_commit": provenance.git_commit()}
    if "pretrain" in cfg:
        base["corpus"] = cfg.pretrain.corpus
    if stage == "dqn":  # an auto-encoder run serves every method that reuses it: it carries no method
        base["method"] = naming.method_name(cfg.pretrain, cfg.transfer)
        base["variant"] = naming.variant_name(base["method"], job.swept, provenance.hydra_overrides())
        base["transfer"] = "none" if cfg.pretrain.corpus == "none" else str(cfg.transfer.depth)
    if job.sweep_id:
        base["sweep_id"] = job.sweep_id
    if job.parent:
        base["mlflow.parentRunId"] = job.parent
    return Run(client, experiment_id, name, base | (tags or {}))
