import json
import random
import subprocess
import sys
import time
import uuid
from pathlib import Path

import cv2
import mlflow
import numpy as np
import pytest
import torch
from mlflow.artifacts import list_artifacts

from analysis import stats, verdict
from daqn import envs, pipeline, stopwatch
from daqn.errors import ConfigError
from daqn.policy.files import greedy_actions, load_policy
from daqn.study import naming, record, sweep_run
from daqn.tracking import provenance, sweep, ui
from tests.conftest import ROOT, TINY, free_port, make_cfg, mlflow_server, options

JOBS = [  # (env, pretrain, transfer, expected method)
    ("cartpole", "none", "all", "dqn"),
    ("cartpole", "none", "first", "dqn"),
    ("cartpole", "all", "all", "daqn-all"),
    ("cartpole", "all", "first", "first-layer-all"),
    ("rps", "none", "all", "dqn"),
    ("rps", "all", "all", "daqn-all"),
    ("rps", "background", "all", "daqn-background"),
    ("rps", "mnist", "all", "daqn-mnist"),
    ("rps", "background", "first", "first-layer-background"),
    ("atari", "none", "all", "dqn"),
    ("atari", "all", "first", "first-layer-all"),
]
TINY_ENV = {
    "rps": ["env.image_size=36", "env.images.count=80", "env.images.workers=1", "eval.trials=50", "agent.memory=64"],
    # Short games (400 emulator frames), a small replay and corpus: seconds, the full 88x88x4 network.
    "atari": ["eval.episodes=2", "agent.memory=64", "env.max_episode_steps=100", "env.collect_envs=2"],
}
EVAL_METRIC = {"cartpole": "eval/reward", "rps": "eval/win_ratio", "atari": "eval/reward"}


def tiny_run(store, *overrides):
    experiment = f"test-{uuid.uuid4().hex[:8]}"
    extra = next((TINY_ENV[env] for env in TINY_ENV if f"env={env}" in overrides), [])
    cfg = make_cfg(*TINY, *extra, f"tracking.uri={store}", f"tracking.experiment={experiment}", *overrides)
    return pipeline.run(cfg), mlflow.MlflowClient(store)


def history(client, run_id):
    run = client.get_run(run_id)
    return {
        k: [(m.step, m.value) for m in client.get_metric_history(run_id, k)]
        for k in run.data.metrics
        if not k.startswith("perf/")
    }


@pytest.mark.parametrize("env, pretrain, transfer, method", JOBS)
def test_tiny_job_records_runs_tags_params_metrics_and_artifacts(store, tmp_path, env, pretrain, transfer, method):
    cache = [f"env.images.cache={tmp_path}"] if env == "rps" else []
    result, client = tiny_run(store, f"env={env}", f"pretrain={pretrain}", f"transfer={transfer}", "seed=3", *cache)
    run = client.get_run(result["run_id"])
    assert run.info.run_name == f"{method}-seed3" and run.info.status == "FINISHED"
    tags = run.data.tags
    assert [tags[k] for k in ("method", "env", "corpus", "seed", "stage")] == [method, env, pretrain, "3", "dqn"]
    # MLflow's own fields: where it comes from, what it read, what it produced, in words with links
    assert tags["mlflow.source.git.commit"] == provenance.git_commit() and tags["mlflow.source.name"]
    description = tags[ui.DESCRIPTION]
    assert f"**{method}**, seed 3, on {env}" in description and f"runs:/{run.info.run_id}/{method}-seed3" in description
    assert tags["protocol"] and tags["run_key"] and tags["replicate"] == "newest"
    inputs = {d.dataset.name: (d.dataset.digest, d.tags[0].value) for d in run.inputs.dataset_inputs}
    plugin = envs.plugin(make_cfg(f"env={env}", *cache, *TINY_ENV.get(env, [])).env)
    assert inputs == {d.name: (d.digest, "training") for d in plugin.data_sets()} | (
        {} if pretrain == "none" else {f"{env}-{pretrain}": (inputs[f"{env}-{pretrain}"][0], "pretraining")}
    )
    if env == "rps":  # the image set's digest names its disk cache entry
        assert (tmp_path / f"generated-{inputs['rps-images'][0]}").is_dir()
    assert_policy_model_serves_the_trained_network(client, store, run, plugin, tmp_path)
    assert run.data.params["train.steps"] == "40" and "agent.lr" in run.data.params
    evals = client.get_metric_history(run.info.run_id, EVAL_METRIC[env])
    assert [m.step for m in evals] == [0, 20, 40]
    assert result[EVAL_METRIC[env]] == evals[-1].value
    assert {"train/loss", "train/mean_q", "train/exploration", "perf/steps_per_sec"} <= set(run.data.metrics)
    assert {f"perf/time/{stage}" for stage in stopwatch.STAGES} <= set(run.data.metrics)  # where the job's time went
    artifacts = {a.path for a in list_artifacts(run_id=run.info.run_id, tracking_uri=store)}
    assert {"config.yaml", "overrides.yaml", "qnetwork.pt", "checkpoint.pt"} <= artifacts
    if env == "rps":
        assert {"contact_sheet.png", "confusion.csv", "image_counts.json"} <= artifacts

    if pretrain == "none":
        assert "pretrain_run_id" not in tags
        return
    ae_run = client.get_run(tags["pretrain_run_id"])
    assert ae_run.data.tags["stage"] == "autoencoder" and ae_run.info.status == "FINISHED"
    assert [m.step for m in client.get_metric_history(ae_run.info.run_id, "ae/loss")] == [1, 2]
    # lineage both ways: the DQN run links to its auto-encoder, which links to the runs that used it
    experiment_id = run.info.experiment_id
    assert f"({ui.run_link(experiment_id, ae_run.info.run_id)})" in description
    used_by = ui.experiment_link(experiment_id, searchFilter=f"tags.pretrain_run_id = '{ae_run.info.run_id}'")
    assert f"({used_by})" in ae_run.data.tags[ui.DESCRIPTION]
    assert [(d.dataset.name, d.dataset.digest) for d in ae_run.inputs.dataset_inputs] == [
        (f"{env}-{pretrain}", inputs[f"{env}-{pretrain}"][0])
    ]
    ae_artifacts = {a.path for a in client.list_artifacts(ae_run.info.run_id)}
    if env == "cartpole":  # vector observations: no picture to show
        assert "reconstructions.png" not in ae_artifacts
        return
    grid = cv2.imread(client.download_artifacts(ae_run.info.run_id, "reconstructions.png", str(tmp_path / "grid")))
    side = plugin.make().observation_space.shape[0] * 2  # two rows (inputs, reconstructions), shown at twice the size
    assert grid.shape == (2 * side, 8 * side, 3) and not np.array_equal(grid[:side], grid[side:])


