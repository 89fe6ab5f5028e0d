"""The rock-paper-scissors camera game: see the opponent's hand, pick yours.

One step per episode. The observation is a uint8 RGB image of the opponent's hand; the
action is the agent's hand (0 rock, 1 paper, 2 scissors); the reward is +1 for a win, 0 for
a draw, -1 for a loss. Its plug-in pretrains on the game's images (all, or background only)
or on MNIST, and tests by the greedy win ratio on held-out hand images.
"""

import json
from pathlib import Path
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np
from omegaconf import DictConfig
from torch import nn

from daqn.data import datasets, imageset, photos, synthetic
from daqn.data.classes import CLASSES, HANDS
from daqn.data.contact_sheet import contact_sheet, save_png
from daqn.data.subset import subset
from daqn.envs.plugin import EnvPlugin
from daqn.errors import ConfigError, positive_int
from daqn.policy.files import greedy_actions

if TYPE_CHECKING:
    from daqn.video import Strip


def outcome(opponent: np.ndarray | int, chosen: np.ndarray | int) -> np.ndarray:
    """+1 win / 0 draw / -1 loss, elementwise (works on scalars and arrays)."""
    opponent, chosen = np.asarray(opponent), np.asarray(chosen)
    wins = chosen == (opponent + 1) % 3
    return np.where(wins, 1, np.where(chosen == opponent, 0, -1))


class RockPaperScissorsEnv(gym.Env):
    """With no arguments, the game at the paper's 120x120 on the embedded image set, opponents drawn
    from its training split. `size`, `photos` (a folder of your photos, as `env.images.path` reads)
    and `split` ("train" or "test") choose another; `hands` = (images, labels) already loaded
    (DAQN's pipeline passes its image set's) replaces all three."""

    metadata = {"render_modes": ["rgb_array"]}  # noqa: RUF012  (gymnasium declares it per instance)

    def __init__(
        self,
        size: int = 120,
        photos: str | None = None,
        split: str = "train",
        hands: tuple[np.ndarray | synthetic.Rendered, np.ndarray] | None = None,
        render_mode: str | None = None,
    ):
        images, labels = hands if hands is not None else imageset.hands(size, photos, split)
        if len(images) == 0:
            raise ValueError("the game needs at least one hand image")
        if not np.isin(labels, range(len(HANDS))).all():
            raise ValueError("opponent images must be hands (labels 0 rock, 1 paper, 2 scissors); background excluded")
        self.images, self.labels = images, np.asarray(labels)
        self.observation_space = gym.spaces.Box(0, 255, tuple(images.shape[1:]), np.uint8)
        self.action_space = gym.spaces.Discrete(len(HANDS))
        self.render_mode = render_mode
        self._current = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._current = int(self.np_random.integers(len(self.images)))
        return np.array(self.images[self._current]), {"opponent": int(self.labels[self._current])}

    def step(self, action):
        opponent = int(self.labels[self._current])
        reward = float(outcome(opponent, int(action)))
        # The round is over; the next observation is the same image (the episode ends here).
        return np.array(self.images[self._current]), reward, True, False, {"opponent": opponent}

    def render(self):
        return np.asarray(self.images[self._current])


class WinRatio:
    """Greedy win ratio over `trials` rounds whose opponents are the given (held-out) hand images.

    The trials (which image, in which order) are fixed by `seed`, so every evaluation of every
    method of one training seed plays the same rounds.
    """

    def __init__(self, hands: tuple[np.ndarray, np.ndarray], trials: int, seed: int):
        images, labels = hands
        if len(images) == 0:
            raise ConfigError("the test split holds no hand images to evaluate on")
        pick = np.random.default_rng(seed).integers(len(images), size=trials)
        self.unique, self.inverse = np.unique(pick, return_inverse=True)  # each image is classified once
        self.images, self.opponents = images[self.unique], labels[pick]

    def _chosen(self, qnet: nn.Module) -> np.ndarray:
        return greedy_actions(qnet, self.images)[self.inverse]

    def __call__(self, qnet: nn.Module) -> dict[str, float]:
        result = outcome(self.opponents, self._chosen(qnet))
        return {
            "eval/win_ratio": float((result == 1).mean()),
            "eval/draw_ratio": float((result == 0).mean()),
            "eval/reward": float(result.mean()),
        }

    def confusion(self, qnet: nn.Module) -> np.ndarray:
        """Counts of (opponent's hand, chosen hand) over the trials."""
        counts = np.zeros((3, 3), dtype=np.int64)
        np.add.at(counts, (self.opponents, self._chosen(qnet)), 1)
        return counts

    def artifacts(self, qnet: nn.Module, out: Path) -> list[Path]:
        path = out / "confusion.csv"
        rows = [",".join(["opponent\\chosen", *HANDS])]
        rows += [",".join([h, *map(str, row)]) for h, row in zip(HANDS, self.confusion(qnet), strict=True)]
        path.write_text("\n".join(rows) + "\n")
        return [path]

    def close(self) -> None:
        pass


