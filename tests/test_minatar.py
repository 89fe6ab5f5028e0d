"""MinAtar: every game builds, steps and passes gymnasium's checks; its randomness follows the seed and a
checkpointed generator; its corpus is deterministic; a tiny DAQN job per game lands in MLflow with its
encoder's lineage; MinAtar's optimiser settings reach PyTorch; the multi-game analysis."""

import copy
import uuid

import gymnasium as gym
import mlflow
import numpy as np
import pandas as pd
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from analysis import games as multigame
from daqn import envs, optim, resume, validation
from daqn.dqn import learner, replay
from daqn.envs.minatar import MinAtarGame
from daqn.errors import ConfigError
from daqn.nets.networks import QNetwork
from daqn.tracking import sweep
from tests.conftest import TINY, make_cfg
from tests.jobs import TINY_ENV, run_cli, tiny_run

GAMES = envs.MINATAR_GAMES
CHANNELS = {"asterix": 4, "breakout": 4, "freeway": 7, "seaquest": 10, "space_invaders": 6}  # MinAtar's state_shape()


def play(env: gym.Env, seed: int, steps: int, actions: np.random.Generator) -> list:
    """Observations and rewards of `steps` random actions from a reset with `seed` (resets after an episode's end)."""
    obs, _ = env.reset(seed=seed)
    trace = [obs]
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = env.step(int(actions.integers(env.action_space.n)))
        trace += [obs, reward]
        if terminated or truncated:
            trace.append(env.reset()[0])
    return trace


@pytest.mark.parametrize("game", GAMES)
def test_every_game_passes_check_env_and_steps_with_uint8_grids(game):
    env = gym.make(envs.minatar_id(game))
    check_env(env.unwrapped, skip_render_check=False)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (10, 10, CHANNELS[game]) and obs.dtype == np.uint8 and set(np.unique(obs)) <= {0, 1}
    assert env.action_space.n == 6 and len(env.unwrapped.get_action_meanings()) == 6  # MinAtar's paper: all 6
    for t in range(300):
        obs, reward, terminated, truncated, _ = env.step(t % 6)
        assert obs in env.observation_space and isinstance(reward, float)
        if terminated or truncated:
            env.reset()
    frame = env.unwrapped.render()
    assert frame.shape == (160, 160, 3) and frame.dtype == np.uint8


def test_minimal_action_set_keeps_minatars_own_minimal_actions():
    env = MinAtarGame("breakout", minimal_action_set=True)
    assert env.action_space.n == len(env.game.minimal_action_set()) and env.get_action_meanings() == ["NOOP", "LEFT", "RIGHT"]


@pytest.mark.parametrize("game", ["asterix", "seaquest"])  # both draw spawns from the game's generator
def test_seed_fixes_the_game_and_a_restored_generator_continues_it(game):
    env = gym.make(envs.minatar_id(game))
    first, again = play(env, 7, 400, np.random.default_rng(1)), play(env, 7, 400, np.random.default_rng(1))
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    other = play(env, 8, 400, np.random.default_rng(1))
    assert not all(np.array_equal(a, b) for a, b in zip(first, other, strict=False))
    # as the DQN loop checkpoints: the generator's state at an episode's end, restored into a fresh env
    env.reset(seed=3)
    saved = env.unwrapped.np_random.bit_generator.state
    continued = play_on(env, 300)
    fresh = gym.make(envs.minatar_id(game))
    fresh.reset(seed=99)
    fresh.unwrapped.np_random = np.random.Generator(np.random.PCG64())
    fresh.unwrapped.np_random.bit_generator.state = saved
    assert all(np.array_equal(a, b) for a, b in zip(continued, play_on(fresh, 300), strict=True))


def play_on(env: gym.Env, steps: int) -> list:
    """A new episode (no seed) and `steps` steps of a fixed action sequence."""
    trace = [env.reset()[0]]
    for t in range(steps):
        obs, reward, terminated, truncated, _ = env.step(t % 6)
        trace += [obs, reward]
        if terminated or truncated:
            trace.append(env.reset()[0])
    return trace


def test_random_policy_corpus_is_deterministic_under_its_seed():
    plugin = envs.plugin(make_cfg("env=minatar", "env.game=space_invaders", "env.collect_envs=2").env)
    corpus = plugin.observations("all", 500, seed=4)
    assert corpus.shape == (500, 10, 10, 6) and corpus.dtype == np.uint8
    assert np.array_equal(corpus, plugin.observations("all", 500, seed=4))
    assert not np.array_equal(corpus, plugin.observations("all", 500, seed=5))