def assert_policy_model_serves_the_trained_network(client, store, run, plugin, tmp_path):
    """The run's MLflow model (runs:/ and models:/ alike), named after its variant and seed, picks
    the trained Q-network's greedy actions and carries the run's final metrics."""
    env = plugin.make()
    observations = np.stack([env.reset(seed=s)[0] for s in range(4)])
    run_id = run.info.run_id
    trained = load_policy(Path(client.download_artifacts(run_id, "qnetwork.pt", str(tmp_path / "q"))))
    mlflow.set_tracking_uri(store)
    model_ids = [m.model_id for m in client.get_run(run_id).outputs.model_outputs]
    assert len(model_ids) == 1
    logged = client.get_logged_model(model_ids[0])
    assert logged.name == naming.model_name(run.data.tags["variant"], int(run.data.tags["seed"]))
    finals = {m.key: m.value for m in logged.metrics or [] if m.key.startswith("eval/")}
    assert finals and finals == {k: v for k, v in run.data.metrics.items() if k.startswith("eval/")}
    for uri in (f"runs:/{run_id}/{logged.name}", f"models:/{model_ids[0]}"):
        served = mlflow.pyfunc.load_model(uri)
        assert served.predict(observations).tolist() == greedy_actions(trained, observations).tolist()
        assert served.metadata.metadata["actions"] == plugin.action_names(env)


def test_transferred_layers_tag_matches_depth(store):
    first, client = tiny_run(store, "transfer=first")
    every, _ = tiny_run(store, "transfer=all")
    assert client.get_run(first["run_id"]).data.tags["transferred_layers"] == "encoder.0"
    assert client.get_run(every["run_id"]).data.tags["transferred_layers"] == "encoder.0,encoder.1,encoder.2"


def test_semantics_tag_names_the_preset_and_any_option_flipped_from_it(store):
    keras, client = tiny_run(store)
    flipped, _ = tiny_run(store, "semantics.init=torch", "semantics.sampling=uniform")
    standard, _ = tiny_run(store, "semantics=standard")
    tags = [client.get_run(r["run_id"]).data.tags for r in (keras, flipped, standard)]
    assert [t["semantics"] for t in tags] == ["keras_rl", "keras_rl+sampling=uniform+init=torch", "standard"]
    assert {t["method"] for t in tags} == {"daqn-all"} and {t["variant"] for t in tags} == {"daqn-all"}  # not a sweep


def test_a_seed_run_again_with_resume_false_supersedes_the_older_run_and_counts_once(store, tmp_path):
    from analysis import report

    experiment = f"test-rerun-{uuid.uuid4().hex[:8]}"
    where = [*TINY, "pretrain=none", f"tracking.uri={store}", f"tracking.experiment={experiment}"]
    first = pipeline.run(make_cfg(*where, "seed=1"))
    again = pipeline.run(make_cfg(*where, "seed=1"))
    assert again["already_finished"] and again["run_id"] == first["run_id"]  # the same command: found, not rerun
    rerun = pipeline.run(make_cfg(*where, "seed=1", "resume=false"))
    client = mlflow.MlflowClient(store)
    old, new = client.get_run(first["run_id"]).data.tags, client.get_run(rerun["run_id"]).data.tags
    assert (old["replicate"], new["replicate"]) == ("superseded", "newest") and old["protocol"] == new["protocol"]
    results, text = report.report(client, [experiment], tmp_path, {})
    assert results.set_index("variant").loc["dqn", "seeds"] == 1
    assert f"dqn seed 1 ran 2 times (protocol {new['protocol'][:8]}); the newest, {rerun['run_id']}, is used" in text


