"""Beyond one machine: Hydra's Ray and submitit launchers on real engines, runs in a real `mlflow
server` (SQLite and PostgreSQL), and the auto-encoder that two jobs need at once trained once."""

import logging
import os
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import mlflow
import pytest
from omegaconf import OmegaConf

from daqn import cli
from tests import warm
from tests.conftest import CEILING, ROOT, free_port, make_cfg, mlflow_server
from tests.jobs import RESUMABLE_VIA_SERVER, held_job

pytestmark = pytest.mark.integration  # jobs in processes, sweeps, servers

TINY_SWEEP = ["-m", "pretrain=none", "train.steps=100", "train.log_every=10", "eval.every=50", "eval.episodes=2",
              "agent.warmup=5", "threads=1", "launch.mem_gb=1"]  # fmt: skip


# Session-wide, as are the Ray cluster and the browser's: pytest-xdist sends each test to whichever worker is free,
# and a module's fixture would stop and start again whenever a worker ran another file's test in between.
@pytest.fixture(scope="session")
def server(tmp_path_factory, migrated_store_file):
    folder = tmp_path_factory.mktemp("server")
    with mlflow_server(folder, free_port(), tables=migrated_store_file) as uri:
        yield uri


def sweep(server, tmp_path, experiment, *overrides, timeout=CEILING):
    """`python run.py -m ...` into `server`; the parent run and the DQN runs of `experiment`."""
    command = [sys.executable, str(ROOT / "run.py"), *TINY_SWEEP, "tracking=server", f"tracking.uri={server}",
               f"tracking.experiment={experiment}", f"hydra.sweep.dir={tmp_path / 'sweep'}", *overrides]  # fmt: skip
    start = time.perf_counter()
    done = warm.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=timeout)  # not the project folder
    assert done.returncode == 0, (done.stdout + done.stderr)[-4000:]
    client = mlflow.MlflowClient(server)
    found = client.search_runs([client.get_experiment_by_name(experiment).experiment_id])
    parents = [r for r in found if r.data.tags.get("stage") == "sweep"]
    print(f"{experiment}: {time.perf_counter() - start:.1f} s for the sweep command")
    return parents, [r for r in found if r.data.tags.get("stage") == "dqn"], found


def assert_one_parent_with(parents, jobs, seeds):
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"
    assert sorted(int(r.data.tags["seed"]) for r in jobs) == seeds
    assert {r.info.status for r in jobs} == {"FINISHED"}
    assert {r.data.tags["mlflow.parentRunId"] for r in jobs} == {parents[0].info.run_id}


@pytest.mark.parametrize("launcher", sorted(cli.LAUNCHERS))
def test_every_launcher_takes_each_jobs_resources_from_launch(launcher):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", [f"hydra/launcher={launcher}", "launch.cpus=3", "launch.gpus=1", "launch.mem_gb=2",
                                 "launch.timeout_min=90", "launch.parallel=5"], return_hydra_config=True)  # fmt: skip
    given = OmegaConf.to_container(cfg.hydra.launcher, resolve=True)
    expected = {
        "joblib": {"n_jobs": 5},
        "ray": {"ray": {"init": {"address": None, "object_store_memory": None},
                        "remote": {"num_cpus": 3, "num_gpus": 1, "memory": 2 * 2**30}}},
        "submitit_local": {"cpus_per_task": 3, "gpus_per_node": 1, "mem_gb": 2, "timeout_min": 90},
        "submitit_slurm": {"cpus_per_task": 3, "gpus_per_node": 1, "mem_gb": 2, "timeout_min": 90, "array_parallelism": 5},
    }[launcher]  # fmt: skip
    assert {k: given[k] for k in expected} == expected


