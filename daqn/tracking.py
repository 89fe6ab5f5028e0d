"""MLflow tracking: store location, run naming and tags, buffered metrics, sweep parent runs.

Naming is derived, never typed: the method comes from pretrain/transfer, the run name is
`<method>-seed<k>`, the experiment is per env. Every run carries the tags the analysis groups
by; a Hydra multirun gets one parent run that each job's runs hang under.
"""

import atexit
import json
import logging
import os
import subprocess
import time
from pathlib import Path
from typing import Any

import mlflow
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.experimental.callback import Callback
from mlflow.entities import Metric, Param, RunStatus, RunTag
from mlflow.utils.validation import MAX_METRICS_PER_BATCH, MAX_PARAM_VAL_LENGTH, MAX_PARAMS_TAGS_PER_BATCH
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger(__name__)

PROJECT_ROOT = Path(__file__).resolve().parent.parent
PARENT_RUN_FILE = "mlflow_parent_run_id"
SWEPT_FILE = "swept_keys.json"
# Swept keys a variant label leaves out: the seed axis, and what the method name already says.
METHOD_KEYS = {"seed", "arm", "pretrain", "transfer", "transfer.depth"}


def method_name(pretrain: DictConfig, transfer: DictConfig) -> str:
    if pretrain.corpus == "none":
        return "dqn"
    if transfer.depth == "all":
        return f"daqn-{pretrain.corpus}"
    if transfer.depth == 1:
        return f"first-layer-{pretrain.corpus}"
    return f"daqn-{pretrain.corpus}-depth{transfer.depth}"


def variant_name(method: str, swept: list[str], overrides: list[str]) -> str:
    """The method plus the values of what the sweep varies besides it: `daqn-all[pretrain.samples=100]`.

    Ablations of one method (corpus size, AE epochs, freezing, semantics) thereby stay apart in
    the analysis; outside a sweep, or when only seeds and methods vary, it is the method.
    """
    varied = set(swept) - METHOD_KEYS
    values = []
    for override in OverridesParser.create().parse_overrides(overrides):
        if override.key_or_group in varied:
            values.append(f"{override.key_or_group}={override.input_line.partition('=')[2]}")
    return f"{method}[{','.join(sorted(values))}]" if values else method


def swept_keys(config: DictConfig) -> list[str]:
    """Keys a multirun sweeps over: comma lists, ranges and choices, on the command line or in `hydra.sweeper.params`."""
    params = config.hydra.sweeper.get("params") or {}
    overrides = list(config.hydra.overrides.task) + [f"{k}={v}" for k, v in params.items()]
    return sorted({o.key_or_group for o in OverridesParser.create().parse_overrides(overrides) if o.is_sweep_override()})


def tracking_uri(configured: str | None = None) -> str:
    """`configured` (tracking.uri), else $MLFLOW_TRACKING_URI, else SQLite in the working directory's mlruns/."""
    uri = configured or os.environ.get("MLFLOW_TRACKING_URI")
    if uri:
        return uri
    store = Path.cwd() / "mlruns"
    store.mkdir(exist_ok=True)
    return f"sqlite:///{store / 'mlflow.db'}"


def _artifact_location(tracking: DictConfig, uri: str) -> str | None:
    """Artifacts sit beside a SQLite store; a server decides for itself."""
    if tracking.artifacts:
        return Path(tracking.artifacts).resolve().as_uri()
    if uri.startswith("sqlite:///"):
        return (Path(uri.removeprefix("sqlite:///")).parent / "artifacts").as_uri()
    return None


def client_for(tracking: DictConfig) -> tuple[mlflow.MlflowClient, str]:
    """A client on the configured store and the id of the configured experiment (created if new)."""
    uri = tracking_uri(tracking.uri)
    if uri.startswith("sqlite:///"):
        Path(uri.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    client = mlflow.MlflowClient(tracking_uri=uri)
    experiment = client.get_experiment_by_name(tracking.experiment)
    if experiment is not None:
        return client, experiment.experiment_id
    return client, client.create_experiment(tracking.experiment, artifact_location=_artifact_location(tracking, uri))


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=PROJECT_ROOT, capture_output=True, text=True, check=True)
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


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


def hydra_overrides() -> list[str]:
    return list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []


def sweep_context() -> tuple[str | None, str | None, list[str]]:
    """(sweep id, parent run id, swept keys) when this job is part of a Hydra multirun, else (None, None, [])."""
    if not HydraConfig.initialized():
        return None, None, []
    hc = HydraConfig.get()
    if hc.mode is None or hc.mode.name != "MULTIRUN":
        return None, None, []
    marker, swept = Path(hc.sweep.dir) / PARENT_RUN_FILE, Path(hc.sweep.dir) / SWEPT_FILE
    parent = marker.read_text().strip() if marker.exists() else None
    return str(hc.sweep.dir), parent, json.loads(swept.read_text()) if swept.exists() else []