@pytest.mark.parametrize("env", ["cartpole", "rps"])
def test_same_seed_same_config_gives_identical_metric_history(store, tmp_path, env):
    extra = [f"env={env}", f"env.images.cache={tmp_path}"] if env == "rps" else []
    a, client = tiny_run(store, "seed=5", *extra)
    b, _ = tiny_run(store, "seed=5", *extra)
    c, _ = tiny_run(store, "seed=6", *extra)
    assert history(client, a["run_id"]) == history(client, b["run_id"])
    assert history(client, a["run_id"]) != history(client, c["run_id"])


def artifact(client, run_id, name, tmp_path):
    return torch.load(client.download_artifacts(run_id, name, str(tmp_path)), weights_only=False)


def test_frozen_transfer_keeps_the_copied_weights_through_training(store, tmp_path):
    result, client = tiny_run(store, "transfer=first", "transfer.freeze=true")
    tags = client.get_run(result["run_id"]).data.tags
    trained = artifact(client, result["run_id"], "qnetwork.pt", tmp_path / "q")["state_dict"]
    pretrained = artifact(client, tags["pretrain_run_id"], "autoencoder.pt", tmp_path / "ae")
    tiny = make_cfg(*TINY)
    start = pipeline.initial_qnetwork(tiny.env.network, tiny.semantics.init, tiny.seed, envs.plugin(tiny.env).make()).state_dict()
    for name in ("encoder.0.0.weight", "encoder.0.0.bias"):  # the copied first layer: as the auto-encoder left it
        torch.testing.assert_close(trained[name], pretrained[name])
    assert client.get_run(result["run_id"]).data.metrics["train/updates"] > 0
    moved = [
        name
        for name in ("encoder.1.0.weight", "encoder.2.0.weight", "head.weight")
        if not torch.equal(trained[name], start[name])
    ]
    assert moved == ["encoder.1.0.weight", "encoder.2.0.weight", "head.weight"]  # the rest trained