def test_a_launcher_that_is_not_installed_is_named_with_its_extra(monkeypatch):
    real_import = cli.importlib.import_module

    def without_ray(name, *args):
        if name.startswith("hydra_plugins.hydra_ray_launcher"):
            raise ImportError(name)
        return real_import(name, *args)

    monkeypatch.setattr(cli.importlib, "import_module", without_ray)
    assert (
        cli.launcher_installed(["seed=1", "hydra/launcher=ray"])
        == "hydra/launcher=ray needs its plug-in: pip install -e '.[ray]'"
    )
    assert cli.launcher_installed(["hydra/launcher=slurm"]).startswith("hydra/launcher=slurm; valid: joblib, ray")
    assert cli.launcher_installed(["hydra/launcher=joblib"]) is None


def test_launch_settings_are_not_part_of_a_runs_identity():
    from daqn import resume

    data = {"env": {}}
    assert resume.run_key(make_cfg("launch.cpus=8", "launch.parallel=4"), data) == resume.run_key(make_cfg(), data)
    assert resume.protocol_key(make_cfg("launch.parallel=4"), data) == resume.protocol_key(make_cfg(), data)


@pytest.fixture(scope="session")
def ray_cluster():
    """A real Ray cluster on this machine, started as a user would (`ray start --head`)."""
    ray, port = str(Path(sys.executable).parent / "ray"), free_port()
    # A throwaway cluster without token auth, whatever ~/.ray/auth_token an earlier local ray.init() left.
    # Ray runs its workers at niceness 15: beside two busy cores (make test-loaded, a CI runner's other work) a
    # job there gets about 2% of a core, and a 40-step CartPole job had not finished its imports after 4 minutes.
    saved = {k: os.environ.get(k) for k in ("RAY_AUTH_MODE", "RAY_USAGE_STATS_ENABLED", "RAY_worker_niceness")}
    os.environ.update(RAY_AUTH_MODE="disabled", RAY_USAGE_STATS_ENABLED="0", RAY_worker_niceness="0")  # the driver inherits them
    env = dict(os.environ)
    started = subprocess.run([ray, "start", "--head", f"--port={port}", "--num-cpus=4", "--include-dashboard=false",
                              "--disable-usage-stats"], env=env, capture_output=True, text=True, timeout=CEILING)  # fmt: skip
    assert started.returncode == 0, started.stdout + started.stderr
    try:
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run([ray, "stop", "--force"], env=env, capture_output=True, timeout=CEILING)
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def test_a_sweep_through_a_ray_cluster_lands_under_one_parent_in_the_server(server, ray_cluster, tmp_path):
    parents, jobs, _ = sweep(server, tmp_path, "ray-sweep", "seed=0,1", "hydra/launcher=ray",
                             f"hydra.launcher.ray.init.address={ray_cluster}")  # fmt: skip
    assert_one_parent_with(parents, jobs, [0, 1])
    assert parents[0].data.tags["swept_keys"] == '["seed"]' and {r.data.tags["variant"] for r in jobs} == {"dqn"}


def test_a_sweep_through_submitits_local_executor_lands_under_one_parent_in_the_server(server, tmp_path):
    parents, jobs, _ = sweep(server, tmp_path, "submitit-sweep", "seed=0,1", "hydra/launcher=submitit_local")
    assert_one_parent_with(parents, jobs, [0, 1])
    assert any((tmp_path / "sweep" / ".submitit").iterdir())  # submitit ran them


def test_two_jobs_needing_one_auto_encoder_through_the_server_train_it_once(server, tmp_path):
    _, jobs, found = sweep(server, tmp_path, "ae-race", "pretrain=all", "transfer=all,first", "seed=0", "launch.parallel=2",
                           "pretrain.samples=256", "autoencoder.epochs=30")  # fmt: skip
    trained = [r for r in found if r.data.tags.get("stage") == "autoencoder" and r.info.status == "FINISHED"]
    assert len(trained) == 1 and len(jobs) == 2
    assert {r.data.tags["pretrain_run_id"] for r in jobs} == {trained[0].info.run_id}
    assert sorted(r.data.tags["pretrain_reused"] for r in jobs) == ["false", "true"]
    stood_down = [r for r in found if r.data.tags.get("stage") == "autoencoder" and r.info.status != "FINISHED"]
    assert all(r.data.tags.get("superseded_by") == trained[0].info.run_id for r in stood_down)


