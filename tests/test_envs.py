import math
import subprocess
import sys

import cv2
import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from daqn import envs, evaluate
from daqn.commands import random_play
from daqn.commands.random_play import UniformQ
from daqn.data import imageset, synthetic
from daqn.dqn import replay
from daqn.envs.plugin import EnvPlugin
from tests.conftest import CEILING, ROOT, make_cfg, options


def test_paper_cartpole_passes_gymnasium_checker():
    check_env(envs.plugin(make_cfg().env).make().unwrapped, skip_render_check=True)


def test_pole_limit_is_configurable_and_defaults_to_twelve_degrees():
    def terminates_at(angle_deg, limit):
        env = envs.plugin(make_cfg(f"env.angle_limit_deg={limit}").env).make()
        env.reset(seed=0)
        env.unwrapped.state = np.array([0.0, 0.0, math.radians(angle_deg), 0.0])
        return env.step(0)[2]

    assert not terminates_at(13.5, 15)  # past gym's 12 deg, inside the paper's wording of 15 deg
    assert terminates_at(16.0, 15)
    assert terminates_at(13.5, 12)
    assert envs.plugin(make_cfg().env).make().unwrapped.theta_threshold_radians == pytest.approx(math.radians(12))


def test_episodes_are_truncated_at_max_episode_steps():
    env = envs.plugin(make_cfg("env.max_episode_steps=7").env).make()
    env.reset(seed=0)
    env.unwrapped.theta_threshold_radians = math.pi  # never fails: only the time limit ends it
    env.unwrapped.x_threshold = 1e9
    ends = [env.step(0)[2:4] for _ in range(7)]
    assert ends[-1] == (False, True) and all(e == (False, False) for e in ends[:-1])
    assert isinstance(envs.plugin(make_cfg().env).make_vec(2), gym.vector.VectorEnv)


@pytest.mark.parametrize("num_envs, seed, angle", [(1, 0, 12), (9, 3, 15)])
def test_cartpoles_as_one_array_return_what_separate_envs_return(num_envs, seed, angle):
    """The plug-in's vector CartPole (evaluation, corpus) against a SyncVectorEnv of the single env,
    through many time limits, failures and restarts: every output the same, value and type."""
    kwargs = {"angle_limit_deg": angle, "max_episode_steps": 40}
    cfg = make_cfg(*(f"env.{key}={value}" for key, value in kwargs.items()))
    fast = envs.plugin(cfg.env).make_vec(num_envs)
    separate = gym.make_vec("daqn/CartPole300-v1", num_envs=num_envs, vectorization_mode="sync", **kwargs)
    assert type(fast).__name__ == "PaperCartPoleVector" and fast.observation_space == separate.observation_space
    first = [fast.reset(seed=seed)[0], separate.reset(seed=seed)[0]]
    np.testing.assert_array_equal(*first)
    actions = np.random.default_rng(seed).integers(2, size=(600, num_envs))
    failures = truncations = 0
    for action in actions:
        outputs = separate.step(action)[:4]
        for a, b in zip(fast.step(action)[:4], outputs, strict=True):
            assert a.dtype == b.dtype
            np.testing.assert_array_equal(a, b)
        failures, truncations = failures + outputs[2].sum(), truncations + outputs[3].sum()
    assert failures > num_envs and truncations > 0
    lists = [env.reset(seed=list(range(seed, seed + num_envs)))[0] for env in (fast, separate)]
    np.testing.assert_array_equal(*lists)


def test_the_test_episodes_cartpoles_play_each_envs_first_episode_as_separate_envs_do():
    """The evaluator's vector CartPole skips each env's own restart draws: its first episodes (all a test reads)
    are a SyncVectorEnv's, step for step, and the evaluator plays in it."""
    kwargs = {"angle_limit_deg": 12, "max_episode_steps": 40}
    cfg = make_cfg(*(f"env.{key}={value}" for key, value in kwargs.items()))
    plugin = envs.plugin(cfg.env)
    tests = plugin.make_test_vec(9)
    separate = gym.make_vec("daqn/CartPole300-v1", num_envs=9, vectorization_mode="sync", **kwargs)
    np.testing.assert_array_equal(tests.reset(seed=list(range(3, 12)))[0], separate.reset(seed=list(range(3, 12)))[0])
    done = np.zeros(9, dtype=bool)
    for action in np.random.default_rng(0).integers(2, size=(60, 9)):
        ours, theirs = tests.step(action)[:4], separate.step(action)[:4]
        for a, b in zip(ours, theirs, strict=True):
            np.testing.assert_array_equal(a[~done], b[~done])
        done |= theirs[2] | theirs[3]
    assert done.all()
    evaluator = plugin.evaluator(cfg.eval, 0)
    assert evaluator.make_vec == plugin.make_test_vec


