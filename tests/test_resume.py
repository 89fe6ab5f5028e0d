"""End to end, a run again: resumed exactly after a kill, superseded by a rerun, damaged checkpoints."""

import random
import subprocess
import sys
import uuid
from pathlib import Path

import mlflow
import pytest
import torch

from daqn import pipeline, video
from daqn.errors import ConfigError
from daqn.tracking.store import Store
from tests import warm
from tests.conftest import CEILING, ROOT, TINY, make_cfg
from tests.jobs import RESUMABLE, dqn_run, held_job, history, store_client

pytestmark = pytest.mark.integration  # jobs in processes, sweeps, servers


def test_a_seed_run_again_with_resume_false_supersedes_the_older_run_and_counts_once(store, tmp_path):
    from analysis import report

    experiment = f"test-rerun-{uuid.uuid4().hex[:8]}"
    where = [*TINY, "pretrain=none", f"tracking.uri={store}", f"tracking.experiment={experiment}"]
    first = pipeline.run_job(make_cfg(*where, "seed=1"))
    again = pipeline.run_job(make_cfg(*where, "seed=1"))
    assert again["already_finished"] and again["run_id"] == first["run_id"]  # the same command: found, not rerun
    rerun = pipeline.run_job(make_cfg(*where, "seed=1", "resume=false"))
    client = mlflow.MlflowClient(store)
    old, new = client.get_run(first["run_id"]).data.tags, client.get_run(rerun["run_id"]).data.tags
    assert (old["replicate"], new["replicate"]) == ("superseded", "newest") and old["protocol"] == new["protocol"]
    results, text = report.report(client, report.Query([experiment], {}), tmp_path)
    assert results.set_index("variant").loc["dqn", "seeds"] == 1
    assert f"dqn seed 1 ran 2 times (protocol {new['protocol'][:8]}); the newest, {rerun['run_id']}, is used" in text


def test_a_stopped_run_ends_killed_and_a_crashed_one_failed(store):
    from daqn.tracking import runs

    client, experiment = store_client(store, f"test-status-{uuid.uuid4().hex[:8]}")
    with pytest.raises(KeyboardInterrupt), runs.Run(client, experiment, "stopped", {}) as stopped:
        raise KeyboardInterrupt
    with pytest.raises(RuntimeError), runs.Run(client, experiment, "crashed", {}) as crashed:
        raise RuntimeError("boom")
    assert [client.get_run(r.id).info.status for r in (stopped, crashed)] == ["KILLED", "FAILED"]