# The image classes each of the game's own corpora (env.corpora, besides mnist) pretrains on.
PRETRAIN_CLASSES = {"all": CLASSES, "background": ("background",)}


class RockPaperScissors(EnvPlugin):
    protocol_id = "daqn/RockPaperScissors-v0"
    lockstep = False  # its convolutions batched by vmap cost more than separate ones (benchmarks.speed --only seeds)

    def image_set(self) -> imageset.ImageSet:
        return imageset.for_env(self.env)

    def gym_kwargs(self) -> dict:
        # Opponents show hands from the training split only; background images are not opponents.
        return {"hands": self.image_set().split("train", HANDS)}

    def check_settings(self, evaluation: DictConfig) -> None:
        super().check_settings(evaluation)
        positive_int(self.env.image_size, "env.image_size")
        if self.env.images.path:  # a user's folder is read (and refused, if it must be) before any run exists
            image_set = self.image_set()
            for part in ("train", "test"):  # opponents show training hands; the test plays on the test hands
                if len(image_set.split(part, HANDS)[0]) == 0:
                    counts = ", ".join(f"{c}: {n} train, {m} test" for c, (n, m) in image_set.counts().items())
                    raise ConfigError(
                        f"env.images.path={self.env.images.path}: its {part} split holds no hand images ({counts}); give "
                        f"each class more photos (a tenth of them are held out for the test, env.images.test_fraction) or "
                        "train/ and test/ folders of your own"
                    )

    def check_evaluation(self, evaluation: DictConfig) -> None:
        positive_int(evaluation.trials, "eval.trials")

    def observations(self, corpus: str, samples: int, seed: int) -> np.ndarray:
        """Training images of every class (`all`) or of the background (`background`); test images
        never reach pretraining."""
        classes = PRETRAIN_CLASSES[corpus]
        images, _ = self.image_set().split("train", classes)
        if len(images) == 0:
            raise ConfigError(f"pretrain={corpus}: the image set has no training images of {', '.join(classes)}")
        return subset(images, samples, seed)

    def observations_stride(self, corpus: str) -> int | None:
        return None  # photographs, in no time order

    def observations_source(self, corpus: str) -> str:
        classes = PRETRAIN_CLASSES[corpus]
        shown = "every class" if set(classes) == set(CLASSES) else ", ".join(classes)
        return f"{self.image_set().source}: training split, {shown}"

    def env_fingerprint(self) -> dict:
        """The photo folder's files, or the image generator's version."""
        if self.env.images.path:
            folder = Path(self.env.images.path).expanduser().resolve()
            return {"photos": photos.fingerprint(folder) if folder.is_dir() else []}
        return {"generator_version": synthetic.VERSION}

    def action_names(self, env: gym.Env) -> list[str]:
        return list(HANDS)

    def data_sets(self) -> list[datasets.Record]:
        image_set = self.image_set()
        counts = {c: {"train": n, "test": m} for c, (n, m) in image_set.counts().items()}
        shape = list(image_set.images.shape[1:])
        return [datasets.Record("rps-images", image_set.digest, image_set.source, {"counts": counts, "shape": shape})]

    def reconstruction_inputs(self, corpus: np.ndarray) -> np.ndarray:
        """Two held-out test images of each class (the auto-encoder never saw them)."""
        image_set = self.image_set()
        picked = [image_set.test[image_set.labels[image_set.test] == c][:2] for c in range(len(CLASSES))]
        return np.asarray(image_set.images[np.concatenate(picked)])

    def evaluator(self, evaluation: DictConfig, seed: int) -> WinRatio:
        return WinRatio(self.image_set().split("test", HANDS), evaluation.trials, evaluation.seed_offset + seed)

    def check_film(self) -> None:
        """Nothing to render: the strip shows the test photos themselves (and making the env here would build the
        image set before the config check ends)."""

    def film(self, evaluation: DictConfig, seed: int, video: DictConfig) -> "Strip":
        """The evaluation's last `video.hands` rounds as a strip: a video of one-step rounds says little."""
        from daqn.video import Strip

        rounds = self.evaluator(evaluation, seed)
        last = rounds.inverse[-video.hands :]
        return Strip(rounds.images[last], rounds.opponents[-video.hands :], list(HANDS), outcome)

    def artifacts(self, out: Path) -> list[Path]:
        """The contact sheet, and how many images each class and split holds (`image_counts.json`)."""
        image_set = self.image_set()
        counts = out / "image_counts.json"
        counts.write_text(json.dumps({c: {"train": n, "test": m} for c, (n, m) in image_set.counts().items()}, indent=1))
        return [save_png(contact_sheet(image_set), out / "contact_sheet.png"), counts]
