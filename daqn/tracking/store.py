"""Where runs are stored, and reading them back: the local SQLite store or a tracking server."""

import fcntl
import logging
import os
import tempfile
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import mlflow
from mlflow.entities import Run
from mlflow.exceptions import MlflowException
from mlflow.utils.validation import MAX_EXPERIMENT_NAME_LENGTH
from omegaconf import DictConfig
from sqlalchemy.exc import SQLAlchemyError

from daqn import paths
from daqn.errors import ConfigError, StoreFault, shown
from daqn.tracking import credentials

# MLflow's answers that a request was wrong (a bad name, a missing run), not that the store failed.
REFUSALS = frozenset(
    {
        "INVALID_PARAMETER_VALUE",
        "RESOURCE_ALREADY_EXISTS",
        "RESOURCE_DOES_NOT_EXIST",
        "INVALID_STATE",
        "BAD_REQUEST",
        "PERMISSION_DENIED",
        "UNAUTHENTICATED",
    }
)


def is_outage(error: BaseException) -> bool:
    """Whether `error` says the store is unreachable or failing (go offline, say so), not that it refused a request."""
    if isinstance(error, MlflowException):
        return error.error_code not in REFUSALS
    return isinstance(error, OSError | SQLAlchemyError)


def first_line(error: BaseException, most: int = 300) -> str:
    """An error's message as one line (MLflow's and SQLAlchemy's run to dozens)."""
    text = str(getattr(error, "orig", None) or error).strip()
    return (text.splitlines()[0] if text else type(error).__name__)[:most]


class OneLine(logging.Filter):
    """MLflow's database layer logs each SQLAlchemy error it catches at ERROR with its traceback and SQL (65 lines for
    a locked store) before raising it, and the project then explains the fault itself (its journal, a StoreFault):
    its record is held to one line, the error's first line."""

    def filter(self, record: logging.LogRecord) -> bool:
        said = record.getMessage().strip().splitlines()
        caught = record.exc_info[1] if record.exc_info else None
        record.msg = (said[0].rstrip(".") if said else "") + (f": {first_line(caught)}" if caught is not None else "")
        record.args, record.exc_info, record.exc_text = (), None, None
        return True


logging.getLogger("mlflow.store.db.utils").addFilter(OneLine())


def tracking_uri(configured: str | None = None) -> str:
    """`configured` (tracking.uri), else $MLFLOW_TRACKING_URI, else SQLite in the project's mlruns/; without user info
    (daqn.tracking.credentials)."""
    uri = configured or os.environ.get("MLFLOW_TRACKING_URI")
    if uri:
        return credentials.taken(uri)  # a password in it goes where MLflow reads one, never into a message
    return f"sqlite:///{paths.ROOT / 'mlruns' / 'mlflow.db'}"


def _artifact_location(tracking: DictConfig, uri: str) -> str | None:
    """Artifacts sit beside a SQLite store; a server decides for itself."""
    if tracking.artifacts:
        return Path(tracking.artifacts).resolve().as_uri()
    if uri.startswith("sqlite:///"):
        return (Path(uri.removeprefix("sqlite:///")).parent / "artifacts").as_uri()
    return None


