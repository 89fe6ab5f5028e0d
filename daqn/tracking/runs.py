"""One MLflow run: tags, params within MLflow's limits, buffered metrics, artifacts, a model.

Which tags a run carries is the study's business (daqn.study.record); here is how they get
there. A run given a local folder outlives its store: from the first write the store refuses, it
keeps what it logs in a journal there (daqn.tracking.offline) and never calls the store again.
"""

import logging
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import mlflow
from hydra.core.hydra_config import HydraConfig
from mlflow.entities import Metric, Param, RunStatus, RunTag
from mlflow.entities import Run as StoredRun
from mlflow.exceptions import MlflowException
from mlflow.system_metrics.system_metrics_monitor import SystemMetricsMonitor
from mlflow.utils.validation import MAX_METRICS_PER_BATCH, MAX_PARAM_VAL_LENGTH, MAX_PARAMS_TAGS_PER_BATCH
from omegaconf import DictConfig, OmegaConf
from sqlalchemy.exc import SQLAlchemyError

from daqn import signals, stopwatch
from daqn.data import datasets
from daqn.errors import StoreOutage, UnwritableFile
from daqn.tracking import credentials, manifest, offline, provenance, store, ui
from daqn.tracking.store import Store

log = logging.getLogger(__name__)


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


# What SQLite and PostgreSQL say when two writers insert the same row at once
UNIQUE_CLASHES = ("UNIQUE constraint failed", "duplicate key value violates unique constraint")


class Stopped(Exception):
    """A run stopped on purpose before its end (a tuning study's pruner): it ends KILLED, not FAILED."""


