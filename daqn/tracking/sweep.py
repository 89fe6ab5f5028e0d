"""A Hydra multirun gets one parent MLflow run; every job's runs are its children.

The parent carries the sweep's token (`launch.sweep`: drawn once when the sweep starts, the same
in every job's config, whichever launcher or machine runs it) and its swept keys; each job finds
it through MLflow by that token (`job_context`) to hang its runs under it and name its variant.
Nothing goes through the sweep folder, so jobs on machines without a shared disk find it too.
"""

import atexit
import functools
import hashlib
import json
import logging
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mlflow
from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from mlflow.entities import Param, RunTag
from mlflow.exceptions import MlflowException
from mlflow.utils.validation import MAX_PARAM_VAL_LENGTH
from omegaconf import DictConfig

from daqn.tracking import naming, provenance, store, ui

log = logging.getLogger(__name__)

VERDICT_END = "<!-- end of the verdict -->"  # what precedes it in a parent's description is the analysis's verdict


def new_token() -> str:
    """The `daqn_sweep_token` resolver (cached: one value per composed config, copied into its jobs')."""
    return uuid.uuid4().hex


@dataclass(frozen=True)
class JobContext:
    sweep_id: str | None = None  # the sweep folder, when this job is part of a multirun
    parent: str | None = None  # the sweep's parent run id
    swept: list[str] = field(default_factory=list)  # the keys the sweep varies


def job_context(cfg: DictConfig) -> JobContext:
    """This job's sweep, parent run and swept keys; empty outside a Hydra multirun."""
    if not HydraConfig.initialized() or "launch" not in cfg:
        return JobContext()
    hc = HydraConfig.get()
    if hc.mode is None or hc.mode.name != "MULTIRUN":
        return JobContext()
    parent, swept = _parent_run(store.tracking_uri(cfg.tracking.uri), cfg.launch.sweep)
    return JobContext(str(hc.sweep.dir), parent, swept)


@functools.lru_cache(maxsize=8)
def _parent_run(uri: str, token: str) -> tuple[str | None, list[str]]:
    client = mlflow.MlflowClient(tracking_uri=uri)
    experiments = [e.experiment_id for e in client.search_experiments()]
    found = client.search_runs(experiments, f"tags.stage = 'sweep' and tags.sweep_token = '{token}'", max_results=1)
    if not found:
        return None, []
    return found[0].info.run_id, json.loads(found[0].data.tags.get("swept_keys", "[]"))


def member_tag(parent: str) -> str:
    """The tag a sweep's parent `parent` puts on each of its jobs' DQN runs, whichever sweep ran them."""
    return f"sweep.{parent}"


def member_filter(parent: str) -> str:
    """An MLflow filter for exactly the DQN runs of the sweep whose parent run is `parent`."""
    return f"tags.`{member_tag(parent)}` = 'member'"


def variant_tag(parent: str) -> str:
    """The tag that holds a member run's variant as the sweep of parent `parent` labels it
    (a run reused from elsewhere carries the label of the sweep that ran it in `variant`)."""
    return f"variant.{parent}"


def enroll(cfg: DictConfig, run_id: str, how: str, variant: str) -> None:
    """Make DQN run `run_id` (this job's, `how`: ran, resumed or reused from an earlier run) a
    member of this job's sweep, as `variant`: the parent lists it (tag `job.<n>`), the run carries
    the sweep's member and variant tags. A reused run is thereby in every sweep that asked for it,
    and a sweep's analysis covers exactly its jobs, not only the runs it created."""
    job = job_context(cfg)
    if not job.parent:
        return
    client, _ = store.client_for(cfg.tracking)
    client.set_tag(job.parent, f"job.{HydraConfig.get().job.num}", f"{run_id} {how}")
    client.log_batch(run_id, tags=[RunTag(member_tag(job.parent), "member"), RunTag(variant_tag(job.parent), variant)])


def sweep_key(given: dict[str, str]) -> str:
    """A sweep's identity: what it was given, less how it is launched (hydra.*, launch.*)."""
    study = {k: v for k, v in given.items() if not k.startswith(("hydra.", "hydra/", "launch."))}
    return hashlib.sha256(json.dumps(study, sort_keys=True).encode()).hexdigest()[:20]


