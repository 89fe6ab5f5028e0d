"""End to end, the store: metrics land on time, many jobs at once, and a store that is unreachable,
unwritable or stops answering mid-run loses nothing."""

import subprocess
import sys
import time
import uuid
from pathlib import Path

import mlflow
import pytest
import torch
from mlflow.artifacts import list_artifacts

from daqn import pipeline, validation
from daqn.errors import ConfigError, StoreFault
from tests import warm
from tests.conftest import CEILING, ROOT, free_port, make_cfg, mlflow_server
from tests.jobs import (
    JOB_ON_A_NEW_STORE,
    RESUMABLE_VIA_SERVER,
    bound_journal,
    dqn_run,
    held_job,
    history,
    release,
    run_cli,
    store_client,
    tiny_run,
)

pytestmark = pytest.mark.integration  # jobs in processes, sweeps, servers


class RecordingClient:
    """An MLflow client that records what reaches the store."""

    def __init__(self):
        self.batches = []

    def create_run(self, experiment_id, run_name, tags):
        return type("Created", (), {"info": type("Info", (), {"run_id": "r1"})})()

    def log_batch(self, run_id, metrics=(), params=(), tags=()):
        self.batches.append([(m.key, m.step) for m in metrics])


def test_metrics_reach_the_store_at_every_evaluation_and_within_seconds(monkeypatch):
    from daqn.study import record
    from daqn.tracking import runs

    clock = [100.0]
    monkeypatch.setattr(runs.time, "monotonic", lambda: clock[0])
    client = RecordingClient()
    run = runs.Run(client, "0", "r", {}, flush_seconds=5.0, flush_when=record.at_evaluation)  # the study's trigger
    run.log_metrics({"train/loss": 1.0}, 10)
    run.log_metrics({"train/loss": 0.9}, 20)
    assert client.batches == []  # buffered
    clock[0] += 5.0
    run.log_metrics({"train/loss": 0.8}, 30)  # the buffer is 5 s old: written
    assert client.batches == [[("train/loss", 10), ("train/loss", 20), ("train/loss", 30)]]
    run.log_metrics({"eval/reward": 9.0}, 30)  # an evaluation: written at once
    assert client.batches[-1] == [("eval/reward", 30)]