@contextmanager
def exclusive(uri: str) -> Iterator[None]:
    """One process at a time makes a first-use write to a SQLite store (its schema, an experiment, an
    experiment's tags): jobs that start together on a new store would otherwise race MLflow's
    check-then-insert and fail (UNIQUE constraint) or leave it unopenable. A server serialises itself."""
    if not uri.startswith("sqlite:///"):
        yield
        return
    database = Path(uri.removeprefix("sqlite:///"))
    database.parent.mkdir(parents=True, exist_ok=True)
    with open(database.parent / f"{database.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


@dataclass(frozen=True)
class Store:
    """An opened store: a client on it, the configured experiment's id (created if new), its URI and how
    often the runs opened in it sample system metrics (None: never). Opened once per job and handed on."""

    client: mlflow.MlflowClient
    experiment_id: str
    uri: str
    system_metrics: float | None = None

    @staticmethod
    def open(tracking: DictConfig) -> "Store":
        """The store `tracking` configures; one that cannot be opened (a damaged database, a server that
        fails or hangs) is a StoreFault."""
        client, experiment_id = client_for(tracking)
        every = float(tracking.system_metrics_every) if tracking.get("system_metrics") else None
        return Store(client, experiment_id, client.tracking_uri, every)

    def runs_with(self, tags: dict[str, str], finished: bool = False, most: int = 1000) -> list[Run]:
        """Runs of the experiment carrying all `tags` (finished ones only, or any), newest first."""
        conditions = [f"tags.{k} = '{v}'" for k, v in tags.items()] + (["attributes.status = 'FINISHED'"] if finished else [])
        return self.client.search_runs(
            [self.experiment_id], " and ".join(conditions), order_by=["attributes.start_time DESC"], max_results=most
        )

    def download(self, run_id: str, artifact: str, folder: Path | None) -> Path:
        """One artifact of a run, fetched into `folder` (a temporary one if None)."""
        return download(run_id, artifact, folder, self.uri)


def client_for(tracking: DictConfig) -> tuple[mlflow.MlflowClient, str]:
    """A client on the configured store and the id of the configured experiment (created if new): what
    Store.open opens; a store that cannot be opened is a StoreFault."""
    uri = tracking_uri(tracking.uri)
    try:
        return _client_for(tracking, uri)
    except (MlflowException, SQLAlchemyError) as error:
        if not is_outage(error):
            raise
        locked = "database is locked" in str(error)
        damaged = isinstance(error, SQLAlchemyError) or "DatabaseError" in str(error)
        if locked:
            why = "is locked by another process (database is locked): wait for it, or stop the process that holds it"
        elif damaged:
            why = (
                f"cannot be read ({first_line(error)}): it is damaged or not an MLflow database; move it aside "
                "(its runs stay in it) or choose another tracking.uri"
            )
        else:
            why = f"does not answer ({first_line(error)}): check the server, or use tracking=local"
        raise StoreFault(f"the MLflow store {uri} {why}") from error


def _client_for(tracking: DictConfig, uri: str) -> tuple[mlflow.MlflowClient, str]:
    with exclusive(uri):  # opening the store creates its tables if it is new
        client = mlflow.MlflowClient(tracking_uri=uri)
        experiment = client.get_experiment_by_name(tracking.experiment)
        if experiment is not None:
            wanted = _artifact_location(tracking, uri) if tracking.artifacts else None
            if wanted and experiment.artifact_location.rstrip("/") != wanted.rstrip("/"):
                raise ConfigError(
                    f"tracking.artifacts={tracking.artifacts} but experiment {tracking.experiment!r} keeps its artifacts at "
                    f"{experiment.artifact_location} (MLflow fixes it when an experiment is created); "
                    "name a new tracking.experiment, or drop tracking.artifacts"
                )
            return client, experiment.experiment_id
        return client, client.create_experiment(tracking.experiment, artifact_location=_artifact_location(tracking, uri))


def check_experiment_name(name: str) -> None:
    """Refuse, before any work, an experiment name MLflow would refuse (its length limit)."""
    if len(str(name)) > MAX_EXPERIMENT_NAME_LENGTH:
        raise ConfigError(
            f"tracking.experiment={shown(name)} is longer than MLflow's {MAX_EXPERIMENT_NAME_LENGTH} characters; "
            "choose a shorter name"
        )


def writable(folder: Path, what: str) -> None:
    """Refuse, before any work, a folder this job will have to write to but cannot."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as error:
        raise ConfigError(f"{what} {folder} is not writable ({error.strerror or error})") from error


def check_writable(tracking: DictConfig) -> None:
    """The local store's folder and the artifact folder must take files."""
    uri = tracking_uri(tracking.uri)
    if uri.startswith("sqlite:///"):
        writable(Path(uri.removeprefix("sqlite:///")).parent, "the MLflow store's folder")
    location = _artifact_location(tracking, uri)
    if location and location.startswith("file://"):
        writable(Path(location.removeprefix("file://")), "the artifact folder (tracking.artifacts)")


def check_reachable(configured: str | None, timeout: float = 5.0) -> None:
    """A tracking server must answer within `timeout` seconds before any work (MLflow itself retries for minutes)."""
    uri = tracking_uri(configured)
    if not uri.startswith(("http://", "https://")):
        return
    try:
        request = urllib.request.Request(f"{uri.rstrip('/')}/health", headers=credentials.basic_auth())
        with urllib.request.urlopen(request, timeout=timeout) as reply:
            reply.read()
    except (urllib.error.URLError, OSError, ValueError) as error:
        reason = getattr(error, "reason", error)
        raise ConfigError(
            f"tracking.uri={uri} does not answer ({reason}); start the server (see docs/scale-out.md) or use tracking=local"
        ) from error


def download(run_id: str, artifact: str, folder: Path | None, uri: str | None = None) -> Path:
    """One artifact of a run, fetched into `folder` (a temporary one if None) from the store `uri` names."""
    return Path(
        mlflow.artifacts.download_artifacts(
            run_id=run_id, artifact_path=artifact, dst_path=str(folder) if folder else None, tracking_uri=tracking_uri(uri)
        )
    )