class Run:
    """One MLflow run with buffered metrics: one database write per flush, not per point.

    The buffer is written whenever `flush_when(metrics)` says so (the study's: at every evaluation),
    once it is older than `flush_seconds`, and when it is full: a running job shows live curves, and
    a crash loses at most those seconds of training metrics.

    With `local` (a folder), a write the store refuses (after MLflow's bounded retries) moves the
    run to a journal in `local`: the job goes on, and ends with `StoreOutage` (daqn.errors) naming it.
    """

    def __init__(
        self,
        client: mlflow.MlflowClient,
        experiment_id: str,
        name: str,
        tags: dict[str, str],
        flush_seconds: float = 5.0,
        run_id: str | None = None,
        local: Path | None = None,
        log_file: Path | None = None,
        system_metrics: float | None = None,
        flush_when: Callable[[dict[str, float]], bool] | None = None,
    ):
        self.client, self.experiment_id = client, experiment_id
        self.flush_when = flush_when
        self.key = offline.new_key()  # what binds a journal of this process to this run (offline: never shown)
        if run_id is None:
            tags = tags | {offline.KEYS_TAG: offline.keys_with({}, self.key)}
        self.id = run_id or client.create_run(experiment_id, run_name=name, tags=tags).info.run_id
        self.monitor: SystemMetricsMonitor | None = None
        if system_metrics:  # MLflow's own sampler (CPU, memory, disk, network, GPU), as `system/*` metrics
            self.monitor = SystemMetricsMonitor(
                self.id, sampling_interval=system_metrics, resume_logging=run_id is not None, tracking_uri=client.tracking_uri
            )
            self.monitor.start()
        self.flush_seconds = flush_seconds
        self.local, self.log_file = local, log_file
        self.journal: offline.Journal | None = None
        self.refusal: BaseException | None = None  # the store's first refused write, once the run went offline
        self._metrics: list[Metric] = []
        self._flushed_at = time.monotonic()
        self._stored: dict[str, int] = {}  # per metric, the last step the store holds (a resumed run)

    @classmethod
    def resume(
        cls,
        client: mlflow.MlflowClient,
        run_id: str,
        local: Path | None = None,
        log_file: Path | None = None,
        system_metrics: float | None = None,
        reopen: bool = True,
        flush_when: Callable[[dict[str, float]], bool] | None = None,
        bind: bool = True,
    ) -> "Run":
        """The same run, RUNNING again (unless not `reopen`); points the store already holds are not written twice.
        With `bind` (a job's, not an upload's), the run takes this process's journals too."""
        if reopen:
            client.update_run(run_id, status="RUNNING")
        stored = client.get_run(run_id)
        run = cls(
            client,
            stored.info.experiment_id,
            "",
            {},
            run_id=run_id,
            local=local,
            log_file=log_file,
            system_metrics=system_metrics,
            flush_when=flush_when,
        )
        if bind:
            client.set_tag(run_id, offline.KEYS_TAG, offline.keys_with(stored.data.tags, run.key))
        for key in stored.data.metrics:
            if not key.startswith("system/"):  # the sampler keeps its own steps
                run._stored[key] = max(m.step for m in client.get_metric_history(run_id, key))
        return run

    def _send(self, write: Callable[[], Any], keep: Callable[[offline.Journal], None]) -> bool:
        """`write` to the store; once it refuses (or raises, with no `local`), `keep` in the journal instead.
        Whether the store took it."""
        if self.journal is None:
            try:
                with stopwatch.stage("tracking"):
                    write()
                return True
            except (MlflowException, OSError, SQLAlchemyError) as error:
                if self.local is None or not store.is_outage(error):
                    raise
                self.refusal = error
                uri = self.client.tracking_uri
                try:
                    self.journal = offline.Journal.start(
                        self.local / f"mlflow-offline-{self.id}", self.id, uri, store.first_line(error), self.key
                    )
                except OSError as unwritable:
                    raise self._nowhere(unwritable) from error
                log.warning(
                    "MLflow store %s refused a write (%s); run %s goes on into %s",
                    uri,
                    store.first_line(error),
                    self.id,
                    self.journal.folder,
                )
        try:
            keep(self.journal)
        except OSError as unwritable:  # a full disk: the store's refusal stays the first error named
            raise self._nowhere(unwritable) from self.refusal
        return False

    def _nowhere(self, unwritable: OSError) -> UnwritableFile:
        """Neither the store nor the journal takes the run's data: both causes in one line."""
        assert self.local is not None and self.refusal is not None
        return UnwritableFile(
            f"the MLflow store {self.client.tracking_uri} refused run {self.id}'s data ({store.first_line(self.refusal)}) "
            f"and its journal in {self.local} cannot be written either ({unwritable.strerror or unwritable}): free space "
            "there, then run the same command again (it resumes from the last checkpoint the store holds)"
        )

    def log_params(self, params: dict[str, str]) -> None:
        items = [Param(k, v) for k, v in params.items()]
        for i in range(0, len(items), MAX_PARAMS_TAGS_PER_BATCH):
            chunk = items[i : i + MAX_PARAMS_TAGS_PER_BATCH]
            rest = {p.key: p.value for p in items[i:]}
            if not self._send(
                partial(self.client.log_batch, self.id, params=chunk), partial(offline.Journal.log_params, params=rest)
            ):
                return

    def set_tags(self, tags: dict[str, str]) -> None:
        items = [RunTag(k, v) for k, v in tags.items()]
        self._send(partial(self.client.log_batch, self.id, tags=items), partial(offline.Journal.set_tags, tags=tags))

    def log_inputs(self, records: list[datasets.Record]) -> None:
        """Data sets the run read (its Dataset column); a run gone offline names them in its description."""
        inputs = [r.as_input() for r in records]

        def send() -> None:
            try:
                self.client.log_inputs(self.id, inputs)
            except (MlflowException, SQLAlchemyError) as error:
                if not any(clash in str(error) for clash in UNIQUE_CLASHES):
                    raise
                # MLflow looks a data set up, then inserts it: a job that logged the same one in between made it exist
                self.client.log_inputs(self.id, inputs)

        self._send(send, lambda journal: None)  # not kept offline: the run's params (its config) still say what they were

    def log_model(self, write: Callable[[], Any], keep: Callable[[offline.Journal], None]) -> None:
        """Log a model with `write` (after the buffered metrics, so a model's page shows them); once
        offline, `keep` what the upload needs to log it later in the journal."""
        self.flush()
        self._send(write, keep)

    def describe(self, items: dict[str, str]) -> None:
        """The run's description (MLflow's note, markdown): one line per label, empty values left out."""
        self.set_tags({ui.DESCRIPTION: ui.markdown_list(items)})

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        now = int(time.time() * 1000)
        self.log_points([Metric(k, float(v), now, int(step)) for k, v in metrics.items()])
        stale = time.monotonic() - self._flushed_at >= self.flush_seconds
        if stale or len(self._metrics) >= MAX_METRICS_PER_BATCH or (self.flush_when is not None and self.flush_when(metrics)):
            self.flush()

    def log_points(self, points: list[Metric]) -> None:
        """Buffer `points`, less those the store already holds (a resumed run, a repeated upload)."""
        self._metrics += [m for m in points if m.step > self._stored.get(m.key, -1)]

    def flush(self) -> None:
        for i in range(0, len(self._metrics), MAX_METRICS_PER_BATCH):
            chunk, rest = self._metrics[i : i + MAX_METRICS_PER_BATCH], self._metrics[i:]
            if not self._send(
                partial(self.client.log_batch, self.id, metrics=chunk), partial(offline.Journal.log_metrics, metrics=rest)
            ):
                break
        self._metrics = []
        self._flushed_at = time.monotonic()

    def log_artifact(self, path: Path, folder: str | None = None) -> None:
        self.flush()
        self._send(partial(self.client.log_artifact, self.id, str(path), folder), lambda j: j.log_artifact(path, folder))

    def end(self, status: int = RunStatus.FINISHED) -> None:
        if self.monitor is not None:
            self.monitor.finish()
        self.flush()
        name = RunStatus.to_string(status)
        self._send(partial(self.client.set_terminated, self.id, name), lambda j: j.end(name))

    def __enter__(self) -> "Run":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        """FINISHED, KILLED when the user stopped it (Ctrl-C, SIGTERM) or its job did (`Stopped`), FAILED on any other error.
        A run that went offline ends with `StoreOutage` (unless another error is on its way).
        The job's log goes with it, whatever the outcome: a failed run's log is where to look.
        Ctrl-C (again) or SIGTERM while the run ends waits until it has ended (daqn.signals)."""
        with signals.deferred(deliver=exc_type is None):
            try:
                if self.log_file is not None and self.log_file.is_file():
                    self.log_artifact(self.log_file)
                if exc_type is None:
                    self.end(RunStatus.FINISHED)
                elif issubclass(exc_type, (KeyboardInterrupt, SystemExit, Stopped)):
                    self.end(RunStatus.KILLED)
                else:
                    self.end(RunStatus.FAILED)
            except (MlflowException, OSError, SQLAlchemyError) as error:
                if exc_type is None:
                    raise
                log.error("MLflow run %s could not be closed (%s); what stopped it follows", self.id, store.first_line(error))
                return
        if self.journal is not None:
            if exc_type is None:
                raise StoreOutage(self.journal.message())
            log.error("%s", self.journal.message())


