"""A Hydra multirun gets one parent MLflow run; every job's runs are its children.

The parent carries the sweep's token (`launch.sweep`: drawn once when the sweep starts, the same
in every job's config, whichever launcher or machine runs it) and its swept keys; each job finds
it through MLflow by that token (`job_context`) to hang its runs under it and name its variant.
Nothing goes through the sweep folder, so jobs on machines without a shared disk find it too.
"""

import collections
import csv
import functools
import json
import logging
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import mlflow
from hydra.core.hydra_config import HydraConfig
from mlflow.entities import RunTag

from daqn.paths import json_digest
from daqn.tracking.store import Store

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class JobContext:
    sweep_id: str | None = None  # the sweep folder, when this job is part of a multirun
    parent: str | None = None  # the sweep's parent run id
    swept: list[str] = field(default_factory=list)  # the keys the sweep varies


def job_context(uri: str, token: str | None) -> JobContext:
    """This job's sweep folder, parent run (found in the store `uri` by the sweep's `token`) and swept keys;
    empty outside a Hydra multirun."""
    if token is None or not HydraConfig.initialized():
        return JobContext()
    hc = HydraConfig.get()
    if hc.mode is None or hc.mode.name != "MULTIRUN":
        return JobContext()
    parent, swept = _parent_run(uri, token)
    return JobContext(str(hc.sweep.dir), parent, swept)


@functools.lru_cache(maxsize=8)
def _parent_run(uri: str, token: str) -> tuple[str | None, list[str]]:
    client = mlflow.MlflowClient(tracking_uri=uri)
    experiments = [e.experiment_id for e in client.search_experiments()]
    # a sweep's parent, or one of a tuning study's children (its trials, its untuned arm), which hold their own jobs
    found = client.search_runs(experiments, f"tags.sweep_token = '{token}'", max_results=1)
    if not found:
        return None, []
    return found[0].info.run_id, json.loads(found[0].data.tags.get("swept_keys", "[]"))


def parent_run(uri: str, token: str) -> str | None:
    """The run id of the parent of the sweep whose token is `token`, or None."""
    return _parent_run(uri, token)[0]


def forget_parent_runs() -> None:
    """Look the parent runs up again (a sweep adopted its earlier parent)."""
    _parent_run.cache_clear()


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


def enroll(store: Store, job: JobContext, run_id: str, how: str, variant: str) -> None:
    """Make DQN run `run_id` (this job's, `how`: ran, resumed or reused from an earlier run) a
    member of this job's sweep, as `variant`: the parent lists it (tag `job.<n>`, see jobs_of), the run carries
    the sweep's member and variant tags. A reused run is thereby in every sweep that asked for it,
    and a sweep's analysis covers exactly its jobs, not only the runs it created."""
    if not job.parent:
        return
    store.client.set_tag(job.parent, f"{JOB}{HydraConfig.get().job.num}", f"{run_id} {how}")
    store.client.log_batch(run_id, tags=[RunTag(member_tag(job.parent), "member"), RunTag(variant_tag(job.parent), variant)])


JOB = "job."  # tag prefix on a running sweep's parent: job.<n> = "<run id> ran|resumed|reused"
JOBS_FILE = "jobs.csv"  # where an ended sweep's parent keeps that list, so its page opens on its description


def jobs_of(client: mlflow.MlflowClient, parent: str) -> list[tuple[int, str, str]]:
    """(job number, DQN run id, how: ran, resumed or reused) of each job of the sweeps under parent run
    `parent`: those of the sweeps that ended under it (its `jobs.csv`), then the running sweep's (its
    `job.<n>` tags), numbered on after them. A job of a study grown with more seeds (`study.extend`) thus
    adds to the list; a run that the running sweep lists again (a rerun, an extension that reuses
    it) is listed once, as the running sweep has it."""
    tags = client.get_run(parent).data.tags
    running = sorted((int(k.removeprefix(JOB)), *v.partition(" ")[::2]) for k, v in tags.items() if k.startswith(JOB))
    ended: list[tuple[int, str, str]] = []
    if JOBS_FILE in {a.path for a in client.list_artifacts(parent)}:
        with tempfile.TemporaryDirectory() as folder, open(client.download_artifacts(parent, JOBS_FILE, folder)) as rows:
            ended = [(int(r["job"]), r["run_id"], r["how"]) for r in csv.DictReader(rows)]
    listed_again = {run_id for _, run_id, _ in running}
    ended = [row for row in ended if row[1] not in listed_again]
    after = max((job for job, _, _ in ended), default=-1) + 1
    return ended + [(after + job, run_id, how) for job, run_id, how in running]


def fold_jobs(client: mlflow.MlflowClient, parent: str) -> None:
    """An ending sweep's `job.<n>` tags join its parent's `jobs.csv`, and one `jobs` tag counts them: a
    study of 30 jobs would otherwise stack 30 tags above the verdict on the parent's page."""
    tagged = [k for k in client.get_run(parent).data.tags if k.startswith(JOB)]
    if not tagged:
        return
    listed = jobs_of(client, parent)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / JOBS_FILE
        with path.open("w", newline="") as rows:
            writer = csv.writer(rows)
            writer.writerow(["job", "run_id", "how"])
            writer.writerows(listed)
        client.log_artifact(parent, str(path))
    counts = collections.Counter(how for _, _, how in listed)
    counted = ", ".join(f"{n} {how}" for how, n in sorted(counts.items()))
    client.set_tag(parent, "jobs", f"{len(listed)}: {counted} ({JOBS_FILE})")
    for tag in tagged:
        client.delete_tag(parent, tag)


def sweep_key(given: dict[str, str]) -> str:
    """A sweep's identity: what it was given, less how it is launched (hydra.*, launch.*) and how its
    verdict is read (analysis.*: the same sweep again with another effect redraws its verdict)."""
    study = {k: v for k, v in given.items() if not k.startswith(("hydra.", "hydra/", "launch.", "analysis."))}
    return json_digest(study)


def adoptable(client: mlflow.MlflowClient, experiment_id: str, key: str):
    """The newest parent run of the sweep `key` names, in whatever state a kill left it, or None."""
    found = client.search_runs(
        [experiment_id],
        f"tags.stage = 'sweep' and tags.sweep_key = '{key}'",
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    return found[0] if found else None
