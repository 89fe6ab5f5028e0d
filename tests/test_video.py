"""Watching the agent: which evaluations are filmed, that a film is the evaluation's own episode, its caps,
the RPS strip, a film that cannot be written, and a sweep whose parent shows its methods side by side."""

import logging
import uuid

import gymnasium as gym
import mlflow
import numpy as np
import pytest
import torch
from PIL import Image
from torch import nn

from daqn import envs, validation, video
from daqn.errors import ConfigError
from daqn.evaluate import GreedyEpisodes
from tests.conftest import TINY, make_cfg
from tests.jobs import run_cli


def test_the_default_films_are_the_first_middle_and_last_evaluation():
    assert video.filmed_steps(["first", "middle", "last"], 3000, 250) == {0, 1500, 3000}
    evaluations = video.evaluation_steps(1000, 300)  # the loop's: every 300 and the last
    assert evaluations == [0, 300, 600, 900, 1000]
    assert video.filmed_steps(["middle", 900], 1000, 300) == {evaluations[len(evaluations) // 2], 900}


def test_a_bad_video_setting_is_one_error_naming_what_is_valid():
    cfg = make_cfg("video.at=[first,midle]").video
    with pytest.raises(ConfigError, match=r"video.at holds 'midle'; valid: first, middle, last, or a step .*\(0, 250, 500"):
        video.check_video(cfg, 3000, 250, True, "cartpole", list)
    with pytest.raises(ConfigError, match=r"video.at holds 260"):
        video.check_video(make_cfg("video.at=[260]").video, 3000, 250, True, "cartpole", list)
    with pytest.raises(ConfigError, match=r"video.max_frames"):
        video.check_video(make_cfg("video.max_frames=0").video, 3000, 250, True, "cartpole", list)
    assert envs.filmable() == ["atari", "cartpole", "gym", "minatar", "rps"]  # every shipped env renders its frames
    on = make_cfg("video.record=true").video
    with pytest.raises(
        ConfigError, match=r"env blackbox cannot render its frames; envs that can: atari, cartpole, gym, minatar, rps"
    ):
        video.check_video(on, 3000, 250, False, "blackbox", envs.filmable)


def a_qnet(inputs: int, actions: int, seed: int = 3) -> nn.Module:
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(inputs, 16), nn.ReLU(), nn.Linear(16, actions)).eval()


def test_a_filmed_episode_is_the_first_episode_the_evaluation_scored():
    cfg = make_cfg("env=cartpole", "eval.episodes=3", "video.record=true")
    plugin = envs.plugin(cfg.env)
    qnet = a_qnet(4, 2)
    evaluator = plugin.evaluator(cfg.eval, cfg.seed)
    returns, _ = evaluator.returns(qnet)
    film = plugin.film(cfg.eval, cfg.seed, cfg.video)
    frames = film.play(qnet)
    film.close()
    assert frames[-1].returned == returns[0]  # the same start seed and policy: the same episode
    assert len(frames) == int(returns[0])  # CartPole: one point per step, one frame per step
    shown = video.shrunk(np.zeros((400, 600, 3), np.uint8)).shape  # CartPole's 600x400 picture, as a film keeps it
    assert all(f.picture.shape == shown and f.q.shape == (2,) and f.action == int(f.q.argmax()) for f in frames)


def test_a_film_whose_episode_ended_closes_on_an_episode_over_frame_which_a_side_by_side_film_holds(tmp_path):
    cfg = make_cfg("env=cartpole", "video.record=true")
    plugin = envs.plugin(cfg.env)
    films = []
    for seed in (3, 4):
        film = plugin.film(cfg.eval, cfg.seed, cfg.video)
        played = film.play(a_qnet(4, 2, seed))
        films.append((len(played), film(a_qnet(4, 2, seed), 40, tmp_path / str(seed))))
        film.close()
        assert played[-1].over and not any(f.over for f in played[:-1])  # CartPole ends long before the frame cap
    (short, shorter_film), (long, _) = sorted(films)
    assert short < long  # the two policies' episodes differ in length: one film is held while the other plays on
    with Image.open(shorter_film) as shown:
        assert shown.n_frames == short + 1  # every step's frame, then the closing one
        shown.seek(short - 1)
        last_step = np.asarray(shown.convert("L"), dtype=float)
        shown.seek(short)
        closing = np.asarray(shown.convert("L"), dtype=float)
    assert closing.mean() > last_step.mean()  # faded towards the paper, the words across it
    tiled = video.side_by_side([path for _, path in sorted(films)], ["a", "b"], tmp_path / "tiled", 15, 10_000_000)
    with Image.open(tiled) as both:
        assert both.n_frames == long + 1
        both.seek(both.n_frames - 1)
        held = np.asarray(both.convert("L"), dtype=float)[22:, : closing.shape[1]]  # the shorter one's side, below the labels
    assert np.abs(held[: closing.shape[0]] - closing).mean() < 10  # held on its closing frame (within the GIF's palette)


def test_with_exploration_each_filmed_episode_takes_the_actions_its_evaluation_took():
    cfg = make_cfg("env=cartpole", "eval.episodes=3", "video.record=true")
    plugin = envs.plugin(cfg.env)
    qnet = a_qnet(4, 2)
    seeds = plugin.evaluator(cfg.eval, cfg.seed).seeds
    greedy, _ = GreedyEpisodes(plugin.make_vec, seeds).returns(qnet)
    exploring, _ = GreedyEpisodes(plugin.make_vec, seeds, epsilon=0.5).returns(qnet)
    assert not np.array_equal(exploring, greedy)  # the random actions changed what was scored
    greedy_film = plugin.film(cfg.eval, cfg.seed, cfg.video)
    for seed, scored in zip(seeds, exploring, strict=True):
        film = video.Episode(greedy_film.make, seed, greedy_film.names, cfg.video, epsilon=0.5)
        assert film.play(qnet)[-1].returned == scored  # the same start seed, policy and draws: the same episode
        film.close()


def test_a_gif_keeps_to_its_byte_cap_by_thinning_its_frames(tmp_path):
    rng = np.random.default_rng(0)
    noise = [Image.fromarray(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)) for _ in range(40)]
    whole = video.write_gif(noise, tmp_path / "whole.gif", 15, 10**9)
    capped = video.write_gif(noise, tmp_path / "capped.gif", 15, whole.stat().st_size // 3)
    assert len(video.frames_of(whole)) == 40 and capped.stat().st_size <= whole.stat().st_size // 3
    assert 1 <= len(video.frames_of(capped)) < 40


def test_a_films_frames_read_back_as_the_captioned_pictures_it_was_given(tmp_path):
    cells = np.random.default_rng(2).integers(0, 4, (8, 10, 10))  # a MinAtar-like board: a few colours in cells
    colours = np.array([[0, 0, 0], [200, 40, 40], [40, 200, 40], [250, 250, 90]], np.uint8)
    names = ["left", "right", "fire"]
    pictures = [video.captioned(colours[board], f"step 100  t {t}", np.array([0.1, t, -0.5]), t % 3, names)
                for t, board in enumerate(cells)]  # fmt: skip
    read = video.frames_of(video.write_gif(pictures, tmp_path / "film.gif", 15, 10**9))
    assert len(read) == len(pictures)
    for picture, frame in zip(pictures, read, strict=True):
        error = np.abs(np.asarray(frame, int) - np.asarray(picture, int))
        assert error.mean() < 1 and error.max() <= 32  # the palette's rounding, on the captions' anti-aliased text


def test_the_camera_game_is_filmed_as_a_strip_of_its_last_test_hands(tmp_path):
    from daqn.envs.rps import HANDS, outcome

    rng = np.random.default_rng(1)
    pictures = rng.integers(0, 255, (8, 64, 64, 3), dtype=np.uint8)
    opponents = np.array([0, 1, 2, 0, 1, 2, 0, 1])

    class Photos(nn.Module):  # takes the game's uint8 photos, as its Q-network does
        def forward(self, x):
            return x.flatten(1).float() / 255

    qnet = nn.Sequential(Photos(), a_qnet(64 * 64 * 3, 3))
    strip = video.Strip(pictures, opponents, list(HANDS), outcome)
    path = strip(qnet, 5000, tmp_path)
    tile = video.captioned(pictures[0], "step 5,000", np.zeros(3), 0, list(HANDS), video.STRIP_TILE)
    assert path.name == video.file_name(5000, ".png")
    with Image.open(path) as written:  # 8 hands, 6 to a row: two rows
        assert written.size == (tile.width * video.STRIP_ROW, tile.height * 2)


def default_pictures() -> dict[str, np.ndarray]:
    """What each shipped env's film captions, at its default settings (as a user types `env=NAME`): a frame its film's
    env renders, or, for the camera game, a photo of its image size (the paper's 120 and rps_small's 64)."""
    found = {}
    for name in ("cartpole", "atari", "minatar"):
        cfg = make_cfg(f"env={name}")
        film = envs.plugin(cfg.env).film(cfg.eval, cfg.seed, cfg.video)
        env = film.make()
        env.reset(seed=0)
        found[name] = np.asarray(env.render())
        env.close()
    for preset in ("", "preset=rps_small"):
        size = make_cfg("env=rps", *filter(None, [preset])).env.image_size
        found[f"rps{size}"] = np.random.default_rng(size).integers(0, 255, (size, size, 3), dtype=np.uint8)
    return found


@pytest.fixture(scope="module")
def pictures():
    return default_pictures()


# Q-values a film meets: equal (an untrained head), negative, tiny, large, far apart, and what a diverged network gives
Q_VALUES = {
    "equal": [0.0, 0.0, 0.0, 0.0],
    "negative": [-3.0, -1.5, -2.0, -7.0],
    "tiny": [1e-9, -2e-9, 3e-9, 0.0],
    "large": [2.5e7, -1.2e5, 9.9e6, 3.3e7],
    "non-finite": [np.nan, np.inf, -np.inf, 1.0],
}


def bar_lengths(caption: Image.Image, rows_from: int, actions: int) -> list[int]:
    """Each action's bar length in a caption, read off its pixels (the chosen bar's colour or the others')."""
    pixels = np.asarray(caption)
    lengths = []
    for a in range(actions):
        row = pixels[rows_from + a * 14 + 6]
        coloured = np.all(row == video.CHOSEN, axis=1) | np.all(row == video.OTHER, axis=1)
        lengths.append(int(coloured.sum()))
    return lengths


def test_the_paper_s_120_pixel_photo_leaves_its_caption_room_for_its_bars(pictures):
    """The design card's command died here: a 120-pixel photo in a strip's tile left -14 pixels for a bar."""
    q = np.array([0.3, -0.2, 0.9])
    tile = video.captioned(pictures["rps120"], "step 5,000  scissors vs rock: loss", q, 2, ["rock", "paper", "scissors"],
                           video.STRIP_TILE)  # fmt: skip
    assert tile.width >= video.MIN_CAPTION_WIDTH
    lengths = bar_lengths(tile, tile.height - 14 * 3, 3)
    assert lengths[1] < lengths[0] < lengths[2] and lengths[1] > 0  # ordered as the values, the lowest still shown


@pytest.mark.parametrize("values", Q_VALUES)
@pytest.mark.parametrize("width", [video.WIDTH, video.STRIP_TILE], ids=["episode", "strip"])
def test_every_shipped_env_s_default_picture_is_captioned_whatever_its_q_values(pictures, values, width):
    names = ["NOOP", "FIRE", "RIGHT", "LEFTFIRE-and-more"]
    q = np.array(Q_VALUES[values])
    line = f"step 1,250,000  t 27000  return {q[0]:g}  {names[int(np.nanargmax(q))]}"
    for name, picture in pictures.items():
        caption = video.captioned(picture, line, q, int(np.nanargmax(q)), names, width)
        shown = video.scaled(picture, width)
        assert caption.width >= max(shown.shape[1], video.MIN_CAPTION_WIDTH), name
        left = (caption.width - shown.shape[1]) // 2
        assert np.array_equal(np.asarray(caption)[: shown.shape[0], left : left + shown.shape[1]], shown), name
        lengths = bar_lengths(caption, caption.height - 14 * len(q), len(q))
        room = caption.width - 8 - video.LABEL_WIDTH - video.VALUE_WIDTH
        assert all(0 < n <= room for n in lengths), (name, lengths)
        finite = np.isfinite(q)
        if np.ptp(q[finite]) > 0:  # the highest finite value has the longest bar, the lowest the shortest
            assert lengths[int(np.argmax(np.where(finite, q, -np.inf)))] == max(lengths), name
            assert lengths[int(np.argmin(np.where(finite, q, np.inf)))] == min(lengths), name


def test_a_caption_too_long_for_its_picture_wraps_between_its_parts():
    font = video._font(12)
    line = "step 200,000  scissors vs scissors: draw  return 1"
    lines = video.wrapped(line, video.STRIP_TILE - 8, font)
    assert "  ".join(lines) == line and len(lines) > 1
    assert all(font.getlength(part) <= video.STRIP_TILE - 8 for part in lines)
    one = video.captioned(np.zeros((64, 64, 3), np.uint8), "step 1", np.zeros(3), 0, ["a", "b", "c"], video.STRIP_TILE)
    wrapped = video.captioned(np.zeros((64, 64, 3), np.uint8), line, np.zeros(3), 0, ["a", "b", "c"], video.STRIP_TILE)
    assert wrapped.width == one.width and wrapped.height == one.height + 16 * (len(lines) - 1)


@pytest.mark.parametrize("size", ["rps120", "rps64"])
def test_each_film_kind_is_written_at_every_default_picture_size(pictures, size, tmp_path):
    """The RPS strip at the paper's and rps_small's image sizes, an episode's GIF of each env's frames, and the sweep
    parent's side-by-side tile of both kinds: every one written and read back whole."""
    from daqn.envs.rps import HANDS, outcome

    photos = np.stack([pictures[size]] * 8)

    class Values(nn.Module):  # a Q-network of the game's uint8 photos: the values differ per photo
        def __init__(self):
            super().__init__()
            self.scale = nn.Parameter(torch.tensor([1.0, -2.0, 0.5]))

        def forward(self, x):
            return x.flatten(1).float().mean(1, keepdim=True) * self.scale

    strip = video.Strip(photos, np.arange(8) % 3, list(HANDS), outcome)(Values(), 5000, tmp_path / "strip")
    with Image.open(strip) as written:
        rows = -(-8 // video.STRIP_ROW)
        assert written.width >= video.STRIP_ROW * video.MIN_CAPTION_WIDTH and written.height > rows * photos.shape[1]
    gifs = []
    for name in ("cartpole", "atari", "minatar"):
        frames = [video.captioned(pictures[name], f"step 0  t {t}  return {t}", np.array([t, -t, 0.5]), t % 3,
                                  ["a", "b", "c"]) for t in range(3)]  # fmt: skip
        gifs.append(video.write_gif(frames, tmp_path / f"{name}.gif", 15, 10**9))
        assert len(video.frames_of(gifs[-1])) == 3
    moving = video.side_by_side(gifs, ["cartpole", "atari", "minatar"], tmp_path / "moving", 15, 10**9)
    still = video.side_by_side([strip, strip], ["dqn", "daqn-background"], tmp_path / "still", 15, 10**9)
    assert len(video.frames_of(moving)) == 3 and len(video.frames_of(still)) == 1
    with Image.open(still) as tiled, Image.open(strip) as one:
        assert tiled.width == one.width and tiled.height > 2 * one.height


class BrokenRender(gym.Env):
    """Says it renders frames, and fails when asked (a third-party env's bug)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012  (gymnasium's convention)
    observation_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, render_mode=None, gives=None):
        self.render_mode, self.gives = render_mode, gives

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(4, np.float32), {}

    def step(self, action):
        return np.zeros(4, np.float32), 1.0, True, False, {}

    def render(self):
        if self.gives is None:
            raise RuntimeError("no display surface")
        return self.gives


gym.register("daqn-test/BrokenRender-v0", entry_point=BrokenRender, max_episode_steps=10)


@pytest.mark.parametrize("gives", [None, "grey"], ids=["raises", "no-picture"])
def test_an_env_whose_render_fails_is_refused_in_one_line_before_any_run_opens(gives, monkeypatch, store):
    from daqn import pipeline

    if gives == "grey":
        monkeypatch.setattr(BrokenRender, "__init__", lambda self, render_mode=None: setattr(self, "gives", np.zeros((8, 8))))
    experiment = f"test-render-{uuid.uuid4().hex[:8]}"
    cfg = make_cfg(*TINY, "pretrain=none", "env.plugin=daqn.envs.plugin.EnvPlugin", "env.id=daqn-test/BrokenRender-v0",
                   "video.record=true", f"tracking.uri={store}", f"tracking.experiment={experiment}")  # fmt: skip
    expected = r"fails to render a frame \(RuntimeError: no display surface\)" if gives is None else r"not an RGB picture"
    with pytest.raises(ConfigError, match=rf"video.record=true but env daqn-test/BrokenRender-v0.*{expected}"):
        validation.validate(cfg)
    with pytest.raises(ConfigError):
        pipeline.run_job(cfg)
    client = mlflow.MlflowClient(store)
    found = client.get_experiment_by_name(experiment)
    assert found is None or client.search_runs([found.experiment_id]) == []  # no run was opened


class Scores:
    """An evaluator that scores 1 whatever it is shown: what a film wraps, in the tests of its failures."""

    def __call__(self, qnet):
        return {"eval/reward": 1.0}

    def close(self):
        pass


def test_a_film_that_fails_in_any_way_warns_once_and_the_run_goes_on_without_films(tmp_path, caplog):
    tried, logged, step = [], [], {"now": 0}

    def film(qnet, at, out):
        tried.append(at)
        if at == 40:
            raise ValueError("x1 must be greater than or equal to x0")
        return out / video.file_name(at)

    film.close = lambda: None  # type: ignore[attr-defined]
    filmed = video.Filmed(Scores(), film, {0, 40, 60}, lambda: step["now"], tmp_path, logged.append)
    with caplog.at_level(logging.WARNING):
        for step["now"] in (0, 20, 40, 60):
            assert filmed(None) == {"eval/reward": 1.0}
    assert tried == [0, 40] and [p.name for p in logged] == [video.file_name(0)]  # no film tried after the failure
    (warning,) = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert "no video of step 40 (ValueError: x1 must be" in warning and "without videos" in warning


def test_a_film_that_cannot_be_written_warns_once_and_the_evaluation_goes_on(tmp_path, caplog):
    written, logged, step = [], [], {"now": 0}

    def film(qnet, at, out):
        if at == 40:
            raise OSError(28, "No space left on device")
        written.append(at)
        return out / video.file_name(at)

    film.close = lambda: None  # type: ignore[attr-defined]
    filmed = video.Filmed(Scores(), film, {0, 40, 60}, lambda: step["now"], tmp_path, logged.append)
    with caplog.at_level(logging.WARNING):
        for step["now"] in (0, 20, 40, 60, 40):
            assert filmed(None) == {"eval/reward": 1.0}
    assert written == [0] and [p.name for p in logged] == [video.file_name(0)]  # none tried after the full disk
    assert sum("No space left on device" in r.getMessage() for r in caplog.records) == 1


@pytest.mark.integration
def test_a_sweeps_runs_film_their_evaluations_and_its_parent_shows_the_methods_side_by_side(store, tmp_path):
    experiment = f"test-video-{uuid.uuid4().hex[:8]}"
    out = run_cli("-m", "pretrain=none,all", "seed=0", *TINY, "video.record=true", f"tracking.uri={store}",
                  f"tracking.experiment={experiment}", f"hydra.sweep.dir={tmp_path}")  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    client = mlflow.MlflowClient(store)
    found = client.search_runs([client.get_experiment_by_name(experiment).experiment_id])
    (parent,) = [r for r in found if r.data.tags.get("stage") == "sweep"]
    for run in (r for r in found if r.data.tags.get("stage") == "dqn"):
        assert sorted(a.path for a in client.list_artifacts(run.info.run_id, video.FOLDER)) == [
            f"{video.FOLDER}/{video.file_name(step)}" for step in sorted(video.filmed_steps(["first", "middle", "last"], 40, 20))
        ]
    tiled = [a.path for a in client.list_artifacts(parent.info.run_id, video.FOLDER)]
    assert tiled == [f"{video.FOLDER}/side_by_side-seed0.gif"], parent.data.tags.get("report_error")
    with Image.open(client.download_artifacts(parent.info.run_id, tiled[0], str(tmp_path / "got"))) as shown:
        assert shown.n_frames > 1
    description = client.get_run(parent.info.run_id).data.tags["mlflow.note.content"]
    assert "**Watch them**" in description and "dqn, daqn-all side by side" in description
    assert description.index("Watch them") < description.index("A sweep on")  # with the verdict, above what was swept
