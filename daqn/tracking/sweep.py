"""A Hydra multirun gets one parent MLflow run; every job's runs are its children.

The callback writes the parent's id and the swept keys into the sweep folder; each job reads
them back (`job_context`) to hang its runs under the parent and name its variant.
"""

import atexit
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mlflow
from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from mlflow.exceptions import MlflowException
from omegaconf import DictConfig

from daqn.tracking import naming, provenance, store

log = logging.getLogger(__name__)

PARENT_RUN_FILE = "mlflow_parent_run_id"
SWEPT_FILE = "swept_keys.json"


@dataclass(frozen=True)
class JobContext:
    sweep_id: str | None = None  # the sweep folder, when this job is part of a multirun
    parent: str | None = None  # the sweep's parent run id
    swept: list[str] = field(default_factory=list)  # the keys the sweep varies


def job_context() -> JobContext:
    """This job's sweep, parent run and swept keys; empty outside a Hydra multirun."""
    if not HydraConfig.initialized():
        return JobContext()
    hc = HydraConfig.get()
    if hc.mode is None or hc.mode.name != "MULTIRUN":
        return JobContext()
    marker, swept = Path(hc.sweep.dir) / PARENT_RUN_FILE, Path(hc.sweep.dir) / SWEPT_FILE
    parent = marker.read_text().strip() if marker.exists() else None
    return JobContext(str(hc.sweep.dir), parent, json.loads(swept.read_text()) if swept.exists() else [])


class SweepParentRun(Callback):
    """A failed job is recorded on the parent (tag `failed_job.<n>` with its overrides) while the
    other jobs go on; the parent ends FAILED if any job failed, FINISHED otherwise."""

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        client, experiment_id = store.client_for(config.tracking)
        overrides = " ".join(config.hydra.overrides.task)
        run = client.create_run(
            experiment_id,
            run_name=f"sweep-{sweep_dir.name}",
            tags={"stage": "sweep", "sweep_id": str(sweep_dir), "git_commit": provenance.git_commit(), "overrides": overrides},
        )
        (sweep_dir / PARENT_RUN_FILE).write_text(run.info.run_id)
        (sweep_dir / SWEPT_FILE).write_text(json.dumps(naming.swept_keys(config)))
        # Hydra skips on_multirun_end when a job failed; the parent still gets closed at exit.
        atexit.register(self._close, client, run.info.run_id)
        log.info("MLflow parent run %s for sweep %s", run.info.run_id, sweep_dir)

    def on_job_end(self, config: DictConfig, job_return: Any, **kwargs: Any) -> None:
        if job_return.status.name != "FAILED":
            return
        parent = job_context().parent
        if parent:
            # The public `return_value` re-raises the job's exception; `_return_value` holds it.
            error = f"{type(job_return._return_value).__name__}: {job_return._return_value}"
            try:
                client, _ = store.client_for(config.tracking)
                client.set_tag(
                    parent, f"failed_job.{HydraConfig.get().job.num}", f"{' '.join(job_return.overrides)} -> {error}"[:5000]
                )
            except (MlflowException, OSError) as outage:  # the store is gone: the other jobs still run
                log.warning("could not record the failed job on parent run %s (%s): %s", parent, outage, error)

    @staticmethod
    def _close(client: mlflow.MlflowClient, run_id: str) -> None:
        try:
            run = client.get_run(run_id)
        except (MlflowException, OSError) as outage:
            log.warning("parent run %s left RUNNING: its store does not answer (%s)", run_id, outage)
            return
        if run.info.status == "RUNNING":
            failed = any(k.startswith("failed_job.") for k in run.data.tags)
            client.set_terminated(run_id, "FAILED" if failed else "FINISHED")
