"""Where runs are stored, and reading them back: the local SQLite store or a tracking server."""

import fcntl
import os
import tempfile
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import mlflow
from mlflow.entities import Run
from omegaconf import DictConfig

from daqn import paths
from daqn.errors import ConfigError


def tracking_uri(configured: str | None = None) -> str:
    """`configured` (tracking.uri), else $MLFLOW_TRACKING_URI, else SQLite in the project's mlruns/."""
    uri = configured or os.environ.get("MLFLOW_TRACKING_URI")
    if uri:
        return uri
    return f"sqlite:///{paths.ROOT / 'mlruns' / 'mlflow.db'}"


def _artifact_location(tracking: DictConfig, uri: str) -> str | None:
    """Artifacts sit beside a SQLite store; a server decides for itself."""
    if tracking.artifacts:
        return Path(tracking.artifacts).resolve().as_uri()
    if uri.startswith("sqlite:///"):
        return (Path(uri.removeprefix("sqlite:///")).parent / "artifacts").as_uri()
    return None


@contextmanager
def _creating(uri: str) -> Iterator[None]:
    """One process at a time creates a SQLite store's schema or an experiment in it: jobs that start
    together on a new store would otherwise race MLflow's migrations and can leave it unopenable."""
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


def client_for(tracking: DictConfig) -> tuple[mlflow.MlflowClient, str]:
    """A client on the configured store and the id of the configured experiment (created if new)."""
    uri = tracking_uri(tracking.uri)
    with _creating(uri):  # opening the store creates its tables if it is new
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
        with urllib.request.urlopen(f"{uri.rstrip('/')}/health", timeout=timeout) as reply:
            reply.read()
    except (urllib.error.URLError, OSError, ValueError) as error:
        reason = getattr(error, "reason", error)
        raise ConfigError(
            f"tracking.uri={uri} does not answer ({reason}); start the server (see the README) or use tracking=local"
        ) from error


def runs_with(tracking: DictConfig, tags: dict[str, str], finished: bool = False, most: int = 1000) -> list[Run]:
    """Runs of the configured experiment carrying all `tags` (finished ones only, or any), newest first."""
    client, experiment_id = client_for(tracking)
    conditions = [f"tags.{k} = '{v}'" for k, v in tags.items()] + (["attributes.status = 'FINISHED'"] if finished else [])
    return client.search_runs(
        [experiment_id], " and ".join(conditions), order_by=["attributes.start_time DESC"], max_results=most
    )


def find_run(tracking: DictConfig, tags: dict[str, str], finished: bool = True) -> Run | None:
    """The newest run of the configured experiment carrying all `tags` (finished ones only, or any)."""
    runs = runs_with(tracking, tags, finished, most=1)
    return runs[0] if runs else None


def download(run_id: str, artifact: str, folder: Path | None, uri: str | None = None) -> Path:
    """One artifact of a run, fetched into `folder` (a temporary one if None) from the store `uri` names."""
    return Path(
        mlflow.artifacts.download_artifacts(
            run_id=run_id, artifact_path=artifact, dst_path=str(folder) if folder else None, tracking_uri=tracking_uri(uri)
        )
    )