def test_a_killed_run_resumes_in_the_same_mlflow_run_with_the_uninterrupted_history(store, tmp_path):
    experiment, client = f"test-resume-{uuid.uuid4().hex[:8]}", mlflow.MlflowClient(store)
    where = [*RESUMABLE, "video.record=true", f"tracking.uri={store}"]
    command = [sys.executable, "run.py", *where, f"tracking.experiment={experiment}"]
    kill_after = random.randrange(150, 850)  # a random step, whatever the checkpoint cadence
    job, (held,) = held_job(kill_after, tmp_path / "gate", *command[2:], f"hydra.run.dir={tmp_path / 'a'}",
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
    job.kill()  # SIGKILL: no handler runs, the MLflow run stays RUNNING
    assert job.wait() == -9
    assert dqn_run(client, experiment).info.status == "RUNNING"

    again = warm.run([*command, f"hydra.run.dir={tmp_path / 'b'}"], cwd=ROOT, capture_output=True, text=True, timeout=CEILING)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "resuming MLflow run" in again.stdout
    resumed = dqn_run(client, experiment)  # still one run: the same one, finished
    assert resumed is not None and resumed.info.status == "FINISHED"
    steps = int(resumed.data.params["train.steps"])
    filmed = sorted(Path(a.path).name for a in client.list_artifacts(resumed.info.run_id, video.FOLDER))
    assert filmed == [video.file_name(step) for step in sorted(video.filmed_steps(["first", "middle", "last"], steps, 250))]

    uninterrupted = pipeline.run_job(make_cfg(*where, f"tracking.experiment={experiment}-whole"))
    assert history(client, resumed.info.run_id) == history(client, uninterrupted["run_id"])  # no gap, no repeat
    print(f"killed after step {held}; resumed; histories equal")

    finished_again = pipeline.run_job(make_cfg(*where, f"tracking.experiment={experiment}"))
    assert finished_again["already_finished"] and finished_again["run_id"] == resumed.info.run_id  # not run a second time


def test_a_damaged_checkpoint_in_the_store_gives_way_to_the_job_folders_copy_or_fails_the_run_in_one_line(store, tmp_path):
    from daqn import resume
    from daqn.tracking import manifest

    cfg = make_cfg(*TINY, f"tracking.uri={store}", "tracking.experiment=damaged")
    client = mlflow.MlflowClient(store)
    experiment = client.get_experiment_by_name("damaged") or client.get_experiment(client.create_experiment("damaged"))
    job = tmp_path / "job"
    job.mkdir()
    torch.save({"state": {"step": 7}, "config": resume.identity(cfg, {})}, job / manifest.CHECKPOINT)
    manifest.write(job / manifest.CHECKPOINT, 7)
    previous = client.create_run(experiment.experiment_id, tags={"stage": "dqn", "job_folder": str(job)})
    damaged = tmp_path / "damaged"
    damaged.mkdir()
    (damaged / manifest.CHECKPOINT).write_bytes((job / manifest.CHECKPOINT).read_bytes()[:100])  # cut short in the store
    client.log_artifact(previous.info.run_id, str(damaged / manifest.CHECKPOINT))
    client.log_artifact(previous.info.run_id, str(job / manifest.MANIFEST))
    assert (
        resume.checkpoint_of(previous, Store.open(cfg.tracking), cfg, {}, tmp_path / "a")["state"]["step"] == 7
    )  # the job folder's verified copy
    (job / manifest.CHECKPOINT).write_bytes(b"")  # and now that one is emptied too
    with pytest.raises(ConfigError, match=r"is damaged .* in the store and in its job folder .*marked FAILED") as refused:
        resume.checkpoint_of(previous, Store.open(cfg.tracking), cfg, {}, tmp_path / "b")
    assert "\n" not in str(refused.value) and client.get_run(previous.info.run_id).info.status == "FAILED"


def test_a_kill_between_the_checkpoints_upload_and_its_manifests_resumes_from_the_job_folders_new_pair(store, tmp_path):
    from types import SimpleNamespace

    from daqn import resume
    from daqn.tracking import manifest

    cfg = make_cfg(*TINY, f"tracking.uri={store}", "tracking.experiment=cut-between-uploads")
    client = mlflow.MlflowClient(store)
    experiment = client.get_experiment_by_name("cut-between-uploads") or client.get_experiment(
        client.create_experiment("cut-between-uploads")
    )
    job = tmp_path / "job"
    job.mkdir()
    previous = client.create_run(experiment.experiment_id, tags={"stage": "dqn", "job_folder": str(job)})

    class KilledAfter:
        """A run whose process dies (SIGKILL: nothing after it runs) once it has uploaded `name`."""

        def __init__(self, name: str | None):
            self.name = name

        def flush(self):
            pass

        def log_artifact(self, path):
            client.log_artifact(previous.info.run_id, str(path))
            if path.name == self.name:
                raise SystemExit("killed")

    def state_at(step):
        return SimpleNamespace(step=step, state_dict=lambda with_replay: {"step": step})

    resume.save_checkpoint(state_at(100), cfg, {}, job, KilledAfter(None))
    with pytest.raises(SystemExit):
        resume.save_checkpoint(state_at(200), cfg, {}, job, KilledAfter(manifest.CHECKPOINT))
    assert manifest.step_of(job / manifest.MANIFEST) == 200  # the job folder's pair was whole before either upload
    saved = resume.checkpoint_of(previous, Store.open(cfg.tracking), cfg, {}, tmp_path / "resume")
    assert saved["state"]["step"] == 200  # the store's new checkpoint fails its old manifest; the folder's pair verifies