DAQN_IDS = sorted(i for i in gym.registry if i.startswith("daqn/"))


def test_every_env_config_names_a_registered_id_and_a_plugin():
    for env in options("env"):
        cfg = make_cfg(f"env={env}")
        assert cfg.env.id in (DAQN_IDS if env != "gym" else gym.registry)  # env=gym: any registered id, CartPole-v1 first
        assert isinstance(envs.plugin(cfg.env), EnvPlugin)


@pytest.mark.parametrize("env_id", DAQN_IDS)
def test_every_registered_env_builds_with_no_arguments_and_passes_the_checker(env_id):
    env = gym.make(env_id)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def test_bare_rock_paper_scissors_plays_the_embedded_set_at_the_paper_size():
    env = gym.make("daqn/RockPaperScissors-v0").unwrapped
    assert env.observation_space.shape == (120, 120, 3) and len(env.images) > 30_000  # the training hands of 50k
    spec = imageset.EMBEDDED
    train, test = imageset.stratified_split(synthetic.labels_for(spec["count"]), spec["test_fraction"], spec["split_seed"])
    assert set(env.images.indices) <= set(train) and set(env.labels) == {0, 1, 2}
    # Rendered on demand, pixel for pixel the images the generated cache holds.
    first = env.images.indices[:3]
    generated, labels = synthetic.generate(int(first[-1]) + 1, 120, spec["seed"], workers=1, mid_change=spec["mid_change"])
    for k, i in enumerate(first):
        np.testing.assert_array_equal(env.images[k], generated[i])
        assert env.labels[k] == labels[i]
    held_out = gym.make("daqn/RockPaperScissors-v0", size=48, split="test").unwrapped
    assert held_out.observation_space.shape == (48, 48, 3) and set(held_out.images.indices) <= set(test)
    with pytest.raises(ValueError, match="split='validation'; valid: train, test"):
        gym.make("daqn/RockPaperScissors-v0", split="validation")


def test_rock_paper_scissors_keyword_chooses_a_photo_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("DAQN_CACHE", str(tmp_path / "cache"))
    for c, name in enumerate(["rock", "paper", "scissors", "background"]):
        for k in range(4):
            path = tmp_path / "photos" / name / f"{k}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(path), np.full((50, 70, 3), 40 * c + k, np.uint8))
    env = gym.make("daqn/RockPaperScissors-v0", size=32, photos=str(tmp_path / "photos")).unwrapped
    assert env.observation_space.shape == (32, 32, 3)
    assert len(env.images) == 9 and set(env.labels) == {0, 1, 2}  # 3 of 4 photos per hand train; background never plays
    check_env(gym.make("daqn/RockPaperScissors-v0", size=32, photos=str(tmp_path / "photos")), skip_render_check=True)


def test_embedded_set_defaults_are_the_rps_config():
    images = make_cfg("env=rps").env.images
    assert {k: images[k] for k in imageset.EMBEDDED} == imageset.EMBEDDED


@pytest.mark.integration
def test_tracking_and_analysis_import_without_opencv_gymnasium_or_the_generator():
    code = (
        "import sys, daqn.tracking.runs, daqn.tracking.store, daqn.tracking.sweep, analysis.report, analysis.classifier; "
        "print(sorted(m for m in ('cv2', 'gymnasium', 'daqn.data.synthetic', 'daqn.envs') if m in sys.modules))"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=CEILING)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_no_shared_module_names_an_env():
    """Adding an env touches its own module and config files: nothing outside daqn/envs/ switches on env names."""
    shared = [p for p in (ROOT / "daqn").rglob("*.py") if "envs" not in p.parts]
    for path in shared:
        text = path.read_text()
        for name in options("env"):
            assert f'== "{name}"' not in text and f"== '{name}'" not in text, f"{path} switches on env {name}"