def test_an_unknown_game_is_refused_naming_the_five():
    cfg = make_cfg("env=minatar", "env.game=pong")
    with pytest.raises(ConfigError, match="env.game='pong'; valid: asterix, breakout, freeway, seaquest, space_invaders"):
        envs.plugin(cfg.env).check_settings(cfg.eval)


def test_minatars_network_and_centered_rmsprop_reach_pytorch():
    cfg = make_cfg("env=minatar", "env.game=seaquest")
    qnet = QNetwork(cfg.env.network, (10, 10, 10), 6)
    convs = [m for m in qnet.modules() if isinstance(m, torch.nn.Conv2d)]
    denses = [m for m in qnet.modules() if isinstance(m, torch.nn.Linear)]
    assert [(c.in_channels, c.out_channels, c.kernel_size, c.stride) for c in convs] == [(10, 16, (3, 3), (1, 1))]
    assert [(d.in_features, d.out_features) for d in denses] == [(8 * 8 * 16, 128), (128, 6)]
    optimizer = optim.make(cfg.agent.optimizer, qnet.parameters(), cfg.agent.lr, "agent", cfg.agent.optimizer_options)
    group = optimizer.param_groups[0]
    assert isinstance(optimizer, torch.optim.RMSprop)
    assert {k: group[k] for k in cfg.agent.optimizer_options} == dict(cfg.agent.optimizer_options)
    assert group["lr"] == cfg.agent.lr
    # MinAtar's examples/dqn.py: RMSprop(lr, alpha=0.95, centered=True, eps=0.01), no momentum (its GRAD_MOMENTUM was unused)
    assert (group["alpha"], group["centered"], group["eps"], group["momentum"]) == (0.95, True, 0.01, 0)


def test_minatar_runs_minatars_loop_unless_the_papers_is_chosen():
    assert make_cfg("env=minatar").semantics.name == "standard"  # one update per frame, transitions only, torch init
    assert make_cfg("preset=minatar_small").semantics.name == "standard"
    assert make_cfg("env=minatar", "semantics=keras_rl").semantics.name == "keras_rl"
    assert make_cfg("env=cartpole").semantics.name == make_cfg("env=rps").semantics.name == "keras_rl"  # the paper's three


def test_the_training_measure_is_the_one_the_loop_logs_and_old_runs_are_named_in_one_line():
    from types import SimpleNamespace

    from daqn.dqn import state as dqn_state

    assert multigame.MEASURES["training"] == dqn_state.RECENT_RETURN
    old = [SimpleNamespace(info=SimpleNamespace(run_id=f"r{i}"), data=SimpleNamespace(metrics={"eval/reward": 1.0}))
           for i in range(2)]  # fmt: skip
    with pytest.raises(SystemExit, match=r"--measure training reads train/return_last100, which 2 run\(s\) did not log .*r0, r1"):
        multigame.measured(old, "training", "eval/reward")
    assert multigame.measured(old, "greedy", "eval/reward") == "eval/reward"


def test_minatars_published_dqn_is_the_reference_of_the_training_measure_on_the_full_protocol():
    from types import SimpleNamespace

    def runs(steps: int):
        return [SimpleNamespace(data=SimpleNamespace(params={"train.steps": str(steps), "env.name": "minatar"}))]

    published = multigame.reference_scores(multigame.PUBLISHED)
    assert set(published) == {envs.minatar_id(g) for g in GAMES}  # every game, by its id
    assert multigame.default_reference(runs(make_cfg("env=minatar").train.steps), "training") == multigame.PUBLISHED
    assert multigame.default_reference(runs(make_cfg("env=minatar").train.steps), "greedy") is None
    assert multigame.default_reference(runs(make_cfg("preset=minatar_small").train.steps), "training") is None


def test_an_optimizer_option_the_optimizer_lacks_is_refused_naming_its_options():
    with pytest.raises(ConfigError, match=r"agent.optimizer_options.centered: adam has no such option; valid: .*betas"):
        optim.check_optimizer("adam", 0.001, "agent", {"centered": True})


@pytest.mark.integration
@pytest.mark.parametrize("game", GAMES)
def test_tiny_daqn_job_per_game_lands_in_mlflow_with_its_encoders_lineage(store, game):
    result, client = tiny_run(store, "env=minatar", f"env.game={game}", "pretrain=all", "seed=1")
    run = client.get_run(result["run_id"])
    assert run.info.status == "FINISHED" and run.data.tags["method"] == "daqn-all"
    assert run.data.params["env.id"] == envs.minatar_id(game) and run.data.params["agent.optimizer"] == "rmsprop"
    assert [m.step for m in client.get_metric_history(run.info.run_id, "eval/reward")] == [0, 20, 40]
    ae_run = client.get_run(run.data.tags["pretrain_run_id"])
    assert ae_run.data.tags["stage"] == "autoencoder" and ae_run.info.status == "FINISHED"
    used = [(d.dataset.name, d.tags[0].value) for d in run.inputs.dataset_inputs]
    assert ("minatar-all", "pretraining") in used
    assert [d.dataset.digest for d in ae_run.inputs.dataset_inputs] == [
        d.dataset.digest for d in run.inputs.dataset_inputs if d.dataset.name == "minatar-all"
    ]