def test_jobs_that_start_together_on_a_new_store_all_land(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    gate = tmp_path / "gate"
    gate.mkdir()
    jobs = [
        warm.Popen([sys.executable, "-c", JOB_ON_A_NEW_STORE, uri, str(gate)], cwd=ROOT, stderr=subprocess.PIPE, text=True)
        for _ in range(6)
    ]
    deadline = time.monotonic() + CEILING
    while len(list(gate.glob("ready-*"))) < len(jobs):  # every interpreter has imported MLflow
        ended = [job.communicate()[1][-2000:] for job in jobs if job.poll() is not None]
        assert time.monotonic() < deadline and not ended, ended
        time.sleep(0.05)
    (gate / "go").touch()
    errors = [job.communicate(timeout=CEILING)[1] for job in jobs]
    assert [job.returncode for job in jobs] == [0] * 6, "\n".join(errors)
    client = mlflow.MlflowClient(uri)
    runs = client.search_runs([client.get_experiment_by_name("together").experiment_id])
    assert len(runs) == 6 and {r.info.status for r in runs} == {"FINISHED"}


def test_an_unreachable_tracking_server_is_named_in_seconds_before_any_work():
    start = time.perf_counter()
    with pytest.raises(ConfigError, match=r"tracking.uri=http://127.0.0.1:9 does not answer .* tracking=local"):
        validation.validate(make_cfg("tracking=server", "tracking.uri=http://127.0.0.1:9"))
    assert time.perf_counter() - start < 10


def test_artifacts_folder_that_an_existing_experiment_ignores_is_refused(store, tmp_path):
    experiment = f"test-artifacts-{uuid.uuid4().hex[:8]}"
    store_client(store, experiment, artifacts=str(tmp_path / "first"))
    store_client(store, experiment, artifacts=str(tmp_path / "first"))  # the same folder: fine
    with pytest.raises(ConfigError, match="keeps its artifacts at .*first"):
        store_client(store, experiment, artifacts=str(tmp_path / "second"))


def test_parallel_jobs_of_a_sweep_into_one_new_store_land_every_point(tmp_path):
    # Through the CLI and joblib, end to end; the race itself (six processes released at one
    # instant) is test_jobs_that_start_together_on_a_new_store_all_land's.
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"  # a store that does not exist yet
    out = run_cli("-m", "pretrain=none", "seed=range(2)", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", "threads=1",
                  "train.steps=100", "train.log_every=10", "eval.every=50", "eval.episodes=3", "agent.warmup=5",
                  f"tracking.uri={uri}", "tracking.experiment=parallel", f"hydra.sweep.dir={tmp_path / 'sweep'}")  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    client = mlflow.MlflowClient(uri)
    found = client.search_runs([client.get_experiment_by_name("parallel").experiment_id], "tags.stage = 'dqn'")
    assert sorted(int(r.data.tags["seed"]) for r in found) == list(range(2)) and {r.info.status for r in found} == {"FINISHED"}
    for run in found:  # every point of every job: 10 training windows, evaluations at 0, 50 and 100
        assert [m.step for m in client.get_metric_history(run.info.run_id, "train/loss")] == list(range(10, 101, 10))
        assert [m.step for m in client.get_metric_history(run.info.run_id, "eval/reward")] == [0, 50, 100]


def test_an_unwritable_store_or_artifact_folder_is_refused_before_any_work(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")  # nothing can be written below a file, whoever runs the test
    with pytest.raises(ConfigError, match="the MLflow store's folder .*a-file.* is not writable"):
        validation.validate(make_cfg(f"tracking.uri=sqlite:///{blocker / 'mlflow.db'}"))
    with pytest.raises(ConfigError, match=r"the artifact folder \(tracking.artifacts\) .*a-file.* is not writable"):
        validation.validate(make_cfg(f"tracking.uri=sqlite:///{tmp_path / 'mlflow.db'}", f"tracking.artifacts={blocker / 'art'}"))
    assert not (tmp_path / "mlflow.db").exists()  # refused before the store was even created


def test_a_store_that_stops_answering_before_a_run_exists_says_where_the_jobs_files_are(store, monkeypatch, tmp_path):
    from mlflow.exceptions import MlflowException

    def unreachable(self, *args, **kwargs):
        raise MlflowException("API request to http://tracking:5000 failed: connection refused")

    monkeypatch.setattr(pipeline, "_output_dir", lambda: tmp_path)
    monkeypatch.setattr(mlflow.MlflowClient, "create_run", unreachable)
    with pytest.raises(StoreFault, match=r"stopped accepting .* kept in .* resumes from the last uploaded"):
        tiny_run(store, "pretrain=none")


@pytest.mark.parametrize("films", ["video.record=false", "video.record=true"])  # films change the journal's files
def test_a_store_that_stops_answering_mid_run_loses_nothing_and_upload_completes_the_run(store, monkeypatch, tmp_path, films):
    """The store refuses every write from the job's fourth metrics batch on: the job still trains to
    the end, keeps the rest in a journal, and the upload makes the run what an uninterrupted one is. With films
    in the journal its checkpoint went up behind its manifest and was left out (the store's step read again)."""
    from mlflow.exceptions import MlflowException

    from daqn.commands import upload
    from daqn.errors import StoreOutage

    kind = "films" if films.endswith("true") else "no-films"  # each its own experiments: no run of the other is reused
    batches, original = [], mlflow.MlflowClient.log_batch

    def failing_after_three(self, run_id, metrics=(), **kwargs):
        batches.append(len(metrics))
        if len([b for b in batches if b]) > 3:
            raise MlflowException("API request to http://tracking:5000 failed: connection refused")
        return original(self, run_id, metrics=metrics, **kwargs)

    def refused(self, *args, **kwargs):
        raise MlflowException("API request to http://tracking:5000 failed: connection refused")

    overrides = ["pretrain=none", "train.steps=600", "train.log_every=50", "eval.every=200", "train.checkpoint_every=200", films]
    monkeypatch.setattr(pipeline, "_output_dir", lambda: tmp_path)
    monkeypatch.setattr(mlflow.MlflowClient, "log_batch", failing_after_three)
    monkeypatch.setattr(mlflow.MlflowClient, "set_terminated", refused)
    with pytest.raises(
        StoreOutage, match=r"stopped answering during run .* python -m daqn.commands.upload .*mlflow-offline-"
    ) as outage:
        tiny_run(store, *overrides, f"tracking.experiment=offline-{kind}")
    monkeypatch.undo()
    client = mlflow.MlflowClient(store)
    run_id = dqn_run(client, f"offline-{kind}").info.run_id
    assert client.get_run(run_id).info.status == "RUNNING" and f"mlflow-offline-{run_id}" in str(outage.value)
    journal = tmp_path / f"mlflow-offline-{run_id}"
    assert {p.name for p in (journal / "artifacts").iterdir()} >= {"checkpoint.pt", "qnetwork.pt"}
    assert (journal / "metrics.jsonl").read_text().count("eval/reward") >= 1  # the store missed evaluations

    assert upload.main(["--tracking-uri", store, str(tmp_path)]) == 0
    assert upload.main(["--tracking-uri", store, str(tmp_path)]) == 0  # a repeated upload adds nothing
    uploaded = client.get_run(run_id)
    assert uploaded.info.status == "FINISHED" and len(uploaded.outputs.model_outputs) == 1  # the policy model too
    assert {a.path for a in list_artifacts(run_id=run_id, tracking_uri=store)} >= {"checkpoint.pt", "qnetwork.pt", "config.yaml"}
    result, _ = tiny_run(store, *overrides, f"tracking.experiment=online-{kind}")
    assert history(client, run_id) == history(client, result["run_id"])


def test_a_stale_journal_of_a_run_a_rerun_finished_is_refused_and_changes_nothing(store, tmp_path, capsys):
    """A job went offline and was killed; a rerun finished the run; the old journal is uploaded later: a finished result
    is never rewritten, even by a journal bound to its run."""
    from daqn.commands import upload
    from daqn.tracking import manifest

    client = mlflow.MlflowClient(store)
    experiment = client.create_experiment(f"stale-{uuid.uuid4().hex[:8]}")
    run_id = client.create_run(experiment, tags={"stage": "dqn"}).info.run_id
    final = tmp_path / "final"
    final.mkdir()
    (final / manifest.CHECKPOINT).write_bytes(b"the final checkpoint")
    for path in (final / manifest.CHECKPOINT, manifest.write(final / manifest.CHECKPOINT, 600)):
        client.log_artifact(run_id, str(path))
    client.log_metric(run_id, "eval/reward", 50.0, step=600)
    client.set_terminated(run_id, "FINISHED")

    old = tmp_path / "old"
    old.mkdir()
    torch.save({"state": {"step": 200}, "config": {}}, old / manifest.CHECKPOINT)  # one that loads as DAQN's
    journal = bound_journal(client, run_id, tmp_path / f"mlflow-offline-{run_id}", store)
    for path in (old / manifest.CHECKPOINT, manifest.write(old / manifest.CHECKPOINT, 200)):
        journal.log_artifact(path, None)
    journal.log_metrics([mlflow.entities.Metric("eval/reward", 20.0, 0, 200)])  # before the rerun's points: its own
    assert upload.main(["--tracking-uri", store, str(journal.folder)]) == 2
    said = capsys.readouterr().err
    assert said.count("\n") == 1 and f"run {run_id} is FINISHED in the store" in said and "nothing of it was sent" in said
    after = client.get_run(run_id)
    assert after.info.status == "FINISHED"
    assert (
        Path(client.download_artifacts(run_id, manifest.CHECKPOINT, str(tmp_path / "d"))).read_bytes() == b"the final checkpoint"
    )
    assert [(m.step, m.value) for m in client.get_metric_history(run_id, "eval/reward")] == [(600, 50.0)]


def test_a_tracking_server_that_dies_mid_run_costs_bounded_time_and_the_upload_completes_the_run(migrated_store_file, tmp_path):
    """A real `mlflow server`, killed while a job trains: the job trains on, ends with the upload command
    (exit 3), and that command, once a server answers again, completes the run point for point."""
    port, experiment = free_port(), "server-outage"
    command = [sys.executable, "run.py", *RESUMABLE_VIA_SERVER, "tracking=server", f"tracking.uri=http://127.0.0.1:{port}",
               f"tracking.experiment={experiment}", f"hydra.run.dir={tmp_path / 'job'}"]  # fmt: skip
    with mlflow_server(tmp_path, port, tables=migrated_store_file) as uri:
        job, (seen,) = held_job(200, tmp_path / "gate", *command[2:], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        client = mlflow.MlflowClient(uri)
        run_id = dqn_run(client, experiment).info.run_id
    release(tmp_path / "gate")  # the server is gone: the job trains on
    killed = time.monotonic()
    _, stderr = job.communicate(timeout=CEILING)
    print(f"server killed at step {seen}; the job ended {time.monotonic() - killed:.1f} s later")
    assert job.returncode == 3, stderr[-3000:]
    assert f"stopped answering during run {run_id}" in stderr and "python -m daqn.commands.upload" in stderr
    command = stderr.split("python -m daqn.commands.upload ")[1].split()[:3]  # --tracking-uri URI JOURNAL

    with mlflow_server(tmp_path, port) as uri:  # the same store, back again
        client = mlflow.MlflowClient(uri)
        assert client.get_run(run_id).info.status == "RUNNING"
        sent = warm.run([sys.executable, "-m", "daqn.commands.upload", *command], cwd=ROOT, capture_output=True,
                        text=True, timeout=CEILING)  # fmt: skip
        assert sent.returncode == 0 and f"run {run_id}: " in sent.stdout, sent.stdout + sent.stderr
        assert client.get_run(run_id).info.status == "FINISHED"
        params = client.get_run(run_id).data.params
        end, log, test = (int(params[k]) for k in ("train.steps", "train.log_every", "eval.every"))
        steps = {k: [m.step for m in client.get_metric_history(run_id, k)] for k in ("train/loss", "eval/reward")}
        assert steps == {"train/loss": list(range(log, end + 1, log)), "eval/reward": list(range(0, end + 1, test))}
        assert {a.path for a in client.list_artifacts(run_id)} >= {"checkpoint.pt", "qnetwork.pt", "config.yaml"}


def test_system_metrics_are_one_switch_away(store):
    sampled, client = tiny_run(store, "pretrain=none", "tracking.system_metrics=true", "tracking.system_metrics_every=0.1")
    plain, _ = tiny_run(store, "pretrain=none")
    assert "system/cpu_utilization_percentage" in client.get_run(sampled["run_id"]).data.metrics
    assert not any(k.startswith("system/") for k in client.get_run(plain["run_id"]).data.metrics)