def test_a_job_runs_into_a_postgresql_backed_server(tmp_path):
    psycopg2 = pytest.importorskip("psycopg2")
    database = f"daqn_{uuid.uuid4().hex[:8]}"
    try:
        admin = psycopg2.connect(host="127.0.0.1", port=5432, dbname="test", user="postgres", connect_timeout=5)
    except psycopg2.OperationalError as error:
        pytest.skip(f"needs PostgreSQL on 127.0.0.1:5432 (trust auth, database `test`): {error}")
    admin.autocommit = True
    admin.cursor().execute(f"CREATE DATABASE {database}")
    try:
        backend = f"postgresql+psycopg2://postgres@127.0.0.1:5432/{database}"
        with mlflow_server(tmp_path, free_port(), backend=backend) as uri:
            parents, jobs, _ = sweep(uri, tmp_path, "postgres-sweep", "seed=0,1", "launch.parallel=2")
            assert_one_parent_with(parents, jobs, [0, 1])
            artifacts = {a.path for a in mlflow.MlflowClient(uri).list_artifacts(jobs[0].info.run_id)}
            assert {"qnetwork.pt", "config.yaml", "run.log"} <= artifacts  # served through the server: no shared folder
    finally:
        admin.cursor().execute(f"DROP DATABASE IF EXISTS {database} WITH (FORCE)")
        admin.close()


def claim_store(store):
    from daqn.tracking import store as stores

    tracking = OmegaConf.create({"uri": store, "experiment": f"claim-{uuid.uuid4().hex[:8]}", "artifacts": None})
    opened = stores.Store.open(tracking)
    return opened, opened.client, opened.experiment_id


def test_a_job_waits_for_the_auto_encoder_another_job_is_training(store, monkeypatch, caplog):
    from daqn.tracking import claim

    monkeypatch.setattr(claim, "POLL_SECONDS", 0.1)
    caplog.set_level(logging.INFO, logger="daqn.tracking.claim")
    opened, client, experiment = claim_store(store)
    tags = {"stage": "autoencoder", "ae_key": "k"}
    other = client.create_run(experiment, tags=tags).info.run_id  # another job, still training
    threading.Timer(1.0, client.set_terminated, (other, "FINISHED")).start()
    started = []
    assert claim.finished_or_claimed(opened, tags, lambda: started.append(1), 60, "auto-encoder") == (other, None)
    assert not started and f"waiting for MLflow run {other}" in caplog.text


def test_of_two_jobs_that_claim_at_once_the_later_stands_down(store, monkeypatch):
    from daqn.tracking import claim, runs

    monkeypatch.setattr(claim, "POLL_SECONDS", 0.1)
    opened, client, experiment = claim_store(store)
    tags, mine = {"stage": "autoencoder", "ae_key": "k"}, []

    def start():  # the other job created its run a moment before this one did
        earlier = client.create_run(experiment, tags=tags, start_time=int(time.time() * 1000) - 1000).info.run_id
        threading.Timer(1.0, client.set_terminated, (earlier, "FINISHED")).start()
        mine.append(runs.Run(client, experiment, "mine", tags))
        return mine[0]

    reused, run = claim.finished_or_claimed(opened, tags, start, 60, "auto-encoder")
    assert run is None and reused != mine[0].id
    stood_down = client.get_run(mine[0].id)
    assert stood_down.info.status == "KILLED" and stood_down.data.tags["superseded_by"] == reused


