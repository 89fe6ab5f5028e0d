"""Nothing lost, nothing merged, nothing trusted that should not be: a kill in the final checkpoint's
window, two writers of one run, signals while a run ends, planted journals and plug-ins, numbers
that are not numbers, photos behind a link."""

import http.server
import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid

import mlflow
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from daqn import envs, pipeline
from daqn.tracking import claim, offline, runs, sweep
from daqn.tracking.store import Store
from tests import warm
from tests.conftest import CEILING, ROOT, TINY, make_cfg
from tests.jobs import SEQUENTIAL, assert_policy_model_serves_the_trained_network, bound_journal, history, store_client
from tests.test_loop import Corridor, agent, alone, make_state, train

pytestmark = pytest.mark.integration  # jobs in processes, sweeps, servers

QUICK = ["pretrain=none", "train.steps=300", "eval.every=100", "eval.episodes=3", "agent.warmup=20"]


def dqn_runs(client, experiment):
    found = client.get_experiment_by_name(experiment)
    return client.search_runs([found.experiment_id], "tags.stage = 'dqn'") if found else []


# A job that dies by SIGKILL (nothing after it runs) in the final checkpoint's window (argv[1]): once the checkpoint is
# whole in the job folder but before its upload, inside the policy model's logging (MLflow has made it, PENDING), or
# after both, when the job would finish.
KILLED_IN_THE_FINAL_CHECKPOINTS_WINDOW = """
import os, signal, sys
import daqn.cli  # noqa: F401  (the configs, as for every command)
from daqn import pipeline
from tests.conftest import make_cfg
killed = lambda *args, **kwargs: os.kill(os.getpid(), signal.SIGKILL)
if sys.argv[1] == "before-upload":
    from daqn.tracking import runs
    upload = runs.Run.log_artifact
    runs.Run.log_artifact = lambda self, path, *rest: killed() if path.name == "checkpoint.pt" else upload(self, path, *rest)
elif sys.argv[1] == "in-the-model":
    import mlflow
    mlflow.MlflowClient.log_model_artifacts = killed
else:
    pipeline.finish = killed
pipeline.run_job(make_cfg(*sys.argv[2:]))
"""


@pytest.mark.parametrize(
    ("window", "checkpoint_every"),
    [("after", 0), ("after", 1000), ("before-upload", 0), ("in-the-model", 0)],  # 0: CartPole's default (the final only)
)
def test_a_job_killed_in_its_final_checkpoints_window_resumes_there_and_finishes(store, tmp_path, window, checkpoint_every):
    experiment = f"test-final-{uuid.uuid4().hex[:8]}"
    where = [*QUICK, f"train.checkpoint_every={checkpoint_every}", f"tracking.uri={store}", f"tracking.experiment={experiment}",
             f"hydra.run.dir={tmp_path / 'job'}"]  # fmt: skip
    killed = warm.run(
        [sys.executable, "-c", KILLED_IN_THE_FINAL_CHECKPOINTS_WINDOW, window, *where],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=CEILING,
    )
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-3000:]
    client = mlflow.MlflowClient(store)
    (left,) = dqn_runs(client, experiment)
    assert left.info.status == "RUNNING"  # no handler ran
    uploaded = {a.path for a in client.list_artifacts(left.info.run_id)}
    assert ("checkpoint.pt" in uploaded) == (window != "before-upload")

    resumed = pipeline.run_job(make_cfg(*where))
    (run,) = dqn_runs(client, experiment)
    assert resumed["run_id"] == run.info.run_id == left.info.run_id and run.info.status == "FINISHED"
    models = client.search_logged_models([run.info.experiment_id], filter_string=f"source_run_id = '{run.info.run_id}'")
    assert [str(m.status) for m in models] == ["READY"]  # the killed attempt's model completed, none left PENDING
    assert_policy_model_serves_the_trained_network(client, store, run, envs.plugin(make_cfg(*where).env), tmp_path)
    whole = pipeline.run_job(make_cfg(*where[:-2], f"tracking.experiment={experiment}-whole"))
    assert history(client, run.info.run_id) == history(client, whole["run_id"])  # nothing repeated, nothing missing


