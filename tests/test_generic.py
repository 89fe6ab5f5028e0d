"""Any gymnasium env by its id (`env=gym env.id=...`): the network its spaces call for, gymnasium's own wrappers for
images, a researcher's own env package (tests/my_envs), and one error line for what DAQN cannot take."""

import math
import uuid

import mlflow
import numpy as np
import pytest
import torch

from daqn import envs, pipeline, validation, video
from daqn.errors import ConfigError
from tests.conftest import make_cfg
from tests.jobs import run_cli

OWN = "tests.my_envs"


def settled(*overrides: str):
    cfg = make_cfg("env=gym", *overrides)
    validation.validate(cfg)
    return cfg


@pytest.mark.parametrize(
    ("env_id", "scale"),
    [("Acrobot-v1", 1 / (9 * math.pi)), ("MountainCar-v0", 1 / 1.2), ("CartPole-v1", 1.0)],  # CartPole: unbounded
)
def test_a_vector_env_gets_the_dense_encoder_scaled_by_its_finite_bounds(env_id, scale):
    cfg = settled(f"env.id={env_id}")
    assert [layer.kind for layer in cfg.env.network.encoder] == ["dense", "dense"]
    assert cfg.env.network.input_scale == pytest.approx(scale, rel=1e-6) and cfg.env.id == env_id
    env = envs.plugin(cfg.env).make()
    qnet = pipeline.initial_qnetwork(cfg.env.network, cfg.semantics.init, cfg.seed, env)
    observation, _ = env.reset(seed=0)
    assert qnet(torch.as_tensor(observation[None])).shape == (1, env.action_space.n)  # the settled network takes it


def test_an_image_env_gets_the_conv_encoder_after_gymnasiums_own_wrappers():
    cfg = settled(f"env.id={OWN}:Pixels-v0", "env.image.size=42", "env.image.grayscale=true", "env.image.frame_stack=3")
    assert cfg.env.network.encoder[0].kind == "conv" and cfg.env.network.input_scale == pytest.approx(1 / 255)
    plugin = envs.plugin(cfg.env)
    single, vector = plugin.make(), plugin.make_vec(2)
    first, _ = single.reset(seed=0)
    assert first.shape == (42, 42, 3) and first.dtype == np.uint8  # grey frames, three stacked on the channels
    assert vector.reset(seed=0)[0].shape == (2, 42, 42, 3)
    later, *_ = single.step(1)
    np.testing.assert_array_equal(later[..., :2], first[..., 1:])  # the oldest frame left, the newest came in last


def test_a_wrapper_can_make_a_space_daqn_takes():
    cfg = settled(f"env.id={OWN}:Rooms-v0", "env.wrappers=[{_target_: gymnasium.wrappers.FlattenObservation}]")
    assert cfg.env.network.encoder[0].kind == "dense" and envs.plugin(cfg.env).make().observation_space.shape == (2,)


def test_env_kwargs_and_wrappers_reach_the_env():
    cfg = settled(f"env.id={OWN}:Maze-v0", "+env.kwargs.length=12",
                  "env.wrappers=[{_target_: gymnasium.wrappers.TimeAwareObservation}]")  # fmt: skip
    env = envs.plugin(cfg.env).make()
    obs, _ = env.reset(seed=0)
    assert env.unwrapped.length == 12 and obs.shape == (3,)  # the cell, the cells left, and the time


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["env.id=Pendulum-v1"], r"env.id=Pendulum-v1 has actions Box\(-2.0, 2.0, \(1,\), float32\); DAQN needs a Discrete"),
        ([f"env.id={OWN}:Rooms-v0"], r"observes Dict\('cell': .*DAQN takes a Discrete .*FlattenObservation"),
        (["env.id=Acrobat-v1"], r"env.id='Acrobat-v1' is not a registered gymnasium id .*did you mean Acrobot-v1"),
        (["env.id=tests.no_such_envs:Maze-v0"], r"its module tests.no_such_envs fails to import \(ModuleNotFoundError: No "),
        ([f"env.id={OWN}:Maze-v0", "+env.kwargs.width=3"], r"env.kwargs.width: gym.make\(tests.my_envs:Maze-v0\) refuses it"),
        ([f"env.id={OWN}:Maze-v0", "env.wrappers=[{_target_: os.path.join}]"], r"env.wrappers\[0\]._target_='os.path.join' is"),
        ([f"env.id={OWN}:Maze-v0", "env.wrappers=[{_target_: numpy.ndarray}]"], r"is not a gymnasium wrapper class"),
    ],
    ids=["continuous-actions", "dict-observations", "bad-id", "bad-module", "bad-kwarg", "not-a-class", "not-a-wrapper"],
)
def test_what_daqn_cannot_take_is_one_line_before_any_work(overrides, message):
    with pytest.raises(ConfigError, match=message) as refused:
        settled(*overrides)
    assert "\n" not in str(refused.value)


def test_an_id_on_a_paper_envs_config_is_refused_naming_env_gym():
    with pytest.raises(ConfigError, match=r"env.id=Acrobot-v1 on env=cartpole: .* daqn/CartPole300-v1; for another "
                                          "gymnasium env use env=gym env.id=Acrobot-v1"):  # fmt: skip
        validation.validate(make_cfg("env.id=Acrobot-v1"))


def test_a_corpus_the_env_has_not_is_refused_naming_the_ones_it_has():
    with pytest.raises(ConfigError, match=r"pretrain=background makes no sense for env=gym; valid: none, all"):
        settled("env.id=Acrobot-v1", "pretrain=background")