def test_a_claim_that_stopped_beating_is_marked_killed_and_taken_over_at_once(store):
    from daqn.tracking import claim, runs

    opened, client, experiment = claim_store(store)
    tags = {"stage": "autoencoder", "ae_key": "k"}
    ten_minutes_ago = int(time.time() * 1000) - 10 * 60_000
    dead = client.create_run(experiment, tags=tags | {claim.HEARTBEAT: str(ten_minutes_ago + 60_000)}, start_time=ten_minutes_ago)
    start = time.monotonic()
    reused, run = claim.finished_or_claimed(opened, tags, lambda: runs.Run(client, experiment, "mine", tags), 60, "auto-encoder")
    assert time.monotonic() - start < claim.POLL_SECONDS  # not an hour's wait for its own dead claim
    assert reused is None and run is not None and client.get_run(run.id).info.status == "RUNNING"
    stale = client.get_run(dead.info.run_id)
    assert stale.info.status == "KILLED" and "no heartbeat for 540 s" in stale.data.tags["stale_claim"]


def test_a_claim_that_beats_is_waited_for_however_long_it_trains(store, monkeypatch):
    from daqn.tracking import claim, runs

    monkeypatch.setattr(claim, "POLL_SECONDS", 0.1)
    monkeypatch.setattr(claim, "HEARTBEAT_SECONDS", 0.2)
    opened, client, experiment = claim_store(store)
    tags = {"stage": "autoencoder", "ae_key": "k"}
    other = runs.Run(client, experiment, "other", tags)  # started long ago (beyond STALE_SECONDS), still beating
    client.update_run(other.id, "RUNNING")
    monkeypatch.setattr(claim, "STALE_SECONDS", 5.0)  # 25 beats: a busy machine may delay a few
    with claim.Heartbeat(other.client, other.id):
        time.sleep(6.0)  # older than STALE_SECONDS by its start, alive by its beats
        threading.Timer(0.5, client.set_terminated, (other.id, "FINISHED")).start()
        reused, run = claim.finished_or_claimed(opened, tags, lambda: runs.Run(client, experiment, "mine", tags), 60, "x")
    assert (reused, run) == (other.id, None)


def test_a_job_killed_mid_run_resumes_through_the_server(server, tmp_path):
    """kill -9, then the same command: the same run continues from the checkpoint the server holds."""
    experiment = "server-resume"
    command = [sys.executable, str(ROOT / "run.py"), *RESUMABLE_VIA_SERVER, "tracking=server", f"tracking.uri={server}",
               f"tracking.experiment={experiment}"]  # fmt: skip
    job, _ = held_job(300, tmp_path / "gate", *command[2:], f"hydra.run.dir={tmp_path / 'a'}", stdout=subprocess.DEVNULL,
                      stderr=subprocess.PIPE)  # fmt: skip
    client = mlflow.MlflowClient(server)
    (run,) = client.search_runs([client.get_experiment_by_name(experiment).experiment_id], "tags.stage = 'dqn'")
    job.kill()
    assert job.wait() == -9
    again = warm.run([*command, f"hydra.run.dir={tmp_path / 'b'}"], cwd=tmp_path, capture_output=True, text=True,
                     timeout=CEILING)  # fmt: skip
    assert again.returncode == 0 and f"resuming MLflow run {run.info.run_id}" in again.stdout, again.stderr[-3000:]
    finished = client.get_run(run.info.run_id)
    assert finished.info.status == "FINISHED"
    every, steps = int(finished.data.params["eval.every"]), int(finished.data.params["train.steps"])
    assert [m.step for m in client.get_metric_history(run.info.run_id, "eval/reward")] == list(range(0, steps + 1, every))