def run_cli(*args, timeout=300):
    return subprocess.run([sys.executable, "run.py", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def test_multirun_sweep_puts_every_job_under_one_parent_run_and_counts_the_jobs_it_reused(store, tmp_path):
    experiment = f"test-sweep-{uuid.uuid4().hex[:8]}"
    common = ["env=cartpole", "pretrain=none", *TINY, f"tracking.uri={store}", f"tracking.experiment={experiment}"]
    earlier = run_cli(*common, "seed=0", "semantics=keras_rl", f"hydra.run.dir={tmp_path / 'single'}")
    assert earlier.returncode == 0, earlier.stderr[-3000:]
    out = run_cli(*common, "-m", "seed=0,1", "semantics=keras_rl,standard", f"hydra.sweep.dir={tmp_path}")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "already finished" in out.stdout  # the earlier job: found, not run again
    client = mlflow.MlflowClient(store)
    runs = client.search_runs([client.get_experiment_by_name(experiment).experiment_id])
    parents = [r for r in runs if r.data.tags.get("stage") == "sweep"]
    children = [r for r in runs if r.data.tags.get("stage") == "dqn"]
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"
    parent = parents[0]
    assert sorted(r.info.run_name for r in children) == ["dqn-seed0", "dqn-seed0", "dqn-seed1", "dqn-seed1"]
    # every job's run is a member, the reused one too, labelled as this sweep labels its variant
    member, label = sweep.member_tag(parent.info.run_id), sweep.variant_tag(parent.info.run_id)
    assert all(r.data.tags.get(member) == "member" for r in children)
    assert sorted(r.data.tags[label] for r in children) == sorted(["dqn[semantics=keras_rl]", "dqn[semantics=standard]"] * 2)
    jobs = sorted(v.split()[1] for k, v in parent.data.tags.items() if k.startswith("job."))
    assert jobs == ["ran", "ran", "ran", "reused"]
    # the method stays derived; what the sweep varies besides seeds labels the variant the analysis groups by
    assert {r.data.tags["method"] for r in children} == {"dqn"}
    ran_here = [r for r in children if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
    assert len(ran_here) == 3 and {r.data.tags["sweep_id"] for r in ran_here} == {parent.data.tags["sweep_id"]}
    assert "Open it with: mlflow ui --backend-store-uri" in out.stdout and "workflowType=machine_learning" in out.stdout
    # every line a job writes says which job wrote it
    job_lines = [line for line in out.stdout.splitlines() if "DQN step 40" in line]
    assert len(job_lines) == 3 and all(line.startswith("[job #") for line in job_lines)

    # the parent carries the study: the verdict first, overrides as params, the analysis, per-variant summaries
    assert parent.data.params["seed"] == "0,1" and parent.data.params["semantics"] == "keras_rl,standard"
    assert parent.data.params["train.steps"] == "40"
    description = parent.data.tags[ui.DESCRIPTION]
    assert description.startswith("_2 protocols, each compared on its own") and "**Verdict**" in description
    assert "`seed` over 0,1, `semantics` over keras_rl,standard" in description
    assert {a.path for a in client.list_artifacts(parent.info.run_id, "analysis")} >= {
        "analysis/curves-" + children[0].data.tags["protocol"][:8] + ".png",
        "analysis/verdict.md",
        "analysis/results.md",
        "analysis/results.csv",
    }
    for variant in ("dqn[semantics=keras_rl]", "dqn[semantics=standard]"):
        name = verdict.metric_name(variant)
        assert parent.data.metrics[f"{name}/seeds"] == 2  # the reused seed counts
        finals = [r.data.metrics["eval/reward"] for r in children if r.data.tags[label] == variant]
        rounded = round(np.mean(finals), stats.decimals(float("nan"), np.mean(finals)))  # 2 seeds: no interval
        assert parent.data.metrics[f"{name}/eval/reward"] == pytest.approx(rounded)
    assert "the sweep's parent run, " in out.stdout and "**Verdict**" in out.stdout
    # the experiment opens as a runs table, with a saved view comparing methods, linked from its description
    experiment = client.get_experiment(parent.info.experiment_id)
    assert experiment.tags["mlflow.experimentKind"] == "custom_model_development"
    view = json.loads(experiment.tags[ui.view_tag(record.VIEW_KEY)])
    assert view["searchFilter"] == "tags.stage = 'dqn' and tags.replicate = 'newest'"
    assert [key["groupByData"] for key in view["groupBy"]["groupByKeys"]] == ["protocol", "variant"]
    assert "metrics.`eval/reward`" in view["selectedColumns"]
    assert ui.experiment_link(experiment.experiment_id, viewStateShareKey=record.VIEW_KEY) in experiment.tags[ui.DESCRIPTION]


def test_help_lists_groups_and_cfg_job_prints_resolved_config():
    helped = run_cli("--help", timeout=60)
    assert helped.returncode == 0
    for group in ("env", "pretrain", "transfer", "tracking", "preset", "arm", "semantics"):
        assert f"{group}: {', '.join(options(group))}" in helped.stdout
    sweeps = sorted(p.stem for p in (ROOT / "sweeps").glob("*.yaml"))
    assert f"Sweeps (sweeps=NAME -m): {', '.join(sweeps)}" in helped.stdout
    for command in (
        "python -m daqn.commands.preexperiment",
        "python -m daqn.commands.probe",
        "python -m daqn.commands.sheet",
        "python -m daqn.commands.random_play",
        "python -m daqn.camera",
        "python -m analysis.report",
    ):
        assert command in helped.stdout
    printed = run_cli("pretrain=none", "--cfg", "job", "--resolve", timeout=60)
    assert printed.returncode == 0 and "corpus: none" in printed.stdout and "experiment: daqn-cartpole" in printed.stdout


def test_bad_combination_fails_with_valid_options():
    out = run_cli("pretrain=background", f"tracking.uri=sqlite:///{ROOT}/nonexistent-should-not-be-created.db", timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip() == "error: pretrain=background makes no sense for env=cartpole; valid: none, all"  # one line
    assert not (ROOT / "nonexistent-should-not-be-created.db").exists()


def test_auto_encoder_is_reused_when_a_job_asks_for_exactly_the_same_one(store):
    experiment = f"test-reuse-{uuid.uuid4().hex[:8]}"
    common = [*TINY, f"tracking.uri={store}", f"tracking.experiment={experiment}"]
    first = pipeline.run(make_cfg(*common))
    again = pipeline.run(make_cfg(*common, "transfer=first"))
    other = pipeline.run(make_cfg(*common, "autoencoder.epochs=1"))
    client = mlflow.MlflowClient(store)
    tags = [client.get_run(r["run_id"]).data.tags for r in (first, again, other)]
    assert [t["pretrain_reused"] for t in tags] == ["false", "true", "false"]
    assert tags[1]["pretrain_run_id"] == tags[0]["pretrain_run_id"] != tags[2]["pretrain_run_id"]
    ae_runs = client.search_runs([client.get_experiment_by_name(experiment).experiment_id], "tags.stage = 'autoencoder'")
    assert len(ae_runs) == 2


def test_paper_sweep_definition_runs_every_arm_in_parallel_and_survives_a_failing_job(store, tmp_path):
    experiment = f"test-sweepdef-{uuid.uuid4().hex[:8]}"
    out = run_cli(
        "-m",
        "sweeps=cartpole_paper",
        "seed=0",
        "agent.lr=0.001,-1",
        *TINY,
        f"tracking.uri={store}",
        f"tracking.experiment={experiment}",
        f"hydra.sweep.dir={tmp_path}",
    )
    assert out.returncode != 0  # the jobs with a negative learning rate fail …
    client = mlflow.MlflowClient(store)
    runs = client.search_runs([client.get_experiment_by_name(experiment).experiment_id])
    dqn_runs = [r for r in runs if r.data.tags.get("stage") == "dqn"]
    assert sorted(r.data.tags["method"] for r in dqn_runs) == ["daqn-all", "dqn", "first-layer-all"]  # … the others run …
    assert {r.info.status for r in dqn_runs} == {"FINISHED"} and {r.data.params["agent.lr"] for r in dqn_runs} == {"0.001"}
    assert len([r for r in runs if r.data.tags.get("stage") == "autoencoder"]) == 1  # … the refused jobs trained nothing …
    parent = next(r for r in runs if r.data.tags.get("stage") == "sweep")
    failures = [v for k, v in parent.data.tags.items() if k.startswith("failed_job.")]
    assert len(failures) == 3 and all(
        "agent.lr=-1" in f and "it must not be negative" in f for f in failures
    )  # … and are recorded
    assert parent.info.status == "FAILED"


class RecordingClient:
    """An MLflow client that records what reaches the store."""

    def __init__(self):
        self.batches = []

    def create_run(self, experiment_id, run_name, tags):
        return type("Created", (), {"info": type("Info", (), {"run_id": "r1"})})()

    def log_batch(self, run_id, metrics=(), params=(), tags=()):
        self.batches.append([(m.key, m.step) for m in metrics])


def test_metrics_reach_the_store_at_every_evaluation_and_within_seconds(monkeypatch):
    from daqn.tracking import runs

    clock = [100.0]
    monkeypatch.setattr(runs.time, "monotonic", lambda: clock[0])
    client = RecordingClient()
    run = runs.Run(client, "0", "r", {}, flush_seconds=5.0)
    run.log_metrics({"train/loss": 1.0}, 10)
    run.log_metrics({"train/loss": 0.9}, 20)
    assert client.batches == []  # buffered
    clock[0] += 5.0
    run.log_metrics({"train/loss": 0.8}, 30)  # the buffer is 5 s old: written
    assert client.batches == [[("train/loss", 10), ("train/loss", 20), ("train/loss", 30)]]
    run.log_metrics({"eval/reward": 9.0}, 30)  # an evaluation: written at once
    assert client.batches[-1] == [("eval/reward", 30)]


JOB_ON_A_NEW_STORE = """
import sys, time
from omegaconf import OmegaConf
from daqn.tracking import runs, store
start = float(sys.argv[2])
while time.time() < start:  # every process reaches the new store at the same moment
    time.sleep(0.01)
tracking = OmegaConf.create({"uri": sys.argv[1], "artifacts": None, "experiment": "together"})
client, experiment = store.client_for(tracking)
runs.Run(client, experiment, "job", {}).end()
"""


def test_jobs_that_start_together_on_a_new_store_all_land(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    start = str(time.time() + 15)  # after every interpreter has imported MLflow
    jobs = [
        subprocess.Popen([sys.executable, "-c", JOB_ON_A_NEW_STORE, uri, start], cwd=ROOT, stderr=subprocess.PIPE, text=True)
        for _ in range(6)
    ]
    errors = [job.communicate(timeout=120)[1] for job in jobs]
    assert [job.returncode for job in jobs] == [0] * 6, "\n".join(errors)
    client = mlflow.MlflowClient(uri)
    runs = client.search_runs([client.get_experiment_by_name("together").experiment_id])
    assert len(runs) == 6 and {r.info.status for r in runs} == {"FINISHED"}


def test_an_unreachable_tracking_server_is_named_in_seconds_before_any_work():
    start = time.perf_counter()
    with pytest.raises(ConfigError, match=r"tracking.uri=http://127.0.0.1:9 does not answer .* tracking=local"):
        pipeline.validate(make_cfg("tracking=server", "tracking.uri=http://127.0.0.1:9"))
    assert time.perf_counter() - start < 10


def test_a_stopped_run_ends_killed_and_a_crashed_one_failed(store):
    from daqn.tracking import runs

    client, experiment = store_client(store, f"test-status-{uuid.uuid4().hex[:8]}")
    with pytest.raises(KeyboardInterrupt), runs.Run(client, experiment, "stopped", {}) as stopped:
        raise KeyboardInterrupt
    with pytest.raises(RuntimeError), runs.Run(client, experiment, "crashed", {}) as crashed:
        raise RuntimeError("boom")
    assert [client.get_run(r.id).info.status for r in (stopped, crashed)] == ["KILLED", "FAILED"]


def test_artifacts_folder_that_an_existing_experiment_ignores_is_refused(store, tmp_path):
    experiment = f"test-artifacts-{uuid.uuid4().hex[:8]}"
    store_client(store, experiment, artifacts=str(tmp_path / "first"))
    store_client(store, experiment, artifacts=str(tmp_path / "first"))  # the same folder: fine
    with pytest.raises(ConfigError, match="keeps its artifacts at .*first"):
        store_client(store, experiment, artifacts=str(tmp_path / "second"))


def store_client(uri, experiment, artifacts=None):
    from omegaconf import OmegaConf

    from daqn.tracking import store

    return store.client_for(OmegaConf.create({"uri": uri, "artifacts": artifacts, "experiment": experiment}))


RESUMABLE = ["pretrain=none", "train.steps=3000", "train.log_every=50", "train.checkpoint_every=100", "eval.every=250",
             "eval.episodes=5", "agent.batch_size=256"]  # fmt: skip


def dqn_run(client, experiment):
    found = client.search_runs([client.get_experiment_by_name(experiment).experiment_id], "tags.stage = 'dqn'")
    return found[0] if len(found) == 1 else None


def test_a_killed_run_resumes_in_the_same_mlflow_run_with_the_uninterrupted_history(store, tmp_path):
    experiment, client = f"test-resume-{uuid.uuid4().hex[:8]}", mlflow.MlflowClient(store)
    command = [sys.executable, "run.py", *RESUMABLE, f"tracking.uri={store}", f"tracking.experiment={experiment}"]
    kill_after = random.randrange(500, 2000)  # a random step, whatever the checkpoint cadence
    job = subprocess.Popen(
        [*command, f"hydra.run.dir={tmp_path / 'a'}"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    seen = 0
    while job.poll() is None and seen < kill_after:
        run = client.get_experiment_by_name(experiment) and dqn_run(client, experiment)
        if run is not None:
            seen = max([m.step for m in client.get_metric_history(run.info.run_id, "train/updates")], default=0)
        time.sleep(0.05)
    job.kill()  # SIGKILL: no handler runs, the MLflow run stays RUNNING
    assert job.wait() == -9, f"the job ended before step {kill_after}: {job.stderr.read().decode()[-2000:]}"
    assert dqn_run(client, experiment).info.status == "RUNNING"

    again = subprocess.run([*command, f"hydra.run.dir={tmp_path / 'b'}"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "resuming MLflow run" in again.stdout
    resumed = dqn_run(client, experiment)  # still one run: the same one, finished
    assert resumed is not None and resumed.info.status == "FINISHED"

    whole = f"{experiment}-whole"
    done = subprocess.run([*command[:-1], f"tracking.experiment={whole}", f"hydra.run.dir={tmp_path / 'c'}"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    uninterrupted = dqn_run(client, whole)
    assert history(client, resumed.info.run_id) == history(client, uninterrupted.info.run_id)  # no gap, no repeat
    print(f"killed after step {seen} (aimed at {kill_after}); resumed; histories equal")

    finished_again = subprocess.run([*command, f"hydra.run.dir={tmp_path / 'd'}"], cwd=ROOT, capture_output=True, text=True,
                                    timeout=300)  # fmt: skip
    assert finished_again.returncode == 0 and "already finished as MLflow run " + resumed.info.run_id in finished_again.stdout
    assert dqn_run(client, experiment) is not None  # not run a second time


def test_eight_parallel_jobs_into_one_new_store_land_every_point(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"  # a store that does not exist yet
    out = run_cli("-m", "pretrain=none", "seed=range(8)", "hydra/launcher=joblib", "hydra.launcher.n_jobs=8", "threads=1",
                  "train.steps=100", "train.log_every=10", "eval.every=50", "eval.episodes=3", "agent.warmup=5",
                  f"tracking.uri={uri}", "tracking.experiment=parallel", f"hydra.sweep.dir={tmp_path / 'sweep'}")  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    client = mlflow.MlflowClient(uri)
    found = client.search_runs([client.get_experiment_by_name("parallel").experiment_id], "tags.stage = 'dqn'")
    assert sorted(int(r.data.tags["seed"]) for r in found) == list(range(8)) and {r.info.status for r in found} == {"FINISHED"}
    for run in found:  # every point of every job: 10 training windows, evaluations at 0, 50 and 100
        assert [m.step for m in client.get_metric_history(run.info.run_id, "train/loss")] == list(range(10, 101, 10))
        assert [m.step for m in client.get_metric_history(run.info.run_id, "eval/reward")] == [0, 50, 100]


def test_an_unwritable_store_or_artifact_folder_is_refused_before_any_work(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")  # nothing can be written below a file, whoever runs the test
    with pytest.raises(ConfigError, match="the MLflow store's folder .*a-file.* is not writable"):
        pipeline.validate(make_cfg(f"tracking.uri=sqlite:///{blocker / 'mlflow.db'}"))
    with pytest.raises(ConfigError, match=r"the artifact folder \(tracking.artifacts\) .*a-file.* is not writable"):
        pipeline.validate(make_cfg(f"tracking.uri=sqlite:///{tmp_path / 'mlflow.db'}", f"tracking.artifacts={blocker / 'art'}"))
    assert not (tmp_path / "mlflow.db").exists()  # refused before the store was even created


def test_a_store_that_stops_answering_before_a_run_exists_says_where_the_jobs_files_are(store, monkeypatch, tmp_path):
    from mlflow.exceptions import MlflowException

    def unreachable(self, *args, **kwargs):
        raise MlflowException("API request to http://tracking:5000 failed: connection refused")

    monkeypatch.setattr(pipeline, "_output_dir", lambda: tmp_path)
    monkeypatch.setattr(mlflow.MlflowClient, "create_run", unreachable)
    with pytest.raises(RuntimeError, match=r"stopped accepting .* kept in .* resumes from the last uploaded"):
        tiny_run(store, "pretrain=none")


def test_a_store_that_stops_answering_mid_run_loses_nothing_and_upload_completes_the_run(store, monkeypatch, tmp_path):
    """The store refuses every write from the job's fourth metrics batch on: the job still trains to
    the end, keeps the rest in a journal, and the upload makes the run what an uninterrupted one is."""
    from mlflow.exceptions import MlflowException

    from daqn.commands import upload
    from daqn.tracking.offline import StoreOutage

    batches, original = [], mlflow.MlflowClient.log_batch

    def failing_after_three(self, run_id, metrics=(), **kwargs):
        batches.append(len(metrics))
        if len([b for b in batches if b]) > 3:
            raise MlflowException("API request to http://tracking:5000 failed: connection refused")
        return original(self, run_id, metrics=metrics, **kwargs)

    def refused(self, *args, **kwargs):
        raise MlflowException("API request to http://tracking:5000 failed: connection refused")

    overrides = ["pretrain=none", "train.steps=600", "train.log_every=50", "eval.every=200", "train.checkpoint_every=200"]
    monkeypatch.setattr(pipeline, "_output_dir", lambda: tmp_path)
    monkeypatch.setattr(mlflow.MlflowClient, "log_batch", failing_after_three)
    monkeypatch.setattr(mlflow.MlflowClient, "set_terminated", refused)
    with pytest.raises(
        StoreOutage, match=r"stopped answering during run .* python -m daqn.commands.upload .*mlflow-offline-"
    ) as outage:
        tiny_run(store, *overrides, "tracking.experiment=offline")
    monkeypatch.undo()
    client = mlflow.MlflowClient(store)
    run_id = dqn_run(client, "offline").info.run_id
    assert client.get_run(run_id).info.status == "RUNNING" and f"mlflow-offline-{run_id}" in str(outage.value)
    journal = tmp_path / f"mlflow-offline-{run_id}"
    assert {p.name for p in (journal / "artifacts").iterdir()} >= {"checkpoint.pt", "qnetwork.pt"}
    assert (journal / "metrics.jsonl").read_text().count("eval/reward") >= 1  # the store missed evaluations

    assert upload.main([str(tmp_path)]) == 0
    assert upload.main([str(tmp_path)]) == 0  # a repeated upload adds nothing
    uploaded = client.get_run(run_id)
    assert uploaded.info.status == "FINISHED" and len(uploaded.outputs.model_outputs) == 1  # the policy model too
    assert {a.path for a in list_artifacts(run_id=run_id, tracking_uri=store)} >= {"checkpoint.pt", "qnetwork.pt", "config.yaml"}
    result, _ = tiny_run(store, *overrides, "tracking.experiment=online")
    assert history(client, run_id) == history(client, result["run_id"])


def test_a_stale_journal_never_moves_a_finished_run_back_nor_replaces_its_newer_checkpoint(store, tmp_path):
    """A job went offline and was killed; a rerun finished the run; the old journal is uploaded later."""
    from daqn.commands import upload
    from daqn.tracking import manifest
    from daqn.tracking.offline import Journal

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
    (old / manifest.CHECKPOINT).write_bytes(b"an older checkpoint")
    journal = Journal.start(tmp_path / f"mlflow-offline-{run_id}", run_id, store, "connection refused")
    for path in (old / manifest.CHECKPOINT, manifest.write(old / manifest.CHECKPOINT, 200)):
        journal.log_artifact(path, None)
    journal.log_metrics([mlflow.entities.Metric("eval/reward", 20.0, 0, 200)])  # before the rerun's points: its own
    assert upload.main([str(journal.folder)]) == 0
    after = client.get_run(run_id)
    assert after.info.status == "FINISHED"
    assert (
        Path(client.download_artifacts(run_id, manifest.CHECKPOINT, str(tmp_path / "d"))).read_bytes() == b"the final checkpoint"
    )
    assert [(m.step, m.value) for m in client.get_metric_history(run_id, "eval/reward")] == [(600, 50.0)]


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
    assert resume.checkpoint_of(previous, cfg, {}, tmp_path / "a")["state"]["step"] == 7  # the job folder's verified copy
    (job / manifest.CHECKPOINT).write_bytes(b"")  # and now that one is emptied too
    with pytest.raises(ConfigError, match=r"is damaged .* in the store and in its job folder .*marked FAILED") as refused:
        resume.checkpoint_of(previous, cfg, {}, tmp_path / "b")
    assert "\n" not in str(refused.value) and client.get_run(previous.info.run_id).info.status == "FAILED"


def test_a_tracking_server_that_dies_mid_run_costs_bounded_time_and_the_upload_completes_the_run(tmp_path):
    """A real `mlflow server`, killed while a job trains: the job trains on, ends with the upload command
    (exit 3), and that command, once a server answers again, completes the run point for point."""
    port, experiment = free_port(), "server-outage"
    command = [sys.executable, "run.py", *RESUMABLE, "tracking=server", f"tracking.uri=http://127.0.0.1:{port}",
               f"tracking.experiment={experiment}", f"hydra.run.dir={tmp_path / 'job'}"]  # fmt: skip
    with mlflow_server(tmp_path, port) as uri:
        client = mlflow.MlflowClient(uri)
        job = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        seen = 0
        while job.poll() is None and seen < 500:
            run = client.get_experiment_by_name(experiment) and dqn_run(client, experiment)
            if run is not None:
                seen = max([m.step for m in client.get_metric_history(run.info.run_id, "train/updates")], default=0)
            time.sleep(0.1)
        assert job.poll() is None, f"the job ended before the server went: {job.stderr.read()[-2000:]}"
        run_id = run.info.run_id
    killed = time.monotonic()
    _, stderr = job.communicate(timeout=300)
    print(f"server killed at step {seen}; the job ended {time.monotonic() - killed:.1f} s later")
    assert job.returncode == 3, stderr[-3000:]
    assert f"stopped answering during run {run_id}" in stderr and "python -m daqn.commands.upload" in stderr
    journal = stderr.split("python -m daqn.commands.upload ")[1].split()[0]

    with mlflow_server(tmp_path, port) as uri:  # the same store, back again
        client = mlflow.MlflowClient(uri)
        assert client.get_run(run_id).info.status == "RUNNING"
        sent = subprocess.run([sys.executable, "-m", "daqn.commands.upload", journal], cwd=ROOT, capture_output=True, text=True,
                              timeout=300)  # fmt: skip
        assert sent.returncode == 0 and f"run {run_id}: " in sent.stdout, sent.stdout + sent.stderr
        assert client.get_run(run_id).info.status == "FINISHED"
        steps = {k: [m.step for m in client.get_metric_history(run_id, k)] for k in ("train/loss", "eval/reward")}
        assert steps == {"train/loss": list(range(50, 3001, 50)), "eval/reward": list(range(0, 3001, 250))}
        assert {a.path for a in client.list_artifacts(run_id)} >= {"checkpoint.pt", "qnetwork.pt", "config.yaml"}


def test_the_sweep_parent_callback_outlives_a_store_that_went_away(monkeypatch, caplog):
    from types import SimpleNamespace

    from mlflow.exceptions import MlflowException

    from daqn.tracking import store, sweep

    def gone(*args, **kwargs):
        raise MlflowException("API request to http://tracking:5000 failed: connection refused")

    monkeypatch.setattr(sweep, "job_context", lambda cfg: sweep.JobContext("multirun/x", "parent-id", []))
    monkeypatch.setattr(store, "client_for", gone)
    failed = SimpleNamespace(status=SimpleNamespace(name="FAILED"), _return_value=RuntimeError("boom"), overrides=["seed=1"])
    sweep_run.SweepParentRun().on_job_end(make_cfg(), failed)
    sweep_run.SweepParentRun._close(SimpleNamespace(get_run=gone), "parent-id", "daqn-cartpole", Path("unused"))
    assert "could not record the failed job on parent run parent-id" in caplog.text and "RuntimeError: boom" in caplog.text
    assert "parent run parent-id left RUNNING" in caplog.text


def test_system_metrics_are_one_switch_away(store):
    sampled, client = tiny_run(store, "pretrain=none", "tracking.system_metrics=true", "tracking.system_metrics_every=0.1")
    plain, _ = tiny_run(store, "pretrain=none")
    assert "system/cpu_utilization_percentage" in client.get_run(sampled["run_id"]).data.metrics
    assert not any(k.startswith("system/") for k in client.get_run(plain["run_id"]).data.metrics)


def workers_of(pid: int) -> list[int]:
    """The joblib worker processes a sweep (process `pid`) launched."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            if f"\nPPid:\t{pid}\n" in (proc / "status").read_text() and b"LokyProcess" in (proc / "cmdline").read_bytes():
                found.append(int(proc.name))
        except OSError:
            continue
    return found


def alive(pid: int) -> bool:
    try:
        return "State:\tZ" not in Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False


def test_a_sweep_killed_with_its_parent_stops_its_workers_and_a_rerun_adopts_the_parent(store, tmp_path):
    experiment = f"test-adopt-{uuid.uuid4().hex[:8]}"
    client = mlflow.MlflowClient(store)
    command = [sys.executable, "run.py", "-m", "env=cartpole", "pretrain=none", "seed=0,1", "launch.parallel=2", "threads=1",
               "train.steps=15000", "train.log_every=50", "eval.every=15000", "eval.episodes=2",
               f"tracking.uri={store}", f"tracking.experiment={experiment}"]  # fmt: skip
    sweep_job = subprocess.Popen([*command, f"hydra.sweep.dir={tmp_path / 'a'}"], cwd=ROOT,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        found = client.get_experiment_by_name(experiment) and client.search_runs(
            [client.get_experiment_by_name(experiment).experiment_id], "tags.stage = 'dqn'"
        )
        if found and len(found) == 2 and all("train/loss" in r.data.metrics for r in found):
            break
        time.sleep(0.5)
    workers = workers_of(sweep_job.pid)
    assert len(workers) == 2
    sweep_job.kill()  # kill -9 of the sweep: its joblib workers must not train on
    sweep_job.wait()
    experiment_id = client.get_experiment_by_name(experiment).experiment_id
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(
        r.info.status == "RUNNING" for r in client.search_runs([experiment_id], "tags.stage = 'dqn'")
    ):
        time.sleep(0.5)
    assert {r.info.status for r in client.search_runs([experiment_id], "tags.stage = 'dqn'")} == {"KILLED"}
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(map(alive, workers)):
        time.sleep(0.5)
    assert not any(map(alive, workers))  # the workers themselves are gone, not only their runs

    parents = client.search_runs([experiment_id], "tags.stage = 'sweep'")
    assert len(parents) == 1 and parents[0].info.status == "RUNNING"  # as the kill left it

    again = subprocess.run([*command, f"hydra.sweep.dir={tmp_path / 'b'}"], cwd=ROOT, capture_output=True, text=True,
                           timeout=300)  # fmt: skip
    assert again.returncode == 0, again.stderr[-3000:]
    parents = client.search_runs([experiment_id], "tags.stage = 'sweep'")
    assert [p.info.run_id for p in parents] == [parents[0].info.run_id] and parents[0].info.status == "FINISHED"
    assert parents[0].data.metrics["dqn/seeds"] == 2  # the whole analysis, on the adopted parent
    finished = client.search_runs([experiment_id], "tags.stage = 'dqn' and attributes.status = 'FINISHED'")
    assert len(finished) == 2 and all(r.data.tags[sweep.member_tag(parents[0].info.run_id)] == "member" for r in finished)