def _scores(values: dict[str, dict[str, list[float]]]) -> pd.DataFrame:
    rows = [(g, v, s, x) for v, by_game in values.items() for g, xs in by_game.items() for s, x in enumerate(xs)]
    return pd.DataFrame(rows, columns=["game", "variant", "seed", "value"])


def test_games_tables_normalise_per_game_and_aggregate_across_games():
    # daqn-all beats dqn by a margin in every game, on scales 10x apart
    scores = _scores(
        {
            "dqn": {"a": [2.0, 3.0, 4.0], "b": [20.0, 30.0, 40.0]},
            "daqn-all": {"a": [5.0, 6.0, 7.0], "b": [50.0, 60.0, 70.0]},
        }
    )
    found = multigame.Games(scores, {"a": 100, "b": 100}, {"a": 1.0, "b": 10.0}, {"a": 3.0, "b": 30.0}, "test", "eval/reward")
    normalised = found.normalised()
    one = normalised[(normalised.variant == "dqn") & (normalised.game == "a")].value.to_numpy()
    assert np.allclose(one, (np.array([2.0, 3.0, 4.0]) - 1.0) / (3.0 - 1.0))
    per_game, aggregate = multigame.tables(found)
    rows = per_game.set_index(["game", "variant"])
    assert rows.loc[("b", "daqn-all"), "diff"] == pytest.approx(30.0) and rows.loc[("a", "daqn-all"), "pairs"] == 3
    by_variant = aggregate.set_index("variant")
    assert by_variant.loc["daqn-all", "p_improve"] == 1.0  # every seed beats every dqn seed in both games
    assert by_variant.loc["daqn-all", "iqm"] > by_variant.loc["dqn", "iqm"]
    assert by_variant.loc["dqn", "iqm_low"] <= by_variant.loc["dqn", "iqm"] <= by_variant.loc["dqn", "iqm_high"]
    text = multigame.markdown(found, per_game, aggregate)
    assert "| game | step | random | dqn | daqn-all |" in text and "| daqn-all |" in text and "random policy 0, test 1" in text
    # 3 seeds, below verdict.MIN_SEEDS: the values alone, no interval and no P(better), in the table and the figure
    assert "| a | 100 | 1 | 3.00 | 6.00; Δ 3.00 |" in text
    assert "| daqn-all | " in text and text.partition("| daqn-all | ")[2].partition("\n")[0].endswith("| – |")


def test_a_game_whose_reference_does_not_beat_random_is_left_out_of_the_aggregate():
    scores = _scores({"dqn": {"a": [1.0, 2.0], "b": [0.0, 0.0]}, "daqn-all": {"a": [2.0, 3.0], "b": [0.0, 1.0]}})
    found = multigame.Games(scores, {"a": 10, "b": 10}, {"a": 0.0, "b": 0.5}, {"a": 1.5, "b": 0.0}, "test", "eval/reward")
    assert found.unscaled() == ["b"] and set(found.normalised().game) == {"a"}
    per_game, aggregate = multigame.tables(found)
    assert "Left out, their reference no better than the random policy: b." in multigame.markdown(found, per_game, aggregate)