class Run:
    """One MLflow run with buffered metrics (one database write per flush, not per point)."""

    def __init__(self, client: mlflow.MlflowClient, experiment_id: str, name: str, tags: dict[str, str]):
        self.client = client
        self.id = client.create_run(experiment_id, run_name=name, tags=tags).info.run_id
        self._metrics: list[Metric] = []

    def log_params(self, params: dict[str, str]) -> None:
        items = [Param(k, v) for k, v in params.items()]
        for i in range(0, len(items), MAX_PARAMS_TAGS_PER_BATCH):
            self.client.log_batch(self.id, params=items[i : i + MAX_PARAMS_TAGS_PER_BATCH])

    def set_tags(self, tags: dict[str, str]) -> None:
        self.client.log_batch(self.id, tags=[RunTag(k, str(v)) for k, v in tags.items()])

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        now = int(time.time() * 1000)
        self._metrics += [Metric(k, float(v), now, int(step)) for k, v in metrics.items()]
        if len(self._metrics) >= MAX_METRICS_PER_BATCH:
            self.flush()

    def flush(self) -> None:
        for i in range(0, len(self._metrics), MAX_METRICS_PER_BATCH):
            self.client.log_batch(self.id, metrics=self._metrics[i : i + MAX_METRICS_PER_BATCH])
        self._metrics = []

    def log_artifact(self, path: Path, folder: str | None = None) -> None:
        self.flush()
        self.client.log_artifact(self.id, str(path), folder)

    def end(self, failed: bool = False) -> None:
        self.flush()
        status = RunStatus.to_string(RunStatus.FAILED if failed else RunStatus.FINISHED)
        self.client.set_terminated(self.id, status)

    def __enter__(self) -> "Run":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.end(failed=exc_type is not None)


def start_run(cfg: DictConfig, stage: str, name: str, tags: dict[str, str] | None = None) -> Run:
    """A run in the env's experiment with the common tags, under the sweep's parent if any."""
    client, experiment_id = client_for(cfg.tracking)
    sweep_id, parent, swept = sweep_context()
    base = {"env": cfg.env.name, "corpus": cfg.pretrain.corpus, "seed": str(cfg.seed), "stage": stage, "git_commit": git_commit()}
    if stage == "dqn":  # an auto-encoder run serves every method that reuses it: it carries no method
        base["method"] = method_name(cfg.pretrain, cfg.transfer)
        base["variant"] = variant_name(base["method"], swept, hydra_overrides())
        base["transfer"] = "none" if cfg.pretrain.corpus == "none" else str(cfg.transfer.depth)
    if sweep_id:
        base["sweep_id"] = sweep_id
    if parent:
        base["mlflow.parentRunId"] = parent
    return Run(client, experiment_id, name, base | (tags or {}))


def find_finished_run(tracking: DictConfig, tags: dict[str, str]) -> str | None:
    """Id of the newest finished run of the configured experiment carrying all `tags`, if any."""
    client, experiment_id = client_for(tracking)
    query = " and ".join([f"tags.{k} = '{v}'" for k, v in tags.items()] + ["attributes.status = 'FINISHED'"])
    runs = client.search_runs([experiment_id], query, order_by=["attributes.start_time DESC"], max_results=1)
    return runs[0].info.run_id if runs else None


def download(tracking: DictConfig, run_id: str, artifact: str, folder: Path) -> Path:
    return Path(mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=artifact, dst_path=str(folder),
                                                    tracking_uri=tracking_uri(tracking.uri)))


class SweepParentRun(Callback):
    """Hydra callback: a multirun gets one parent MLflow run; every job's runs are its children.

    A failed job is recorded on the parent (tag `failed_job.<n>` with its overrides) while the
    other jobs go on; the parent ends FAILED if any job failed, FINISHED otherwise.
    """

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        client, experiment_id = client_for(config.tracking)
        overrides = " ".join(config.hydra.overrides.task)
        run = client.create_run(
            experiment_id,
            run_name=f"sweep-{sweep_dir.name}",
            tags={"stage": "sweep", "sweep_id": str(sweep_dir), "git_commit": git_commit(), "overrides": overrides},
        )
        (sweep_dir / PARENT_RUN_FILE).write_text(run.info.run_id)
        (sweep_dir / SWEPT_FILE).write_text(json.dumps(swept_keys(config)))
        # Hydra skips on_multirun_end when a job failed; the parent still gets closed at exit.
        atexit.register(self._close, client, run.info.run_id)
        log.info("MLflow parent run %s for sweep %s", run.info.run_id, sweep_dir)

    def on_job_end(self, config: DictConfig, job_return: Any, **kwargs: Any) -> None:
        if job_return.status.name != "FAILED":
            return
        _, parent, _ = sweep_context()
        if parent:
            client, _ = client_for(config.tracking)
            # The public `return_value` re-raises the job's exception; `_return_value` holds it.
            error = f"{type(job_return._return_value).__name__}: {job_return._return_value}"
            client.set_tag(parent, f"failed_job.{HydraConfig.get().job.num}", f"{' '.join(job_return.overrides)} -> {error}"[:5000])

    @staticmethod
    def _close(client: mlflow.MlflowClient, run_id: str) -> None:
        run = client.get_run(run_id)
        if run.info.status == "RUNNING":
            failed = any(k.startswith("failed_job.") for k in run.data.tags)
            client.set_terminated(run_id, "FAILED" if failed else "FINISHED")