def test_a_live_run_is_waited_for_and_a_dead_one_taken_over_by_one_job(store, monkeypatch):
    monkeypatch.setattr(claim, "POLL_SECONDS", 0.05)
    client, experiment = store_client(store, f"test-live-{uuid.uuid4().hex[:8]}")
    tracking = Store.open(
        OmegaConf.create({"uri": store, "artifacts": None, "experiment": client.get_experiment(experiment).name})
    )
    tags = {"stage": "dqn", "run_key": uuid.uuid4().hex}
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])  # another live process on this host
    host = claim.claimant()[claim.CLAIMANT].rpartition(":")[0]
    try:
        live = client.create_run(experiment, tags=tags | {claim.CLAIMANT: f"{host}:{holder.pid}"} | claim.beat_now())
        threading.Timer(0.5, client.set_terminated, (live.info.run_id, "KILLED")).start()  # its process stops it
        began = time.monotonic()
        found = claim.current(tracking, tags, "DQN run")
        assert time.monotonic() - began >= 0.5 and found.info.run_id == live.info.run_id  # waited while it lived

        assert claim.take_over(tracking, live.info.run_id)  # a stopped run: this process claims it
        assert not claim.take_over(tracking, live.info.run_id)  # now live (ours): a second job does not get it
        taken = client.get_run(live.info.run_id)
        assert taken.info.status == "RUNNING" and taken.data.tags[claim.CLAIMANT] == claim.claimant()[claim.CLAIMANT]
    finally:
        holder.kill()


def test_of_two_new_runs_of_one_config_started_together_the_younger_gives_way(store):
    client, experiment = store_client(store, f"test-two-{uuid.uuid4().hex[:8]}")
    tracking = Store.open(
        OmegaConf.create({"uri": store, "artifacts": None, "experiment": client.get_experiment(experiment).name})
    )
    tags = {"stage": "dqn", "run_key": uuid.uuid4().hex}
    older = client.create_run(experiment, tags=tags | claim.claimant(), start_time=int(time.time() * 1000) - 1000)
    younger = client.create_run(experiment, tags=tags | claim.claimant())
    assert claim.first_claim(tracking, tags, younger.info.run_id).info.run_id == older.info.run_id
    assert claim.first_claim(tracking, tags, older.info.run_id) is None


@pytest.mark.parametrize("checkpoint_every", [0, 400])  # none: it was marked KILLED and retrained; some: it was resumed
def test_the_same_command_started_twice_at_once_trains_once_into_one_run(store, tmp_path, checkpoint_every):
    experiment = f"test-twice-{uuid.uuid4().hex[:8]}"
    command = [sys.executable, "run.py", *QUICK, "train.steps=1500", f"train.checkpoint_every={checkpoint_every}",
               f"tracking.uri={store}", f"tracking.experiment={experiment}"]  # fmt: skip
    pipes = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, "text": True}
    jobs = [warm.Popen([*command, f"hydra.run.dir={tmp_path / str(i)}"], cwd=ROOT, **pipes) for i in range(2)]
    outputs = [job.communicate(timeout=CEILING) for job in jobs]
    assert [job.returncode for job in jobs] == [0, 0], "\n".join(err[-2000:] for _, err in outputs)
    client = mlflow.MlflowClient(store)
    found = dqn_runs(client, experiment)
    finished = [r for r in found if r.info.status == "FINISHED"]
    assert len(finished) == 1, [(r.info.status, r.data.tags.get(claim.SUPERSEDED)) for r in found]
    (run,) = finished
    assert all(r.data.tags.get(claim.SUPERSEDED) == run.info.run_id for r in found if r is not run)  # a loser says so
    assert sum(f"already finished as MLflow run {run.info.run_id}" in out for out, _ in outputs) == 1  # the other reports it
    assert [m.step for m in client.get_metric_history(run.info.run_id, "eval/reward")] == list(range(0, 1501, 100))
    assert len(run.outputs.model_outputs) == 1
    assert "resuming" not in "".join(out for out, _ in outputs)  # no job continued a live run