@pytest.mark.integration
def test_minatar_sweep_reports_each_game_and_the_table_across_games_on_its_parent(store, tmp_path):
    experiment = f"test-games-{uuid.uuid4().hex[:8]}"
    # episodes of at most 15 steps: the 40 training steps end some, so the training measure has points
    out = run_cli(
        "sweeps=minatar_small", "-m", "env.game=breakout,freeway", "seed=0,1", "arm=dqn,daqn_all", *TINY,
        *TINY_ENV["minatar"], "env.max_episode_steps=15", "env.corpus_samples=200", f"tracking.uri={store}",
        f"tracking.experiment={experiment}", f"hydra.sweep.dir={tmp_path}",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    client = mlflow.MlflowClient(store)
    runs = client.search_runs([client.get_experiment_by_name(experiment).experiment_id])
    parent = next(r for r in runs if r.data.tags.get("stage") == "sweep")
    children = [r for r in runs if r.data.tags.get("stage") == "dqn"]
    assert len(children) == 8 and "report_error" not in parent.data.tags
    # the game is a protocol, not a variant: each game compares daqn-all with its own dqn
    label = sweep.variant_tag(parent.info.run_id)
    assert {r.data.tags[label] for r in children} == {"dqn", "daqn-all"}
    assert len({r.data.tags["protocol"] for r in children}) == 2
    logged = {a.path for a in client.list_artifacts(parent.info.run_id, "analysis")}
    assert {"analysis/games.md", "analysis/games.csv", "analysis/games.png", "analysis/verdict.md"} <= logged
    table = pd.read_csv(client.download_artifacts(parent.info.run_id, "analysis/games.csv", str(tmp_path / "a")))
    for (game, variant), row in table.set_index(["game", "variant"]).iterrows():
        finals = [
            r.data.metrics["eval/reward"] for r in children if r.data.params["env.id"] == game and r.data.tags[label] == variant
        ]
        assert row["seeds"] == 2 and row["mean"] == pytest.approx(np.mean(finals))
    assert set(table.game) == {envs.minatar_id("breakout"), envs.minatar_id("freeway")}
    text = multigame.main(["--experiment", experiment, "--parent", parent.info.run_id, "--measure", "training",
                           "--tracking-uri", store, "--out", str(tmp_path / "training")])  # fmt: skip
    assert "the mean return of the last 100 training episodes (exploration on) (`train/return_last100`)" in text
    redrawn = {a.path for a in client.list_artifacts(parent.info.run_id, "analysis/training")}
    assert "analysis/training/games.md" in redrawn  # --parent logs to the parent, as analysis.report does


def _minatar_learner(compiled: bool):
    """MinAtar's network, its target and centered RMSprop (`compiled`: optim.make's), from torch seed 0."""
    cfg = make_cfg("env=minatar")
    torch.manual_seed(0)
    qnet = QNetwork(cfg.env.network, (10, 10, 4), 6)
    optimizer = optim.make("rmsprop", qnet.parameters(), cfg.agent.lr, "agent", cfg.agent.optimizer_options, compiled)
    return qnet, copy.deepcopy(qnet).requires_grad_(False), optimizer


def _train(qnet, target, optimizer, steps: int, seed: int) -> None:
    """`steps` updates on batches of random grids drawn from `seed`."""
    rng = np.random.default_rng(seed)
    memory = replay.make(64, (10, 10, 4), np.dtype(np.uint8), "uniform", 0)
    for _ in range(64):
        grid = rng.integers(0, 2, (10, 10, 4), dtype=np.uint8)
        memory.add(grid, int(rng.integers(6)), float(rng.integers(2)), grid, bool(rng.integers(2)))
    for _ in range(steps):
        learner.update(qnet, target, optimizer, memory.sample(32, rng, torch.device("cpu")), 0.99, False, 1.0, None)


@pytest.mark.integration
def test_compile_optimizer_fuses_rmsprops_step_to_rounding_and_its_state_resumes_it_exactly():
    eager, compiled = _minatar_learner(False), _minatar_learner(True)
    for learner_ in (eager, compiled):
        _train(*learner_, steps=10, seed=0)
    assert "step" in vars(compiled[2]) and "step" not in vars(eager[2])  # the instance's step is the compiled one
    for a, b in zip(eager[0].parameters(), compiled[0].parameters(), strict=True):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-6)  # the same arithmetic, fused: rounding apart
    saved = [copy.deepcopy(part.state_dict()) for part in compiled]
    _train(*compiled, steps=3, seed=1)  # the run goes on ...
    resumed = _minatar_learner(True)  # ... and a fresh process resumes it from its checkpoint
    for part, state in zip(resumed, saved, strict=True):
        part.load_state_dict(state)
    _train(*resumed, steps=3, seed=1)
    assert all(torch.equal(a, b) for a, b in zip(compiled[0].parameters(), resumed[0].parameters(), strict=True))


def test_compile_optimizer_leaves_fused_optimizers_alone_and_not_the_runs_identity(monkeypatch):
    qnet = QNetwork(make_cfg("env=minatar").env.network, (10, 10, 4), 6)
    assert "step" not in vars(optim.make("adam", qnet.parameters(), 0.001, compiled=True))  # fused already
    assert resume.run_key(make_cfg(), {}) == resume.run_key(make_cfg("compile_optimizer=true"), {})
    from torch._inductor import config as inductor

    monkeypatch.setattr(inductor.cpp, "cxx", (None, "no-such-compiler"))
    with pytest.raises(ConfigError, match="compile_optimizer=true needs a C\\+\\+ compiler .*'no-such-compiler'"):
        validation.validate(make_cfg("compile_optimizer=true"))
