"""End to end, one job at a time: every env and method lands in MLflow with its tags, params, metrics,
artifacts and model; seeds repeat exactly; transfer and auto-encoder reuse do what they say."""

import re
import subprocess
import sys
import uuid
import warnings

import cv2
import mlflow
import numpy as np
import pytest
import torch
from mlflow.artifacts import list_artifacts

from daqn import cli, envs, machine, pipeline, stopwatch
from daqn.tracking import provenance, ui
from tests.conftest import CEILING, ROOT, TINY, make_cfg, options
from tests.jobs import (
    EVAL_METRIC,
    JOBS,
    TINY_ENV,
    artifact,
    assert_policy_model_serves_the_trained_network,
    history,
    run_cli,
    tiny_run,
)

pytestmark = pytest.mark.integration  # whole jobs, in this process or in run.py's


@pytest.mark.parametrize("env, pretrain, transfer, method", JOBS)
def test_tiny_job_records_runs_tags_params_metrics_and_artifacts(store, tmp_path, env, pretrain, transfer, method):
    cache = [f"env.images.cache={tmp_path}"] if env == "rps" else []
    result, client = tiny_run(store, f"env={env}", f"pretrain={pretrain}", f"transfer={transfer}", "seed=3", *cache)
    run = client.get_run(result["run_id"])
    game = make_cfg(f"env={env}").env.get("game")  # an env of several games names the one played
    played = f"{method}-{game}" if game else method
    assert run.info.run_name == f"{played}-seed3" and run.info.status == "FINISHED"
    tags = run.data.tags
    assert [tags[k] for k in ("method", "env", "corpus", "seed", "stage")] == [method, env, pretrain, "3", "dqn"]
    # MLflow's own fields: where it comes from, what it read, what it produced, in words with links
    assert tags["mlflow.source.git.commit"] == provenance.git_commit() and tags["mlflow.source.name"]
    description = tags[ui.DESCRIPTION]
    on = f"{env} {game}" if game else env
    assert f"**{method}**, seed 3, on {on}" in description and f"runs:/{run.info.run_id}/{method}-seed3" in description
    assert tags["protocol"] and tags["run_key"] and tags["replicate"] == "newest"
    params = run.data.params  # its protocol in words, beside its key
    assert f"{int(params['train.steps']):,} DQN steps" in description and f"(protocol `{tags['protocol'][:8]}`)" in description
    assert f"{params['eval.episodes']} greedy test episodes every {int(params['eval.every']):,} steps" in description
    # the machine: the same seed takes another path on another CPU
    assert tags["machine.cpu"] and tags["machine.isa"] == machine.isa() and tags["machine.torch"] == torch.__version__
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


def test_logging_the_policy_model_raises_no_warning_of_ours(store):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tiny_run(store, "env=cartpole", "pretrain=none")
    ours = [str(w.message) for w in caught if "type hint" in str(w.message).lower() and "predict" in str(w.message)]
    assert not ours  # the predict method's input is typed (daqn/policy/model_code.py)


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


def test_a_replay_kept_on_the_device_changes_nothing_a_run_computes(store):
    # Breakout's frame replay, its observations as (CPU) tensors as a GPU run keeps them
    host, client = tiny_run(store, "env=atari", "pretrain=none", "seed=2", "replay_storage=host")
    device, _ = tiny_run(store, "env=atari", "pretrain=none", "seed=2", "replay_storage=device")
    assert client.get_run(device["run_id"]).data.params["replay_storage"] == "device"
    assert history(client, host["run_id"]) == history(client, device["run_id"])


@pytest.mark.parametrize("env", ["cartpole", "rps"])
def test_same_seed_same_config_gives_identical_metric_history(store, tmp_path, env):
    extra = [f"env={env}", f"env.images.cache={tmp_path}"] if env == "rps" else []
    a, client = tiny_run(store, "seed=5", *extra)
    b, _ = tiny_run(store, "seed=5", *extra)
    c, _ = tiny_run(store, "seed=6", *extra)
    assert history(client, a["run_id"]) == history(client, b["run_id"])
    assert history(client, a["run_id"]) != history(client, c["run_id"])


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


def test_help_lists_groups_and_cfg_job_prints_resolved_config():
    helped = run_cli("--help", timeout=CEILING)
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
    printed = run_cli("pretrain=none", "--cfg", "job", "--resolve", timeout=CEILING)
    assert printed.returncode == 0 and "corpus: none" in printed.stdout and "experiment: daqn-cartpole" in printed.stdout


def test_bad_combination_fails_with_valid_options():
    out = run_cli("pretrain=background", f"tracking.uri=sqlite:///{ROOT}/nonexistent-should-not-be-created.db", timeout=CEILING)
    assert out.returncode == 2
    assert out.stderr.strip() == "error: pretrain=background makes no sense for env=cartpole; valid: none, all"  # one line
    assert not (ROOT / "nonexistent-should-not-be-created.db").exists()


def test_auto_encoder_is_reused_when_a_job_asks_for_exactly_the_same_one(store):
    experiment = f"test-reuse-{uuid.uuid4().hex[:8]}"
    common = [*TINY, f"tracking.uri={store}", f"tracking.experiment={experiment}"]
    first = pipeline.run_job(make_cfg(*common))
    again = pipeline.run_job(make_cfg(*common, "transfer=first"))
    other = pipeline.run_job(make_cfg(*common, "autoencoder.epochs=1"))
    client = mlflow.MlflowClient(store)
    tags = [client.get_run(r["run_id"]).data.tags for r in (first, again, other)]
    assert [t["pretrain_reused"] for t in tags] == ["false", "true", "false"]
    assert tags[1]["pretrain_run_id"] == tags[0]["pretrain_run_id"] != tags[2]["pretrain_run_id"]
    ae_runs = client.search_runs([client.get_experiment_by_name(experiment).experiment_id], "tags.stage = 'autoencoder'")
    assert len(ae_runs) == 2


HEAVY = {"torch", "mlflow", "matplotlib", "scipy", "cv2"}


@pytest.mark.parametrize(
    "module", sorted({m.group(1) for command, _ in cli.COMMANDS if (m := re.match(r"python -m (\S+)", command))} | {"run"})
)
def test_every_commands_help_answers_without_loading_torch_or_mlflow(module):
    probe = (  # the command as `python -m` runs it, then what it had imported when --help ended it
        f"import runpy, sys\nsys.argv = [{module!r}, '--help']\ntry:\n    runpy.run_module({module!r}, run_name='__main__')\n"
        f"except SystemExit as done:\n    assert done.code in (0, None)\nprint(sorted({HEAVY!r} & set(sys.modules)))"
    )
    helped = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=CEILING)
    assert helped.returncode == 0, helped.stderr
    assert helped.stdout.strip().splitlines()[-1] == "[]", helped.stdout[-500:]