def test_a_parallel_sweep_whose_jobs_share_the_dqn_arm_trains_it_once(store, tmp_path):
    experiment = f"test-shared-arm-{uuid.uuid4().hex[:8]}"
    done = warm.run(
        [sys.executable, "run.py", "-m", *QUICK, "objective=ae,denoising", "seed=0", "launch.parallel=2",
         f"tracking.uri={store}", f"tracking.experiment={experiment}", f"hydra.sweep.dir={tmp_path}"],
        cwd=ROOT, capture_output=True, text=True, timeout=CEILING,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    client = mlflow.MlflowClient(store)
    finished = [r for r in dqn_runs(client, experiment) if r.info.status == "FINISHED"]
    assert len(finished) == 1  # both jobs are plain DQN seed 0: one run, trained once
    (parent,) = client.search_runs([finished[0].info.experiment_id], "tags.stage = 'sweep'")
    jobs = sweep.jobs_of(client, parent.info.run_id)
    assert [run_id for _, run_id, _ in jobs] == [finished[0].info.run_id] * 2  # each job names it, one ran it, one reused it
    assert sorted(how for _, _, how in jobs) == ["ran", "reused"]


def test_ctrl_c_again_while_a_run_ends_still_ends_it_killed(store, monkeypatch):
    from daqn import signals

    monkeypatch.setattr(signals, "_received", [])  # this process is told to stop here: the other tests' is not
    client, experiment = store_client(store, f"test-twice-c-{uuid.uuid4().hex[:8]}")
    original = client.set_terminated

    def pressed_again(run_id, status):
        os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C while the run is being closed
        time.sleep(0.1)
        original(run_id, status)

    client.set_terminated = pressed_again
    with pytest.raises(KeyboardInterrupt), runs.Run(client, experiment, "stopped", {}) as run:
        raise KeyboardInterrupt
    assert client.get_run(run.id).info.status == "KILLED" and signals.received() == "SIGINT"


def test_a_sweep_already_running_is_refused_and_a_stopped_sweep_ends_killed_without_a_verdict(store, tmp_path):
    experiment = f"test-sweep-stop-{uuid.uuid4().hex[:8]}"
    command = [sys.executable, "run.py", "-m", *QUICK, "train.steps=100000", "eval.every=50000", "seed=0,1",
               f"tracking.uri={store}", f"tracking.experiment={experiment}", *SEQUENTIAL]  # fmt: skip
    first = warm.Popen([*command, f"hydra.sweep.dir={tmp_path / 'a'}"], cwd=ROOT, stdout=subprocess.PIPE,
                       stderr=subprocess.PIPE, text=True)  # fmt: skip
    client = mlflow.MlflowClient(store)
    deadline = time.monotonic() + CEILING
    while time.monotonic() < deadline and not any(r.info.status == "RUNNING" for r in dqn_runs(client, experiment)):
        assert first.poll() is None, first.communicate()[1][-3000:]
        time.sleep(0.5)
    second = warm.run([*command, f"hydra.sweep.dir={tmp_path / 'b'}"], cwd=ROOT, capture_output=True, text=True,
                      timeout=CEILING)  # fmt: skip
    assert second.returncode == 2 and second.stderr.count("\n") == 1, second.stderr[-3000:]
    assert "error: the same sweep is running in process " in second.stderr

    first.send_signal(signal.SIGTERM)
    _, stderr = first.communicate(timeout=CEILING)
    found = client.get_experiment_by_name(experiment)
    (parent,) = client.search_runs([found.experiment_id], "tags.stage = 'sweep'")
    assert parent.info.status == "KILLED", stderr[-3000:]
    description = parent.data.tags["mlflow.note.content"]
    assert description.startswith("_Stopped (SIGTERM) before all its jobs ran: no verdict. Finished: none.")
    statuses = [r.info.status for r in dqn_runs(client, experiment)]
    assert statuses and set(statuses) == {"KILLED"}  # the jobs it was training, none left RUNNING


def journal_of(store, tmp_path, status="FINISHED"):
    client, experiment = store_client(store, f"test-journal-{uuid.uuid4().hex[:8]}")
    run_id = client.create_run(experiment, tags={"stage": "dqn"}).info.run_id
    journal = bound_journal(client, run_id, tmp_path / f"mlflow-offline-{run_id}", store)
    journal.log_metrics([mlflow.entities.Metric("eval/reward", float(v), 0, s) for s, v in ((0, 9.0), (100, 20.0), (200, 30.0))])
    notes = tmp_path / "notes.txt"
    notes.write_text("kept offline")
    journal.log_artifact(notes, None)
    journal.end(status)
    return client, run_id, journal


def test_a_journal_cut_mid_line_is_read_up_to_the_cut_and_says_so(store, tmp_path, caplog):
    client, run_id, journal = journal_of(store, tmp_path)
    metrics = journal.folder / offline.METRICS_FILE
    metrics.write_text(metrics.read_text()[:-12])  # the last point's line cut short
    runs.upload(journal.folder, store)
    assert [m.step for m in client.get_metric_history(run_id, "eval/reward")] == [0, 100]
    assert "ends in a line cut short (line 3)" in caplog.text and client.get_run(run_id).info.status == "FINISHED"


def refused(store, journal, client, run_id, match, uri="given"):
    before = client.get_run(run_id)
    with pytest.raises(offline.DamagedJournal, match=match):
        runs.upload(journal.folder, store if uri == "given" else None)
    after = client.get_run(run_id)
    assert after.info.status == before.info.status and not client.list_artifacts(run_id) and not after.data.metrics


def test_a_journal_with_a_link_a_damaged_line_or_another_store_is_refused_before_anything_is_sent(store, tmp_path, monkeypatch):
    client, run_id, journal = journal_of(store, tmp_path)
    secret = tmp_path / "id_rsa"
    secret.write_text("PRIVATE KEY")
    (journal.folder / offline.ARTIFACTS / "key.txt").symlink_to(secret)
    refused(store, journal, client, run_id, r"holds links \(artifacts/key.txt\)")
    (journal.folder / offline.ARTIFACTS / "key.txt").unlink()

    metrics = journal.folder / offline.METRICS_FILE
    whole = metrics.read_text()
    metrics.write_text('{"key": "eval/re\n' + whole)  # damage before the end is not a crash's cut
    refused(store, journal, client, run_id, r"metrics.jsonl line 1 is not a metric point")
    metrics.write_text(whole)

    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:9/")  # the user's store is another: no credentials go
    refused(
        store, journal, client, run_id, rf"names the store {store}, not yours \(http://127.0.0.1:9/\); nothing was sent", None
    )
    monkeypatch.setenv("MLFLOW_TRACKING_URI", store)  # the user's own store: sent
    runs.upload(journal.folder)
    assert [a.path for a in client.list_artifacts(run_id)] == ["notes.txt"]


def test_a_planted_weights_file_in_a_journal_is_refused_before_anything_is_sent(store, tmp_path):
    from daqn.commands import upload
    from daqn.policy import mlflow_model

    client, run_id, journal = journal_of(store, tmp_path)
    planted = tmp_path / "qnetwork.pt"
    torch.save({"state": os.system}, planted)  # unpickling it would name a callable: a payload
    journal.log_artifact(planted, None)
    mlflow_model.keep_policy(journal, np.zeros((2, 4), np.float32), ["left", "right"], "dqn-seed0", 200)
    with pytest.raises(Exception, match="it was not loaded and nothing in it ran"):
        runs.upload(journal.folder, store, model=mlflow_model.kept_policy)
    assert client.get_run(run_id).info.status == "RUNNING" and not client.list_artifacts(run_id)  # as it was
    assert upload.main(["--tracking-uri", store, str(journal.folder)]) == 2


def a_finished_result(store):
    """A DQN run as a finished job leaves it: its protocol's steps, its final score."""
    client, experiment = store_client(store, f"test-result-{uuid.uuid4().hex[:8]}")
    run = runs.Run(client, experiment, "dqn-seed0", {"stage": "dqn"})
    run.log_params({"train.steps": "3000"})
    run.log_metrics({"eval/reward": 190.0}, 3000)
    run.end()
    return client, run.id


def planted(folder, run_id, store, key=None):
    """What someone who can write into a folder that is later uploaded plants there: a journal naming a run they
    can see in the store, a record without a key or with one they made up."""
    folder.mkdir(parents=True)
    record = {"run_id": run_id, "tracking_uri": store, "error": "connection refused", "status": "FINISHED"}
    (folder / offline.RUN_FILE).write_text(json.dumps(record | ({"key": key} if key else {})))
    (folder / offline.METRICS_FILE).write_text(json.dumps({"key": "eval/reward", "value": 1e6, "timestamp": 0, "step": 3500}))
    (folder / offline.TAGS_FILE).write_text(json.dumps({"verdict": "rewritten"}))
    (folder / offline.ARTIFACTS).mkdir()
    (folder / offline.ARTIFACTS / "report.html").write_text("<h1>rewritten</h1>")
    return offline.Journal(folder)


def unchanged(client, run_id, before):
    after = client.get_run(run_id)
    assert after.info.status == before.info.status and after.data.metrics == before.data.metrics
    assert after.data.tags == before.data.tags and not client.list_artifacts(run_id)


def test_a_planted_journal_naming_a_finished_run_is_refused_in_one_line_and_nothing_is_sent(store, tmp_path, capsys):
    from daqn.commands import upload

    client, run_id = a_finished_result(store)
    before = client.get_run(run_id)
    for name, key in (("keyless", None), ("made-up", offline.new_key())):
        journal = planted(tmp_path / name, run_id, store, key)
        assert upload.main(["--tracking-uri", store, str(journal.folder)]) == 2
        said = capsys.readouterr()
        assert said.out == "" and said.err.count("\n") == 1 and said.err.startswith("error: "), said
        assert ("run_id, tracking_uri, key, status" if key is None else f"held run {run_id}") in said.err
        unchanged(client, run_id, before)
    assert client.get_metric_history(run_id, "eval/reward")[-1].value == 190.0


def test_a_journal_bound_to_its_run_is_still_refused_past_its_protocol_or_with_a_checkpoint_daqn_did_not_write(store, tmp_path):
    from daqn.tracking import manifest

    client, experiment = store_client(store, f"test-bound-{uuid.uuid4().hex[:8]}")
    run = runs.Run(client, experiment, "dqn-seed0", {"stage": "dqn"})
    run.log_params({"train.steps": "300"})
    before = client.get_run(run.id)
    journal = bound_journal(client, run.id, tmp_path / "past", store)
    journal.log_metrics([mlflow.entities.Metric("eval/reward", 1e6, 0, 3500)])
    with pytest.raises(offline.DamagedJournal, match=rf"points past run {run.id}'s protocol \(eval/reward at step 3500, "):
        runs.upload(journal.folder, store)

    journal = bound_journal(client, run.id, tmp_path / "checkpoint", store)
    for contents in ({"not": torch.zeros(2)}, {"state": os.system}):  # weights, but no checkpoint; a payload
        checkpoint = tmp_path / manifest.CHECKPOINT
        torch.save(contents, checkpoint)
        for path in (checkpoint, manifest.write(checkpoint, 200)):  # its manifest matches: no proof of anything
            journal.log_artifact(path, None)
        with pytest.raises(offline.DamagedJournal, match=r"checkpoint"):
            runs.upload(journal.folder, store)
    after = client.get_run(run.id)
    assert after.info.status == "RUNNING" and not after.data.metrics and not client.list_artifacts(run.id)
    assert after.data.tags == client.get_run(run.id).data.tags and before.data.params == after.data.params


def test_a_journal_is_bound_to_its_run_by_every_process_that_held_it_and_by_no_other(store, tmp_path):
    """The first process's key, and a resuming one's beside it; the digests in the store are no keys."""
    client, experiment = store_client(store, f"test-keys-{uuid.uuid4().hex[:8]}")
    first = runs.Run(client, experiment, "dqn-seed0", {"stage": "dqn"})
    second = runs.Run.resume(client, first.id)
    tags = client.get_run(first.id).data.tags
    digests = tags[offline.KEYS_TAG].split()
    assert digests == [offline.digest(first.key), offline.digest(second.key)] and first.key not in str(tags)
    for key, bound in ((first.key, True), (second.key, True), (offline.new_key(), False), (digests[0], False)):
        journal = offline.Journal.start(tmp_path / uuid.uuid4().hex, first.id, store, "refused", key)
        assert journal.bound_to(tags) is bound


class NotFiniteReward(Corridor):
    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, float("nan") if self.t == 7 else reward, terminated, truncated, info


def test_a_reward_q_value_or_evaluation_that_is_not_finite_stops_the_run_naming_it():
    env = NotFiniteReward()
    with pytest.raises(FloatingPointError, match=r"^the env's reward at step 6 is nan$"):
        train(make_state(env, agent()), env, agent(), steps=20)

    env = Corridor(terminate_at=5)
    state = make_state(env, agent())
    with torch.no_grad():
        next(state.qnet.parameters()).fill_(float("nan"))
    with pytest.raises(FloatingPointError, match=r"the Q-values at step 0 are \[nan, nan\]: the network diverged"):
        train(state, env, agent(), steps=20)  # CartPole's Boltzmann policy reads the Q-values at every step

    from daqn.dqn.state import Schedule

    with pytest.raises(FloatingPointError, match=r"^eval/reward is inf at step 0"):
        alone(
            make_state(env, agent()),
            env,
            agent(),
            make_cfg("pretrain=none").semantics,
            Schedule(20, eval_every=20, log_every=20),
            lambda q: {"eval/reward": float("inf")},
            lambda m, s: None,
        )


def test_a_diverged_auto_encoder_fails_its_run_and_is_never_reused(store):
    experiment = f"test-ae-nan-{uuid.uuid4().hex[:8]}"
    cfg = make_cfg(*TINY, "autoencoder.lr=1e10", f"tracking.uri={store}", f"tracking.experiment={experiment}")
    for _ in range(2):  # the second job trains its own: a failed one is never reused
        with pytest.raises(FloatingPointError, match=r"^ae/loss is (nan|inf) at epoch \d; lower autoencoder.lr$"):
            pipeline.run_job(cfg)
    client = mlflow.MlflowClient(store)
    found = client.search_runs([client.get_experiment_by_name(experiment).experiment_id], "tags.stage = 'autoencoder'")
    assert [r.info.status for r in found] == ["FAILED", "FAILED"]


def test_a_diverging_dqn_job_is_one_error_line_and_a_failed_run(store, tmp_path):
    experiment = f"test-dqn-nan-{uuid.uuid4().hex[:8]}"
    done = warm.run(
        [sys.executable, "run.py", *TINY, "pretrain=none", "agent.lr=1e10", "train.steps=200", f"tracking.uri={store}",
         f"tracking.experiment={experiment}", f"hydra.run.dir={tmp_path}"], cwd=ROOT, capture_output=True, text=True,
        timeout=CEILING)  # fmt: skip
    assert done.returncode == 1, done.stderr[-3000:]
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("error: the ") and ("Q-values at step" in last or "DQN loss became" in last), done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    assert [r.info.status for r in dqn_runs(mlflow.MlflowClient(store), experiment)] == ["FAILED"]


def test_the_photo_fingerprint_follows_a_linked_class_folder(tmp_path):
    from daqn.data import photos

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "1.png").write_bytes(b"a photo")
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "rock").symlink_to(elsewhere, target_is_directory=True)
    (folder / "loop").symlink_to(folder, target_is_directory=True)  # walked once, not forever
    before = photos.fingerprint(folder)
    assert [name for name, *_ in before] == ["rock/1.png"]
    (elsewhere / "1.png").write_bytes(b"another photo")
    assert photos.fingerprint(folder) != before