TERMINAL = ("FINISHED", "FAILED", "KILLED")


def upload(
    folder: Path,
    uri: str | None = None,
    model: Callable[[offline.Journal], Callable[[mlflow.MlflowClient, "Run"], None] | None] | None = None,
    finished: Callable[[mlflow.MlflowClient, StoredRun], None] | None = None,
) -> tuple[str, int, int]:
    """Send a journal to its run; return the run id and the numbers of metric points and artifacts sent.

    The journal is data: it is checked whole (offline.Journal.check_intact, its checkpoint's and `model`'s reading of it,
    its binding to the run) before anything is sent, so a refused one leaves the store as it was. It goes to `uri`,
    the store the user names, or else to the one it names only when that is the user's own (store.tracking_uri:
    $MLFLOW_TRACKING_URI or the project's): a planted `run.json` never sends the user's credentials elsewhere.

    It writes only into the run it began in (its key's digest is in the run's `journal_keys`), never into a run the
    store holds FINISHED (a result is never rewritten: a rerun finished it, or this journal's own upload did, which its
    receipt says), and never points past the run's protocol (`train.steps`). Safe to repeat and safe when stale: it
    only adds what the store lacks (points, params, files), never moves a status back, never replaces a newer
    checkpoint (by its manifest's step), and, with `model`, logs the model a finished run could not log offline
    (`model(journal)` reads it and gives what logs it, or None). A run it finishes is handed to `finished` (the study's
    bookkeeping of replicates)."""
    journal = offline.Journal(folder)
    journal.check_intact()
    record = journal.record
    if uri is not None:
        uri = credentials.taken(uri)
    else:
        uri = store.tracking_uri()
        if record["tracking_uri"].rstrip("/") != uri.rstrip("/"):
            named = credentials.shown(record["tracking_uri"])
            raise offline.DamagedJournal(
                f"{folder} names the store {named}, not yours ({credentials.shown(uri)}); nothing was sent. If that "
                f"store is the run's, send it there: python -m daqn.commands.upload --tracking-uri {named} {folder}"
            )
    params, tags, points = journal.params(), journal.tags(), journal.metrics()
    vouched = journal.checkpoint_vouched()
    if vouched:  # a checkpoint goes only if it is one DAQN wrote: its manifest is no proof (a planted pair matches)
        _checked_checkpoint(journal)
    log_model = model(journal) if model is not None and record["status"] == "FINISHED" else None
    client = mlflow.MlflowClient(tracking_uri=uri)
    run_id = record["run_id"]
    try:
        stored = client.get_run(run_id)
    except MlflowException as error:
        if error.error_code != "RESOURCE_DOES_NOT_EXIST":
            raise
        raise offline.DamagedJournal(f"{folder} names run {run_id}, which the store does not hold") from error
    if not journal.bound_to(stored.data.tags):
        raise offline.DamagedJournal(
            f"{folder} was not written by a process that held run {run_id} (its key matches none the run was given)"
        )
    if stored.info.status == "FINISHED":
        if journal.receipt() == run_id:
            return run_id, 0, 0  # uploaded before: a repeat adds nothing
        raise offline.DamagedJournal(
            f"run {run_id} is FINISHED in the store, and a finished result is never rewritten (a rerun finished it "
            f"after {folder} was written)"
        )
    steps = stored.data.params.get("train.steps", params.get("train.steps"))
    if stored.data.tags.get("stage") == "dqn" and steps is not None:
        past = [m for m in points if m.step > int(steps)]
        if past:
            raise offline.DamagedJournal(
                f"{folder} holds points past run {run_id}'s protocol ({past[0].key} at step {past[0].step}, train.steps={steps})"
            )
    ended = stored.info.status in TERMINAL
    run = Run.resume(client, run_id, reopen=not ended and record["status"] is not None, bind=False)
    run.log_params({k: v for k, v in params.items() if k not in stored.data.params})
    run.set_tags({k: v for k, v in tags.items() if k not in stored.data.tags})
    run.log_points(points)
    sent_points = len(run._metrics)
    run.flush()
    present = {a.path for a in client.list_artifacts(run.id)}
    # the store's checkpoint as it was before this upload: read again after the kept manifest went up, it would make
    # the kept checkpoint look as old as the store's and stay behind (the artifacts come in no fixed order)
    stored_step = _stored_checkpoint_step(client, run.id)
    sent = 0
    for path, artifact_folder in journal.artifacts():
        name = f"{artifact_folder}/{path.name}" if artifact_folder else path.name
        if name in (manifest.CHECKPOINT, manifest.MANIFEST):
            if not vouched:
                log.warning("%s: the kept checkpoint does not match its manifest; the store's own stays", folder)
                continue
            if manifest.step_of(path.with_name(manifest.MANIFEST)) <= stored_step:
                continue  # the store's checkpoint is as new or newer: a rerun went on from it
        elif ended and name in present:
            continue
        run.log_artifact(path, artifact_folder)
        sent += 1
    if log_model is not None and not (stored.outputs and stored.outputs.model_outputs):
        log_model(client, run)
    if record["status"] is not None and not ended:  # else it stopped offline: left RUNNING, its command resumes it
        client.set_terminated(run.id, record["status"])
        if record["status"] == "FINISHED" and finished is not None:
            finished(client, stored)
    journal.mark_uploaded(run.id)
    return run.id, sent_points, sent


