import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

# Each pytest-xdist worker gets its share of the cores for torch, and so do the jobs it starts (they inherit it): two
# workers of two threads each on two cores spin-wait for one another, and the small networks here ran several times
# slower for it. Set before anything imports torch; a job's own `threads` still overrides it.
if "PYTEST_XDIST_WORKER_COUNT" in os.environ:
    xdist_workers = int(os.environ["PYTEST_XDIST_WORKER_COUNT"])
    os.environ.setdefault("OMP_NUM_THREADS", str(max(1, len(os.sched_getaffinity(0)) // xdist_workers)))

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

import daqn.cli  # noqa: F401  (prepares the configs on import, as for every command)

ROOT = Path(__file__).resolve().parent.parent
CONF = ROOT / "conf"

# Small enough for seconds per job, large enough to exercise every stage.
# The most any process the suite starts may take: a ceiling for a busy machine (a CI runner beside other
# work), never a measure of speed. Every wait polls for what it waits for and ends as soon as it is there.
CEILING = int(os.environ.get("DAQN_TEST_CEILING", "1800"))

# What a unit test may not do: start a process or open a network socket (make test-unit runs only them).
INTEGRATION = "integration"
UNIT = "unit"


def pytest_collection_modifyitems(items):
    """Every test is `integration` (jobs, sweeps, servers, Ray, the browser: marked so in its file) or `unit`; the
    integration tests go first, so that the workers end on the short unit tests, not one on a long job the other
    waits for (xdist hands out tests in this order)."""
    for item in items:
        if item.get_closest_marker("browser") and not item.get_closest_marker(INTEGRATION):
            item.add_marker(INTEGRATION)
        if not item.get_closest_marker(INTEGRATION):
            item.add_marker(UNIT)
    items.sort(key=lambda item: item.get_closest_marker(UNIT) is not None)  # stable: each file's order kept


# The files whose tests share a costly fixture they would otherwise each build on both workers (the browser's server
# with its sweep: about 80 s here). The rest go test by test to whichever worker is free, so that no long file holds
# up the run (pytest-xdist's own `loadgroup` does not group under pytest 9.2: it renames `item._nodeid`, which pytest
# no longer reads).
KEPT_TOGETHER = {"tests/test_browser.py"}


def pytest_xdist_make_scheduler(config, log):
    """`--dist load` (make test), each test alone except the files of KEPT_TOGETHER, each one work unit."""
    if config.getvalue("dist") != "load":
        return None
    from xdist.scheduler import LoadScopeScheduling

    class EachTestOrItsFile(LoadScopeScheduling):
        def _split_scope(self, nodeid: str) -> str:
            file = nodeid.split("::", 1)[0]
            return file if file in KEPT_TOGETHER else nodeid

    return EachTestOrItsFile(config, log)


class StartedProcess(AssertionError):
    pass


@pytest.fixture(autouse=True)
def unit_tests_start_no_process(request, monkeypatch):
    """A test marked unit that starts a process or opens a socket fails, naming what it did, so the marks stay true."""
    if not request.node.get_closest_marker(UNIT):
        return

    def refuse(what):
        def refused(*args, **kwargs):
            raise StartedProcess(f"a unit test {what}: mark it pytest.mark.integration")

        return refused

    import multiprocessing.process

    monkeypatch.setattr(subprocess.Popen, "__init__", refuse("started a subprocess"))
    monkeypatch.setattr(multiprocessing.process.BaseProcess, "start", refuse("started a process"))
    monkeypatch.setattr(socket.socket, "connect", refuse("opened a network connection"))
    monkeypatch.setattr(socket.socket, "bind", refuse("bound a network port"))


TINY = [
    "train.steps=40",
    "train.log_every=10",
    "eval.every=20",
    "eval.episodes=3",
    "pretrain.samples=64",
    "autoencoder.epochs=2",
    "agent.warmup=5",
]


def options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def make_cfg(*overrides: str) -> DictConfig:
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


@pytest.fixture(scope="session")
def migrated_store_file(tmp_path_factory) -> Path:
    """A SQLite MLflow store that holds MLflow's tables and nothing else: making them (MLflow's migrations) took 3-5 s
    on the 2-core machines here, a copy of this file milliseconds."""
    import mlflow

    path = tmp_path_factory.mktemp("migrated") / "mlflow.db"
    mlflow.MlflowClient(f"sqlite:///{path}").search_experiments()
    return path


def copy_of(migrated: Path, folder: Path) -> Path:
    """A new store in `folder` begun with MLflow's tables (a copy of `migrated`), its file."""
    copy = folder / "mlflow.db"
    shutil.copyfile(migrated, copy)
    return copy


@pytest.fixture(scope="session")
def store(migrated_store_file, tmp_path_factory) -> str:
    """One SQLite MLflow store for the session; tests use own experiments. It begins with its tables: a test's client
    and the job it starts would otherwise both make them at once, and collide."""
    return f"sqlite:///{copy_of(migrated_store_file, tmp_path_factory.mktemp('mlruns'))}"


@pytest.fixture
def own_store(migrated_store_file, tmp_path) -> str:
    """A store of this test's own (its Optuna studies, its experiments' ids and names), empty but for MLflow's tables;
    the tests of a store that does not exist yet make theirs themselves."""
    return f"sqlite:///{copy_of(migrated_store_file, tmp_path)}"


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


# MLflow's own job runner (its GenAI scorers; DAQN runs none): eight huey consumers that each import MLflow as the
# server starts, about 28 CPU-seconds that a 2-core machine took from the server and the jobs under test.
NO_JOB_RUNNER = {"MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}


@contextmanager
def mlflow_server(folder: Path, port: int, backend: str | None = None, app: str | None = None, env=None,
                  tables: Path | None = None) -> Iterator[str]:  # fmt: skip
    """A real `mlflow server` on `port` (its store `backend`, else SQLite in `folder`, begun as a copy of the store
    file `tables` where given and the folder has none; artifacts in `folder`, served through it; the app `app`, e.g.
    basic-auth, with `env` added), as docs/scale-out.md starts one; its URI."""
    if backend is None and tables is not None and not (folder / "mlflow.db").exists():
        copy_of(tables, folder)
    command = [str(Path(sys.executable).parent / "mlflow"), "server", "--host", "127.0.0.1", "--port", str(port),
               "--workers", "1", "--backend-store-uri", backend or f"sqlite:///{folder / 'mlflow.db'}",
               "--artifacts-destination", str(folder / "artifacts")]  # fmt: skip
    if app:
        command += ["--app-name", app]
    with open(folder / f"server-{port}.log", "ab") as log:
        server = subprocess.Popen(
            command, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=os.environ | NO_JOB_RUNNER | (env or {})
        )
    uri = f"http://127.0.0.1:{port}"
    try:
        started = time.monotonic()
        while True:
            try:
                with urllib.request.urlopen(f"{uri}/health", timeout=10):
                    break
            except OSError:
                if server.poll() is not None or time.monotonic() > started + CEILING:
                    raise RuntimeError(
                        f"mlflow server at {uri} did not answer {uri}/health within {time.monotonic() - started:.0f} s "
                        f"(exit code {server.poll()}): {(folder / f'server-{port}.log').read_text()[-2000:]}"
                    ) from None
                time.sleep(0.3)
        yield uri
    finally:
        os.killpg(server.pid, signal.SIGKILL)  # the server and its workers, as a crash would
        server.wait()