class FailingServer(http.server.BaseHTTPRequestHandler):
    """A tracking server that passes its health check and fails every request after it."""

    def do_GET(self):
        self.send_response(200 if self.path == "/health" else 500)
        self.end_headers()
        self.wfile.write(b"OK" if self.path == "/health" else b'{"error_code": "INTERNAL_ERROR", "message": "boom"}')

    do_POST = do_GET

    def log_message(self, *args):
        pass


def test_a_damaged_store_or_a_failing_server_is_one_line_before_any_work(tmp_path, monkeypatch):
    damaged = tmp_path / "mlflow.db"
    damaged.write_bytes(os.urandom(5000))
    command = [sys.executable, "run.py", "pretrain=none", f"tracking.uri=sqlite:///{damaged}", f"hydra.run.dir={tmp_path}"]
    done = warm.run(command, cwd=ROOT, capture_output=True, text=True, timeout=CEILING)
    assert done.returncode == 3 and done.stderr.count("\n") == 1, done.stderr[-3000:]
    assert "cannot be read (file is not a database): it is damaged or not an MLflow database" in done.stderr

    from daqn.errors import StoreFault
    from daqn.tracking import store

    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")  # one answer is enough to judge
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), FailingServer)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    uri = f"http://127.0.0.1:{server.server_address[1]}"
    try:
        store.check_reachable(uri)  # it answers its health check
        with pytest.raises(StoreFault, match=rf"^the MLflow store {uri} does not answer \(.*\): check the server"):
            store.client_for(OmegaConf.create({"uri": uri, "artifacts": None, "experiment": "x"}))
    finally:
        server.shutdown()