def _checked_checkpoint(journal: offline.Journal) -> None:
    """Refuse (DamagedJournal) a kept checkpoint that does not load as DAQN's: weights only, a state and a config."""
    from daqn import torchfile  # torch, imported only for an upload: the analysis imports this module too

    path = journal.folder / offline.ARTIFACTS / manifest.CHECKPOINT
    try:
        saved = torchfile.load(path, "checkpoint")
    except torchfile.UnreadableFile as error:
        raise offline.DamagedJournal(str(error)) from error
    if not (isinstance(saved, dict) and isinstance(saved.get("state"), dict) and isinstance(saved.get("config"), dict)):
        raise offline.DamagedJournal(f"{path} loads, but is not a DAQN checkpoint (a state and its config)")


def _stored_checkpoint_step(client: mlflow.MlflowClient, run_id: str) -> int:
    """The step of the checkpoint the store holds for `run_id`, by its manifest (-1 for none)."""
    try:
        return manifest.step_of(Path(client.download_artifacts(run_id, manifest.MANIFEST)))
    except (MlflowException, OSError):
        return -1


def job_log() -> Path | None:
    """This Hydra job's log file (`run.log` in its output folder), outside a Hydra job None."""
    if not HydraConfig.initialized():
        return None
    hydra = HydraConfig.get()
    return Path(hydra.runtime.output_dir) / f"{hydra.job.name}.log"


def open_run(
    store: Store,
    name: str,
    tags: dict[str, str],
    local: Path | None = None,
    parent: str | None = None,
    flush_when: Callable[[dict[str, float]], bool] | None = None,
) -> Run:
    """A new run in the store's experiment with `tags` and MLflow's source fields (the code's commit,
    the entry script), under `parent` if given. With `local`, the folder that keeps its journal
    should the store stop answering. The job's log is uploaded with it when it ends."""
    tags = provenance.source_tags() | tags | ({"mlflow.parentRunId": parent} if parent else {})
    return Run(
        store.client,
        store.experiment_id,
        name,
        tags,
        local=local,
        log_file=job_log(),
        system_metrics=store.system_metrics,
        flush_when=flush_when,
    )