def test_a_team_server_with_mlflows_basic_auth_refuses_strangers_and_takes_a_job_with_its_credentials(
    migrated_store_file, tmp_path
):
    """The credentials as MLflow takes them (MLFLOW_TRACKING_USERNAME / _PASSWORD), and in the URI as a user types it
    (`http://admin:PASSWORD@host`): both jobs finish, and the password is in no output stream, job file or store file."""
    import urllib.error
    import urllib.request

    password = "a-long-test-password"
    ini = tmp_path / "auth.ini"
    ini.write_text(
        "[mlflow]\ndefault_permission = READ\n"
        f"database_uri = sqlite:///{tmp_path / 'auth.db'}\nadmin_username = admin\n"
        "authorization_function = mlflow.server.auth:authenticate_request_basic_auth\n"
    )
    secrets = {"MLFLOW_AUTH_CONFIG_PATH": str(ini), "MLFLOW_AUTH_ADMIN_PASSWORD": password,
               "MLFLOW_FLASK_SERVER_SECRET_KEY": uuid.uuid4().hex}  # fmt: skip
    store = tmp_path / "store"
    store.mkdir()
    with mlflow_server(store, free_port(), app="basic-auth", env=secrets, tables=migrated_store_file) as uri:
        with pytest.raises(urllib.error.HTTPError) as refused:  # no credentials: no runs
            urllib.request.urlopen(f"{uri}/api/2.0/mlflow/experiments/search?max_results=1", timeout=CEILING)
        assert refused.value.code == 401
        credentials = {"MLFLOW_TRACKING_USERNAME": "admin", "MLFLOW_TRACKING_PASSWORD": password}
        # The CLI gives each request to a server 10 s (daqn.cli): a loaded machine's basic-auth server, which checks the
        # password on every request, has taken longer (make test-loaded); here the job's requests get the ceiling.
        patient = {"MLFLOW_HTTP_REQUEST_TIMEOUT": str(CEILING)}
        said = []
        for seed, (given, env) in enumerate([(uri, credentials), (uri.replace("//", f"//admin:{password}@"), {})]):
            command = [sys.executable, str(ROOT / "run.py"), "pretrain=none", "train.steps=60", "eval.every=30",
                       "eval.episodes=2", "agent.warmup=5", "tracking=server", f"tracking.uri={given}",
                       "tracking.experiment=team", f"seed={seed}", f"hydra.run.dir={tmp_path / f'job{seed}'}"]  # fmt: skip
            job = warm.run(command, cwd=ROOT, capture_output=True, text=True, timeout=CEILING,
                           env=os.environ | env | patient)  # fmt: skip
            assert job.returncode == 0, job.stderr[-3000:]
            said += [job.stdout, job.stderr]
        os.environ.update(credentials)
        try:
            client = mlflow.MlflowClient(uri)
            runs = client.search_runs([client.get_experiment_by_name("team").experiment_id], "tags.stage = 'dqn'")
        finally:
            for key in credentials:
                os.environ.pop(key)
        assert sorted(r.info.status for r in runs) == ["FINISHED", "FINISHED"]
        assert {r.data.params["tracking.uri"] for r in runs} == {uri}  # what the user typed, less the password
    assert "***@" not in " ".join(said) or password not in " ".join(said)
    leaked = [
        str(f) for f in [*tmp_path.glob("job*/**/*"), *store.rglob("*")] if f.is_file() and password.encode() in f.read_bytes()
    ]
    assert password not in " ".join(said) and leaked == []


def test_a_claim_whose_process_on_this_host_is_gone_is_taken_over_without_waiting_for_its_beats(store):
    from daqn.tracking import claim, runs

    opened, client, experiment = claim_store(store)
    tags = {"stage": "autoencoder", "ae_key": "k"}
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()  # a process id that no longer runs: a job killed with -9
    host = claim.claimant()[claim.CLAIMANT].rpartition(":")[0]
    dead = client.create_run(experiment, tags=tags | {claim.CLAIMANT: f"{host}:{gone.pid}"})  # started just now
    reused, run = claim.finished_or_claimed(opened, tags, lambda: runs.Run(client, experiment, "mine", tags), 60, "x")
    assert reused is None and run is not None
    assert client.get_run(dead.info.run_id).data.tags["stale_claim"] == "its process on this host is gone"