@pytest.mark.integration
@pytest.mark.parametrize(
    ("env_id", "extra"),
    [
        ("Acrobot-v1", ["objective=contrastive", "transfer=first"]),
        (f"{OWN}:Pixels-v0", ["objective=vae"]),
        (f"{OWN}:Maze-v0", ["objective=denoising", "transfer=frozen", "env.kwargs.length=6"]),  # a gym.make argument
    ],
    ids=["vector", "image", "own"],
)
def test_a_researchers_own_or_any_registered_env_runs_pretrains_and_films(env_id, extra, store):
    experiment = f"test-gym-{uuid.uuid4().hex[:8]}"
    done = run_cli("env=gym", f"env.id={env_id}", "pretrain=all", *extra, "train.steps=100", "eval.every=50",
                   "eval.episodes=2", "pretrain.samples=128", "autoencoder.epochs=1", "agent.warmup=20", "video.record=true",
                   "env.max_episode_steps=60", f"tracking.uri={store}", f"tracking.experiment={experiment}")  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    client = mlflow.MlflowClient(store)
    (run,) = client.search_runs([client.get_experiment_by_name(experiment).experiment_id], "tags.stage = 'dqn'")
    assert run.info.status == "FINISHED" and run.data.params["env.id"] == env_id
    assert run.data.params.get("env.kwargs.length") == ("6" if "Maze" in env_id else None)  # as typed, no Hydra +
    films = sorted(a.path for a in client.list_artifacts(run.info.run_id, video.FOLDER))
    assert films == [f"{video.FOLDER}/{video.file_name(step)}" for step in (0, 50, 100)]


def noop_steps_until_the_end(make_vec) -> int:
    """Steps of NOOP (a greedy agent that never serves) before the test env ends its game."""
    envs_ = make_vec(1)
    envs_.reset(seed=0)
    for step in range(1, 10_000):
        _, _, terminated, truncated, _ = envs_.step(np.zeros(1, np.int64))
        if terminated[0] or truncated[0]:
            return step
    return 10_000


def test_any_ale_game_plays_with_breakouts_preprocessing_and_an_unknown_one_names_the_nearest():
    pong = make_cfg("env=atari", "env.game=pong")
    validation.validate(pong)
    env = envs.plugin(pong.env).make()
    assert pong.env.id == "daqn/Atari-v0" and env.observation_space.shape == (88, 88, 4) and env.action_space.n == 6
    assert make_cfg("env=atari").env.id == "daqn/Breakout-v0"  # the paper's game stays the default
    with pytest.raises(ConfigError, match=r"env.game='pongg' is no ALE game; did you mean pong"):
        validation.validate(make_cfg("env=atari", "env.game=pongg"))
    with pytest.raises(ConfigError, match=r"env.fire_on_reset=true but freeway has no FIRE action \(NOOP, UP, DOWN\)"):
        validation.validate(make_cfg("env=atari", "env.game=freeway", "env.fire_on_reset=true"))


def test_evaluation_mnih_caps_a_stalled_test_game_and_is_refused_off_ale():
    capped = make_cfg("env=atari", "evaluation=mnih", "eval.max_episode_steps=40")
    assert (capped.eval.epsilon, make_cfg("env=atari", "evaluation=mnih").eval.max_episode_steps) == (0.05, 4500)
    validation.validate(capped)
    plugin = envs.plugin(capped.env)
    assert noop_steps_until_the_end(plugin.evaluator(capped.eval, 0).make_vec) <= 40  # (the no-op start takes some)
    paper = make_cfg("env=atari", "env.max_episode_steps=80")  # the paper's test: the training env's cap
    assert 40 < noop_steps_until_the_end(envs.plugin(paper.env).evaluator(paper.eval, 0).make_vec) <= 80
    with pytest.raises(ConfigError, match=r"eval.max_episode_steps=4500 \(evaluation=mnih\) is ALE's test protocol"):
        validation.validate(make_cfg("env=cartpole", "evaluation=mnih"))


def test_every_task_of_the_cross_task_study_composes_and_validates_on_its_own_env():
    from tests.conftest import options

    ids = {}
    for task in options("task"):
        cfg = make_cfg(f"task={task}")
        validation.validate(cfg)
        ids[task] = cfg.env.id
    assert ids["acrobot"] == "Acrobot-v1" and ids["lunar_lander"] == "LunarLander-v3"
    assert ids["minatar_asterix"] == "daqn/MinAtar-Asterix-v0" and len(set(ids.values())) == len(ids)  # each its own task


@pytest.mark.parametrize("env_id", ["CartPole-v1", "CartPole-v0"])
def test_cartpole_through_env_gym_is_stepped_as_one_array_with_the_sync_envs_numbers(env_id, monkeypatch):
    """The array env returns what gymnasium's SyncVectorEnv of the same env does: the same evaluation, faster."""
    import torch
    from torch import nn

    from daqn.envs import generic

    cfg = settled(f"env.id={env_id}", "eval.episodes=30")
    plugin = envs.plugin(cfg.env)
    torch.manual_seed(3)
    qnet = nn.Sequential(nn.Linear(4, 16), nn.ReLU(), nn.Linear(16, 2)).eval()
    fast = plugin.evaluator(cfg.eval, 0)
    assert "CartPole" in type(fast.make_vec(2).unwrapped).__name__ and fast.make_vec(2).num_envs == 2
    returns, _ = fast.returns(qnet)
    monkeypatch.setattr(generic, "ARRAY_ENVS", {})
    synced, _ = plugin.evaluator(cfg.eval, 0).returns(qnet)
    np.testing.assert_array_equal(returns, synced)


def test_a_gym_make_argument_needs_no_plus_on_the_command_line():
    from daqn.cli import free_form

    assert free_form(["env.kwargs.continuous=false", "env.id=LunarLander-v3", "++env.kwargs.x=1"]) == [
        "++env.kwargs.continuous=false", "env.id=LunarLander-v3", "++env.kwargs.x=1"]  # fmt: skip