def adoptable(client: mlflow.MlflowClient, experiment_id: str, key: str):
    """The newest parent run of the sweep `key` names, in whatever state a kill left it, or None."""
    found = client.search_runs(
        [experiment_id],
        f"tags.stage = 'sweep' and tags.sweep_key = '{key}'",
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    return found[0] if found else None


class SweepParentRun(Callback):
    """A failed job is recorded on the parent (tag `failed_job.<n>` with its overrides) while the
    other jobs go on; the parent ends FAILED if any job failed, FINISHED otherwise."""

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        client, experiment_id = store.client_for(config.tracking)
        ui.present_experiment(client.tracking_uri, experiment_id, config.env.headline_metric)
        overrides = " ".join(config.hydra.overrides.task)
        swept = naming.sweep_overrides(config)
        tags = {
            "stage": "sweep",
            "sweep_id": str(sweep_dir),
            "sweep_token": config.launch.sweep,
            "swept_keys": json.dumps(sorted(swept)),
            "overrides": overrides,
        } | provenance.source_tags()
        given = naming.sweep_overrides(config, swept_only=False)
        tags["sweep_key"] = sweep_key(given)
        adopted = adoptable(client, experiment_id, tags["sweep_key"])
        if adopted is None:
            run_id = client.create_run(experiment_id, run_name=f"sweep-{sweep_dir.name}", tags=tags).info.run_id
            params = [Param(k, v[:MAX_PARAM_VAL_LENGTH]) for k, v in given.items()]
            description = RunTag(ui.DESCRIPTION, self.description(config, swept, experiment_id, run_id))
            client.log_batch(run_id, params=params, tags=[description])
        else:  # the same sweep again (after a kill, say): its parent goes on, its jobs resume or are reused
            run_id = adopted.info.run_id
            for key in adopted.data.tags:
                if key.startswith("failed_job."):  # this launch records its own failures
                    client.delete_tag(run_id, key)
            client.log_batch(run_id, tags=[RunTag(k, v) for k, v in tags.items()])
            client.update_run(run_id, status="RUNNING")
            _parent_run.cache_clear()
            log.info("adopting MLflow parent run %s of the same sweep (launched before as %s)", run_id,
                     adopted.data.tags.get("sweep_id"))  # fmt: skip
        # Hydra skips on_multirun_end when a job failed; the parent still gets its report and is closed at exit.
        atexit.register(self._close, client, run_id, config.tracking.experiment, sweep_dir / "analysis")
        log.info("MLflow parent run %s for sweep %s", run_id, sweep_dir)

    @staticmethod
    def description(config: DictConfig, swept: dict[str, str], experiment_id: str, run_id: str) -> str:
        members = ui.experiment_link(experiment_id, searchFilter=member_filter(run_id))
        fixed = " ".join(o for o in config.hydra.overrides.task if o.partition("=")[0] not in swept)
        opening = f"_The verdict is written here when the sweep ends._\n{VERDICT_END}\n\n"
        return (
            opening
            + f"A sweep on **{config.env.name}**.\n\n"
            + (
                ui.markdown_list(
                    {
                        "compared": ", ".join(f"`{k}` over {v}" for k, v in swept.items()) or "one configuration",
                        "fixed": f"`{fixed}`" if fixed else "the defaults",
                        "runs": f"[its jobs' DQN runs]({members}): those it ran, resumed or found finished and reused",
                        "analysis": "the verdict, the results table, learning curves and aggregates (`analysis/`) and "
                        "per-variant summary metrics, logged when the sweep ends; again with `python -m analysis.report "
                        f"--experiment {config.tracking.experiment} --parent {run_id} --out DIR`",
                    }
                )
            )
        )

    def on_job_end(self, config: DictConfig, job_return: Any, **kwargs: Any) -> None:
        if job_return.status.name != "FAILED":
            return
        parent = job_context(config).parent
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
    def _close(client: mlflow.MlflowClient, run_id: str, experiment: str, out: Path) -> None:
        try:
            run = client.get_run(run_id)
        except (MlflowException, OSError) as outage:
            log.warning("parent run %s left RUNNING: its store does not answer (%s)", run_id, outage)
            return
        if run.info.status != "RUNNING":
            return
        try:
            from analysis.report import report  # the project's analysis, beside run.py

            _, text = report(client, [experiment], out, {"parent": run_id}, parent=run_id, echo=False)
            page = ui.where(ui.run_link(run.info.experiment_id, run_id), client.tracking_uri)
            print(f"\n{text}\nThe table, figures and this verdict: {out}/ and the sweep's parent run, {page}\n", flush=True)
        except (ImportError, SystemExit, MlflowException, OSError, ValueError) as error:
            log.warning("no analysis for sweep parent run %s: %s", run_id, error)
        failed = any(k.startswith("failed_job.") for k in run.data.tags)
        client.set_terminated(run_id, "FAILED" if failed else "FINISHED")