def test_breakout_is_the_deterministic_game_preprocessed_and_clipped_for_training_only():
    plugin = envs.plugin(make_cfg("env=atari").env)
    train, scored = plugin.make(), plugin.make_vec(1)
    assert train.observation_space.shape == (88, 88, 4) and train.action_space.n == 4
    game = train.unwrapped._game.unwrapped
    assert (game._frameskip, game.unwrapped.ale.getFloat("repeat_action_probability")) == (4, 0.0)
    obs, _ = train.reset(seed=0)
    assert not obs[..., :3].any() and obs[..., 3].any()  # zeros before the first frame, as the replay rebuilds
    assert train.unwrapped.clip_rewards and not scored.env_fns[0]().unwrapped.clip_rewards
    assert plugin.frame_stack() == 4


def test_frame_replay_rebuilds_what_breakout_showed(tmp_path):
    env = envs.plugin(make_cfg("env=atari", "env.max_episode_steps=60").env).make()
    memory = replay.make(500, (88, 88, 4), np.uint8, "uniform", frame_stack=4)
    shown, rng = [], np.random.default_rng(0)
    obs, _ = env.reset(seed=1)
    for _ in range(150):  # two and a half capped games
        action = int(rng.integers(4))
        next_obs, reward, terminated, truncated, _ = env.step(action)
        memory.add(obs, action, reward, next_obs, terminated)
        shown.append((obs, next_obs))
        if terminated or truncated:
            memory.end_episode(next_obs, padding=False)
            next_obs, _ = env.reset()
        obs = next_obs
    real = [p for p in range(memory.size - 1) if not memory.padding[p]]
    assert len(real) == len(shown) - 1  # every transition but the newest, whose next frame is not stored yet
    stacks, next_stacks = memory._stacks(np.array(real)), memory._stacks(np.array(real) + 1)
    for k, (obs, next_obs) in enumerate(shown[:-1]):
        np.testing.assert_array_equal(stacks[k], obs)
        np.testing.assert_array_equal(next_stacks[k], next_obs)


def test_random_play_scores_a_uniform_policy_with_the_envs_own_evaluator():
    uniform = UniformQ(4, seed=0)
    picks = uniform(torch.zeros(40_000, 1)).argmax(dim=1)
    np.testing.assert_allclose(np.bincount(picks.numpy(), minlength=4) / 40_000, 0.25, atol=0.01)
    cfg = make_cfg("eval.episodes=60")
    scores = random_play.run(cfg)
    assert set(scores) == {"random", "push left", "push right"}
    metrics = scores["random"]
    assert set(metrics) == {"eval/reward", "eval/reward_std"}
    # The same game played by hand with uniform actions: the two means agree within their noise.
    env, rng, returns = envs.plugin(cfg.env).make(), np.random.default_rng(1), []
    for episode in range(60):
        env.reset(seed=episode)
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(int(rng.integers(2)))
            total, done = total + reward, terminated or truncated
        returns.append(total)
    noise = np.sqrt((metrics["eval/reward_std"] ** 2 + np.var(returns)) / 60)
    assert abs(metrics["eval/reward"] - np.mean(returns)) < 4 * noise


def test_random_play_holds_each_action_as_the_evaluator_plays_it():
    """A held action scores what the game gives for pushing one way all episode, on the evaluator's seeds."""
    cfg = make_cfg("eval.episodes=5")
    scores = random_play.run(cfg)
    env = envs.plugin(cfg.env).make()
    for action, name in enumerate(["push left", "push right"]):
        held = []
        for seed in evaluate.episode_seeds(cfg.seed, cfg.eval.episodes, cfg.eval.seed_offset):
            env.reset(seed=seed)
            total, done = 0.0, False
            while not done:
                _, reward, terminated, truncated, _ = env.step(action)
                total, done = total + reward, terminated or truncated
            held.append(total)
        assert scores[name]["eval/reward"] == pytest.approx(np.mean(held))


def test_breakout_continues_its_randomness_from_a_saved_generator():
    """What a checkpoint saves between games (env.unwrapped.np_random) decides the next games' random
    no-op starts, seen in the emulator's frame count after each reset (the screen waits for a serve)."""

    def starts(env, games):
        frames = []
        for _ in range(games):
            env.reset()
            frames.append(env.unwrapped._game.unwrapped.ale.getEpisodeFrameNumber())
        return frames

    cfg = make_cfg("env=atari", "env.max_episode_steps=30")
    original = envs.plugin(cfg.env).make()
    original.reset(seed=3)
    saved = original.unwrapped.np_random.bit_generator.state
    following = starts(original, 6)
    assert len(set(following)) > 1  # the starts do vary
    restored = envs.plugin(cfg.env).make()
    restored.reset(seed=99)  # another game entirely, then the checkpoint's generator
    restored.unwrapped.np_random = np.random.Generator(np.random.PCG64())
    restored.unwrapped.np_random.bit_generator.state = saved
    assert starts(restored, 6) == following


