import os
import re
import threading
import time

import cv2
import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from omegaconf import OmegaConf

from daqn import envs
from daqn.corpora import Corpus
from daqn.data import imageset, mnist, synthetic
from daqn.data.classes import HANDS
from daqn.data.contact_sheet import contact_sheet
from daqn.envs.rps import WinRatio, outcome
from daqn.errors import ConfigError
from tests.conftest import make_cfg

SMALL = ["env=rps", "env.image_size=36", "env.images.count=80", "env.images.workers=1"]


def rps_cfg(tmp_path, *overrides):
    return make_cfg(*SMALL, f"env.images.cache={tmp_path / 'cache'}", *overrides)


def test_outcome_table():
    rock, paper, scissors = 0, 1, 2
    opponent = np.array([rock, rock, rock, paper, paper, paper, scissors, scissors, scissors])
    chosen = np.array([rock, paper, scissors] * 3)
    assert outcome(opponent, chosen).tolist() == [0, 1, -1, -1, 0, 1, 1, -1, 0]


def test_generated_set_is_deterministic_balanced_and_independent_of_workers():
    a, labels = synthetic.generate(24, 40, seed=3, workers=1)
    b, _ = synthetic.generate(24, 40, seed=3, workers=2)
    c, _ = synthetic.generate(24, 40, seed=4, workers=1)
    assert a.shape == (24, 40, 40, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.bincount(labels).tolist() == [6, 6, 6, 6]


def entries(folder):
    return [p for p in folder.iterdir() if p.suffix != ".lock"]


def test_two_jobs_that_need_one_image_set_build_it_once_the_second_waiting(tmp_path):
    from daqn.data import cache

    built, started = [], threading.Event()

    def build():
        started.set()
        built.append(1)
        time.sleep(0.5)  # the other job asks meanwhile
        return {"images": np.zeros((2, 3), np.uint8)}

    key = {"source": "test", "n": 2}
    first = threading.Thread(target=cache.cached_arrays, args=(tmp_path, key, build))
    first.start()
    started.wait()
    second = cache.cached_arrays(tmp_path, key, build)
    first.join()
    assert len(built) == 1 and second["images"].shape == (2, 3)


def test_generated_set_is_cached_and_split_stratified(tmp_path):
    cfg = rps_cfg(tmp_path)
    first = imageset.load(cfg.env.images, 36)
    assert len(entries(tmp_path / "cache")) == 1
    again = imageset.load(cfg.env.images, 36)
    np.testing.assert_array_equal(first.images, again.images)
    assert set(first.train).isdisjoint(first.test) and len(first.train) + len(first.test) == 80
    assert np.bincount(first.labels[first.test]).tolist() == [2, 2, 2, 2]  # 10% of 20 per class


def test_a_damaged_image_cache_entry_is_detected_by_its_digest_and_rebuilt(tmp_path, caplog):
    cfg = rps_cfg(tmp_path)
    first = np.array(imageset.load(cfg.env.images, 36).images)
    (entry,) = entries(tmp_path / "cache")
    images = entry / "images.npy"
    images.write_bytes(images.read_bytes()[: images.stat().st_size // 2])  # cut short, as a full disk leaves it
    rebuilt = imageset.load(cfg.env.images, 36)
    np.testing.assert_array_equal(rebuilt.images, first)
    assert "is damaged" in caplog.text and any(p.name.startswith(f"{entry.name}.damaged-") for p in entry.parent.iterdir())


def test_an_image_cache_entry_holding_a_pickled_object_is_set_aside_never_loaded_and_rebuilt(tmp_path, caplog):
    import json

    from daqn.data import cache
    from daqn.paths import file_sha256

    cfg = rps_cfg(tmp_path)
    first = imageset.load(cfg.env.images, 36)
    (entry,) = entries(tmp_path / "cache")
    labels = entry / "labels.npy"
    np.save(labels, np.array([print, *range(79)], dtype=object), allow_pickle=True)  # a planted object: a callable
    digests = json.loads((entry / cache.DIGESTS).read_text())
    (entry / cache.DIGESTS).write_text(json.dumps(digests | {labels.name: file_sha256(labels)}))  # its digest matches
    rebuilt = imageset.load(cfg.env.images, 36)
    np.testing.assert_array_equal(rebuilt.labels, first.labels)
    assert "its files are not plain arrays: Object arrays cannot be loaded when allow_pickle=False" in caplog.text
    assert any(p.name.startswith(f"{entry.name}.damaged-") for p in entry.parent.iterdir())


def test_rps_env_passes_checker_and_pays_by_the_rules(tmp_path):
    env = envs.plugin(rps_cfg(tmp_path).env).make()
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs.shape == (36, 36, 3) and obs.dtype == np.uint8
    beating = (info["opponent"] + 1) % 3
    _, reward, terminated, truncated, _ = env.step(beating)
    assert (reward, terminated, truncated) == (1.0, True, False)
    hand_labels = env.unwrapped.labels
    assert set(np.unique(hand_labels)) <= {0, 1, 2}  # background images are never opponents


def test_opponents_come_from_the_training_split_only(tmp_path):
    cfg = rps_cfg(tmp_path)
    image_set = imageset.for_env(cfg.env)
    env = envs.plugin(cfg.env).make()
    train_hands = image_set.train[image_set.labels[image_set.train] < 3]
    np.testing.assert_array_equal(env.unwrapped.images, image_set.images[train_hands])


def test_stable_baselines3_dqn_learns_the_game_unmodified(tmp_path):
    """Our env is a plain gymnasium env: another library's DQN learns it well past chance (1/3 wins)."""
    from stable_baselines3 import DQN

    env = envs.plugin(rps_cfg(tmp_path).env).make()
    model = DQN(
        "CnnPolicy",
        env,
        learning_starts=100,
        buffer_size=2000,
        batch_size=32,
        train_freq=1,
        learning_rate=1e-3,
        exploration_fraction=0.3,
        exploration_final_eps=0.05,
        target_update_interval=100,
        policy_kwargs={"features_extractor_kwargs": {"features_dim": 32}},
        seed=0,
        device="cpu",
    )
    model.learn(total_timesteps=1500)
    game = env.unwrapped
    chosen, _ = model.predict(np.stack([game.images[k] for k in range(len(game.images))]), deterministic=True)
    assert (outcome(game.labels, chosen) == 1).mean() > 0.6


class Always(torch.nn.Module):
    def __init__(self, hand):
        super().__init__()
        self.hand, self.w = hand, torch.nn.Parameter(torch.zeros(1))

    def forward(self, obs):
        q = torch.zeros(len(obs), 3)
        q[:, self.hand] = 1.0
        return q


def test_win_ratio_and_confusion_of_a_constant_policy(tmp_path):
    cfg = rps_cfg(tmp_path)
    evaluator = WinRatio(imageset.for_env(cfg.env).split("test", HANDS), trials=300, seed=0)
    metrics = evaluator(Always(1))  # paper beats rock, draws paper, loses to scissors
    opponents = evaluator.opponents
    assert metrics["eval/win_ratio"] == pytest.approx(np.mean(opponents == 0))
    assert metrics["eval/draw_ratio"] == pytest.approx(np.mean(opponents == 1))
    confusion = evaluator.confusion(Always(1))
    assert confusion[:, 1].tolist() == np.bincount(opponents, minlength=3).tolist() and confusion.sum() == 300


def test_evaluation_plays_held_out_hands_only(tmp_path):
    cfg = rps_cfg(tmp_path)
    image_set = imageset.for_env(cfg.env)
    evaluator = envs.plugin(cfg.env).evaluator(cfg.eval, cfg.seed)
    flat = lambda images: {np.asarray(image).tobytes() for image in images}
    test_hands, test_labels = image_set.split("test", HANDS)
    assert flat(evaluator.images) <= flat(test_hands)  # every evaluated image is a held-out hand …
    assert flat(evaluator.images).isdisjoint(flat(image_set.split("train")[0]))  # … and none is a training image
    by_image = {np.asarray(image).tobytes(): label for image, label in zip(test_hands, test_labels, strict=True)}
    assert [by_image[np.asarray(evaluator.images[i]).tobytes()] for i in evaluator.inverse] == evaluator.opponents.tolist()


@pytest.mark.parametrize("corpus, classes", [("all", {0, 1, 2, 3}), ("background", {3})])
def test_image_corpora_use_training_images_of_their_classes_only(tmp_path, corpus, classes):
    cfg = rps_cfg(tmp_path, f"pretrain={corpus}", "pretrain.samples=1000")
    image_set = imageset.for_env(cfg.env)
    corpus_images = Corpus.of(cfg.pretrain).observations(envs.plugin(cfg.env), seed=0)
    train_of_classes = image_set.train[np.isin(image_set.labels[image_set.train], list(classes))]
    assert len(corpus_images) == len(train_of_classes)
    np.testing.assert_array_equal(corpus_images, image_set.images[train_of_classes])
    capped = Corpus.of(OmegaConf.merge(cfg.pretrain, {"samples": 5})).observations(envs.plugin(cfg.env), seed=0)
    assert len(capped) == 5


def test_mnist_corpus_is_resized_rgb_from_the_bundled_file(tmp_path):
    cfg = rps_cfg(tmp_path, "pretrain=mnist", "pretrain.samples=16")
    digits = Corpus.of(cfg.pretrain).observations(envs.plugin(cfg.env), seed=0)
    assert digits.shape == (16, 36, 36, 3) and digits.dtype == np.uint8
    np.testing.assert_array_equal(digits[..., 0], digits[..., 2])
    assert digits.max() > 200 and digits.min() == 0
    with pytest.raises(ConfigError, match="make setup"):
        mnist.load_digits(tmp_path / "missing.pkl.gz")


def write_photo(path, color, size=(50, 70)):
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((*size, 3), color, np.uint8))


def test_user_folder_with_any_format_and_size_is_loaded_and_split(tmp_path):
    root = tmp_path / "photos"
    for c, name in enumerate(["rock", "paper", "scissors"]):
        for k in range(10):
            write_photo(root / name / f"{k}.{'png' if k % 2 else 'jpg'}", (40 * c, 80, 200), size=(50 + k, 70))
    cfg = make_cfg(*SMALL, f"env.images.path={root}", f"env.images.cache={tmp_path / 'cache'}")
    image_set = imageset.load(cfg.env.images, 36)
    assert image_set.images.shape == (30, 36, 36, 3)
    assert np.bincount(image_set.labels[image_set.test]).tolist() == [1, 1, 1]
    first_rock = image_set.images[image_set.labels == 0][0, 0, 0].astype(int)  # written as BGR, stored RGB
    assert np.abs(first_rock - [200, 80, 0]).max() <= 2  # JPEG may round


def test_user_folder_explicit_train_test_split(tmp_path):
    root = tmp_path / "photos"
    for part, n in (("train", 4), ("test", 2)):
        for name in ("rock", "paper", "scissors", "background"):
            for k in range(n):
                write_photo(root / part / name / f"{k}.png", (10, 20, 30))
    cfg = make_cfg(*SMALL, f"env.images.path={root}", f"env.images.cache={tmp_path / 'cache'}")
    image_set = imageset.load(cfg.env.images, 36)
    assert (len(image_set.train), len(image_set.test)) == (16, 8)


@pytest.mark.parametrize(
    "breakage, message",
    [
        ("missing_class", "lacks class sub-folder.*scissors"),
        ("empty_class", "paper' holds no images"),
        ("bad_file", "could not be read: .*broken.jpg"),
        ("no_folder", "does not exist"),
    ],
)
def test_bad_user_folders_get_clear_errors(tmp_path, breakage, message):
    root = tmp_path / "photos"
    for name in ("rock", "paper", "scissors"):
        write_photo(root / name / "a.png", (1, 2, 3))
    if breakage == "missing_class":
        for f in (root / "scissors").iterdir():
            f.unlink()
        (root / "scissors").rmdir()
    elif breakage == "empty_class":
        (root / "paper" / "a.png").unlink()
    elif breakage == "bad_file":
        (root / "rock" / "broken.jpg").write_bytes(b"not an image")
    else:
        root = tmp_path / "nowhere"
    cfg = make_cfg(*SMALL, f"env.images.path={root}", f"env.images.cache={tmp_path / 'cache'}")
    with pytest.raises(ConfigError, match=message):
        imageset.load(cfg.env.images, 36)


def test_contact_sheet_has_a_row_per_class(tmp_path):
    sheet = contact_sheet(imageset.load(rps_cfg(tmp_path).env.images, 36), per_class=4)
    assert sheet.shape == (4 * 36, 90 + 4 * 36, 3)


def test_rps_registered_with_gymnasium():
    assert "daqn/RockPaperScissors-v0" in gym.registry


def test_photos_a_folder_does_not_read_are_named_and_counts_are_logged(tmp_path, caplog):
    root = tmp_path / "photos"
    for name in ("rock", "paper", "scissors"):
        for k in range(3):
            write_photo(root / name / f"{k}.png", (1, 2, 3))
    write_photo(root / "rock" / "nested" / "deep.png", (1, 2, 3))  # a sub-folder inside a class
    (root / "paper" / "moving.gif").write_bytes(b"GIF89a")  # a format OpenCV does not read
    write_photo(root / "lizard" / "0.png", (1, 2, 3))  # not a class of the game
    (root / "notes.txt").write_text("taken at noon")
    cfg = make_cfg(*SMALL, f"env.images.path={root}", f"env.images.cache={tmp_path / 'cache'}")
    with caplog.at_level("INFO", logger="daqn.data"):
        image_set = imageset.load(cfg.env.images, 36)
    assert len(image_set.labels) == 9
    logged = caplog.text
    assert "4 file(s) or folder(s) in" in logged and "not read" in logged
    for skipped in ("rock/nested", "paper/moving.gif", "lizard", "notes.txt"):
        assert skipped in logged
    assert "rock: 2 train, 1 test" in logged and "background: 0 train, 0 test" in logged
    assert image_set.counts() == {"rock": (2, 1), "paper": (2, 1), "scissors": (2, 1), "background": (0, 0)}


def test_a_changed_photo_folder_is_another_run_and_the_same_folder_the_same_one(tmp_path):
    from daqn import resume

    root = tmp_path / "photos"
    for c, name in enumerate(["rock", "paper", "scissors", "background"]):
        for k in range(4):
            write_photo(root / name / f"{k}.png", (40 * c, 80, 200))
    cfg = make_cfg(*SMALL, f"env.images.path={root}", f"env.images.cache={tmp_path / 'cache'}", "pretrain=background")
    plugin = envs.plugin(cfg.env)

    def keys():
        data = resume.data_fingerprint(plugin, Corpus.of(cfg.pretrain))
        return resume.run_key(cfg, data), resume.protocol_key(cfg, data)

    before = keys()
    assert keys() == before  # found again by the same command: resume and "already finished" still work
    for k in range(8):
        write_photo(root / "background" / f"new{k}.png", (9, 9, 9))
    run_key, protocol = keys()
    assert run_key != before[0] and protocol != before[1]  # the env's own images changed: another protocol too
    # the method's choices are not the protocol: dqn and daqn-background of one folder are compared
    dqn = make_cfg(*SMALL, f"env.images.path={root}", f"env.images.cache={tmp_path / 'cache'}", "pretrain=none", "seed=4")
    assert resume.protocol_key(dqn, resume.data_fingerprint(plugin, Corpus.of(dqn.pretrain))) == protocol
    assert resume.run_key(dqn, resume.data_fingerprint(plugin, Corpus.of(dqn.pretrain))) != run_key


@pytest.mark.parametrize("plant, message", [
    (lambda p: os.mkfifo(p), "is not a regular file"),  # reading it would wait forever
    (lambda p: p.symlink_to(p.name), "cannot be read (Too many levels of symbolic links)"),
])  # fmt: skip
def test_a_photo_folder_with_a_fifo_or_a_looping_link_is_refused_in_one_line(tmp_path, plant, message):
    root = tmp_path / "photos"
    for c, name in enumerate(["rock", "paper", "scissors"]):
        for k in range(4):
            write_photo(root / name / f"{k}.png", (40 * c, 80, 200))
    plant(root / "paper" / "odd.png")
    cfg = make_cfg(*SMALL, f"env.images.path={root}", f"env.images.cache={tmp_path / 'cache'}")
    with pytest.raises(ConfigError, match=rf"^'{root / 'paper' / 'odd.png'}' {re.escape(message)}"):
        envs.plugin(cfg.env).check_settings(cfg.eval)


def test_a_file_name_with_a_newline_is_shown_escaped_and_cannot_forge_a_log_line(tmp_path):
    root = tmp_path / "photos"
    for c, name in enumerate(["rock", "paper", "scissors"]):
        write_photo(root / name / "a.png", (40 * c, 80, 200))
    (root / "rock" / "x\n[2026-12-24 12:00:00,000][daqn][ERROR] - forged.jpg").write_bytes(b"not an image")
    cfg = make_cfg(*SMALL, f"env.images.path={root}", f"env.images.cache={tmp_path / 'cache'}")
    with pytest.raises(ConfigError) as refused:
        imageset.load(cfg.env.images, 36)
    said = str(refused.value)
    assert "\n" not in said and "x\\n[2026-12-24 12:00:00,000][daqn][ERROR] - forged.jpg" in said


def test_one_photo_per_class_is_refused_at_validation_before_any_run_opens(tmp_path):
    root = tmp_path / "photos"
    for c, name in enumerate(["rock", "paper", "scissors"]):
        write_photo(root / name / "a.png", (40 * c, 80, 200))
    cfg = make_cfg(*SMALL, f"env.images.path={root}", f"env.images.cache={tmp_path / 'cache'}")
    with pytest.raises(ConfigError, match=r"its test split holds no hand images \(rock: 1 train, 0 test, paper: 1 train"):
        envs.plugin(cfg.env).check_settings(cfg.eval)  # the config check (validation.validate), which runs before a run opens


def test_a_photo_set_without_test_hands_is_refused_before_any_run(tmp_path):
    root = tmp_path / "photos"
    for name in ["rock", "paper", "scissors"]:
        for k in range(3):
            write_photo(root / "train" / name / f"{k}.png", (10 * k, 80, 200))
    for name in ["rock", "paper"]:
        write_photo(root / "test" / name / "0.png", (5, 80, 200))
    cfg = make_cfg(*SMALL, f"env.images.path={root}", f"env.images.cache={tmp_path / 'cache'}")
    with pytest.raises(ConfigError, match=r"photos/test' lacks class sub-folder\(s\) scissors"):  # at validation, not in a run
        envs.plugin(cfg.env).check_settings(cfg.eval)
