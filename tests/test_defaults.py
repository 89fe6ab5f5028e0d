"""The commands the README and the design card give, as a user types them, at every default that decides a shape:
the image size, the network, the film and the evaluation. Only counts are cut (steps, evaluations' spacing, images,
corpus, episodes, trials, replay slots), so that each job takes seconds and still meets what a full one meets at its
first evaluation. The RPS film at the paper's 120x120 photos killed every such job at step 0 while every test ran
smaller images."""

import uuid

import mlflow
import pytest

from daqn import video
from tests.conftest import make_cfg
from tests.jobs import run_cli

pytestmark = pytest.mark.integration

STEPS, EVERY = 40, 20  # three evaluations: the first, middle and last are each filmed
CUT = [f"train.steps={STEPS}", "train.log_every=10", f"eval.every={EVERY}", "agent.warmup=5", "agent.memory=64",
       "pretrain.samples=64", "autoencoder.epochs=1"]  # fmt: skip
GAMES = ["env.corpus_samples=64", "env.collect_envs=2", "eval.episodes=1", "env.max_episode_steps=60"]
COMMANDS = {  # the command as typed, and the counts its env's defaults hold beyond CUT
    "cartpole": ([], ["eval.episodes=3"]),  # `make run`: the paper's CartPole DAQN experiment
    "rps": (["env=rps", "pretrain=background"], ["env.images.count=200", "env.corpus_samples=64", "eval.trials=60"]),
    "atari": (["env=atari", "pretrain=all"], GAMES),
    "minatar": (["env=minatar", "pretrain=all"], GAMES),
}


def test_the_cut_counts_leave_every_shape_deciding_default_as_the_user_gets_it():
    """What CUT and COMMANDS override is a count: the network, the image size, the film and the game are the defaults."""
    for name, (typed, counts) in COMMANDS.items():
        default, cut = make_cfg(*typed), make_cfg(*typed, *CUT, *counts)
        assert cut.env.network == default.env.network and cut.video == default.video, name
        assert cut.env.get("image_size") == default.env.get("image_size") and cut.env.id == default.env.id, name
        assert cut.autoencoder.get("batch_size") == default.autoencoder.get("batch_size"), name
    assert make_cfg("env=rps").env.image_size == 120 and make_cfg("env=rps").video.record  # the paper's photos, filmed


@pytest.mark.parametrize("name", COMMANDS)
def test_each_shipped_env_s_command_as_typed_finishes_with_its_films(name, store):
    typed, counts = COMMANDS[name]
    experiment = f"test-defaults-{name}-{uuid.uuid4().hex[:8]}"
    out = run_cli(*typed, *CUT, *counts, f"tracking.uri={store}", f"tracking.experiment={experiment}")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "no video of step" not in out.stderr  # the film did not fail quietly either
    client = mlflow.MlflowClient(store)
    (run,) = client.search_runs([client.get_experiment_by_name(experiment).experiment_id], "tags.stage = 'dqn'")
    assert run.info.status == "FINISHED" and max(m.step for m in client.get_metric_history(run.info.run_id,
                                                 make_cfg(*typed).env.headline_metric)) == STEPS  # fmt: skip
    films = sorted(a.path for a in client.list_artifacts(run.info.run_id, video.FOLDER))
    if make_cfg(*typed).video.record:
        suffix = ".png" if name == "rps" else ".gif"
        filmed = sorted(video.filmed_steps(["first", "middle", "last"], STEPS, EVERY))
        assert films == [f"{video.FOLDER}/{video.file_name(step, suffix)}" for step in filmed]
    else:
        assert films == []