def test_breakout_fire_on_reset_serves_the_ball():
    """Standing still after a served reset loses a life; without the serve nothing happens at all."""

    def steps_to_lose_a_life(fire: bool) -> int | None:
        env = gym.make("daqn/Breakout-v0", fire_on_reset=fire, terminal_on_life_loss=True, max_episode_steps=300)
        env.reset(seed=0)
        for step in range(1, 301):
            _, _, terminated, truncated, info = env.step(0)
            if terminated:
                return step if info["lives"] == 4 else None
            if truncated:
                return None
        return None

    assert steps_to_lose_a_life(fire=False) is None
    assert steps_to_lose_a_life(fire=True) is not None


def test_breakout_life_loss_ends_the_episode_not_the_game():
    """With terminal_on_life_loss each life is an episode of one game: a reset after a lost life goes on
    with the same game (fewer lives, the emulator's frame count running on); after game over it restarts."""
    env = gym.make("daqn/Breakout-v0", fire_on_reset=True, terminal_on_life_loss=True, max_episode_steps=5000)
    ale = env.unwrapped._game.unwrapped.ale
    _, info = env.reset(seed=0)
    lives, frame = [info["lives"]], ale.getEpisodeFrameNumber()
    while True:
        terminated = truncated = False
        while not (terminated or truncated):
            _, _, terminated, truncated, info = env.step(0)  # standing still loses every serve
        assert terminated and not truncated
        assert info["game_over"] == (lives[-1] == 1)  # what a checkpoint waits for
        _, info = env.reset()
        if info["lives"] == 5:
            break
        assert info["lives"] == lives[-1] - 1 and ale.getEpisodeFrameNumber() > frame  # the same game, going on
        lives.append(info["lives"])
        frame = ale.getEpisodeFrameNumber()
    assert lives == [5, 4, 3, 2, 1] and ale.getEpisodeFrameNumber() < frame  # game over: a new game


class PointsGame(gym.Env):
    """Three steps paying `points` each (a brick is 1, 4 or 7 points in Breakout), then game over."""

    observation_space = gym.spaces.Box(0.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)
    points = (1.0, 4.0, 7.0)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(2, np.float32), self.points[self.t - 1], self.t == 3, False, {}


def test_breakout_is_scored_in_bricks_as_the_paper_and_in_game_points_beside_it():
    qnet = torch.nn.Linear(2, 2)
    vector = lambda n: gym.vector.SyncVectorEnv([PointsGame] * n)
    scored = evaluate.GreedyEpisodes(vector, [0, 1], clipped_reward=True)(qnet)
    assert (scored["eval/reward"], scored["eval/score"]) == (3.0, 12.0)  # three bricks, 1 + 4 + 7 points
    plain = evaluate.GreedyEpisodes(vector, [0, 1])(qnet)
    assert plain == {"eval/reward": 12.0, "eval/reward_std": 0.0}  # other envs: their own reward, as before


def test_any_number_of_test_episodes_plays_a_bounded_number_at_a_time_with_the_same_scores():
    plugin = envs.plugin(make_cfg().env)
    torch.manual_seed(0)
    qnet = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2))
    seeds = evaluate.episode_seeds(0, 250, 10_000)
    made = []

    def counted(n):
        made.append(n)
        return plugin.make_vec(n)

    chunked = evaluate.GreedyEpisodes(counted, seeds, chunk=100)
    assert chunked(qnet) == evaluate.GreedyEpisodes(plugin.make_vec, seeds, chunk=250)(qnet)
    assert sorted(made) == [50, 100]  # 100, 100 and 50 episodes: two vector envs, never 250 at once
    chunked(qnet)
    assert sorted(made) == [50, 100]  # kept for the next evaluation


@pytest.mark.integration
def test_random_plays_help_is_its_own():
    helped = subprocess.run([sys.executable, "-m", "daqn.commands.random_play", "--help"], cwd=ROOT, capture_output=True,
                            text=True, timeout=CEILING)  # fmt: skip
    assert helped.returncode == 0 and helped.stdout.startswith(random_play.__doc__.strip().splitlines()[0])
    assert "Sweeps (sweeps=NAME -m)" not in helped.stdout  # not run.py's whole help