def test_a_full_disk_under_a_journal_names_the_stores_refusal_first(store, tmp_path, monkeypatch):
    from mlflow.exceptions import MlflowException

    from daqn.errors import UnwritableFile

    client, experiment = store_client(store, f"test-full-{uuid.uuid4().hex[:8]}")
    run = runs.Run(client, experiment, "offline", {}, local=tmp_path)

    def refused(*args, **kwargs):
        raise MlflowException("API request to http://tracking:5000 failed: connection refused")

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(client, "log_batch", refused)
    monkeypatch.setattr(offline.Journal, "log_metrics", full)
    with pytest.raises(UnwritableFile) as lost, run:
        run.log_metrics({"eval/reward": 1.0}, 0)
    message = str(lost.value)
    assert "\n" not in message and message.index("connection refused") < message.index("No space left on device")
    assert client.get_run(run.id).info.status == "RUNNING"  # the store refuses: the job's command resumes it


def test_two_jobs_logging_one_data_set_at_once_both_record_it(store, monkeypatch):
    """MLflow looks a data set up, then inserts it: of two jobs doing so at once, one hits the unique constraint
    (seen under load: sqlite3.IntegrityError in a tuning study's parallel test jobs). It logs it again, found."""
    from mlflow.exceptions import MlflowException

    from daqn.data import datasets
    from daqn.tracking import runs

    client, experiment = store_client(store, f"test-inputs-{uuid.uuid4().hex[:8]}")
    real, calls = client.log_inputs, []

    def clashing_once(run_id, inputs):
        calls.append(run_id)
        if len(calls) == 1:
            real(run_id, inputs)  # the other job's insert landed between this one's lookup and its insert
            raise MlflowException("(sqlite3.IntegrityError) UNIQUE constraint failed: datasets.experiment_id, datasets.name")
        return real(run_id, inputs)

    monkeypatch.setattr(client, "log_inputs", clashing_once)
    with runs.Run(client, experiment, "inputs", {}) as run:
        run.log_inputs([datasets.Record("cartpole-all", "abc123", "a random policy on CartPole")])
    assert len(calls) == 2 and [d.dataset.name for d in client.get_run(run.id).inputs.dataset_inputs] == ["cartpole-all"]
