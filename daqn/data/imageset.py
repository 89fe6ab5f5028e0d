"""Rock-paper-scissors image sets: the embedded generated set or a folder of the user's photos.

Either way the result is an ImageSet: uint8 RGB images of one size, integer labels into
CLASSES, and a fixed train/test split. Loaded sets are cached on disk (data.cache) and once
per process (`for_env`).
"""

import functools
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from daqn import paths
from daqn.data import photos, synthetic
from daqn.data.cache import cached_arrays, digest
from daqn.data.classes import CLASSES, HANDS

log = logging.getLogger(__name__)

# The embedded set as conf/env/rps.yaml describes it (a test keeps the two equal): what
# `gym.make("daqn/RockPaperScissors-v0")` plays on without a config.
EMBEDDED = {
    "path": None,
    "count": 50000,
    "seed": 0,
    "mid_change": 0.2,
    "workers": 2,
    "test_fraction": 0.1,
    "split_seed": 0,
    "cache": None,
}
SPLITS = ("train", "test")


@dataclass(frozen=True)
class ImageSet:
    images: np.ndarray  # (N, H, W, 3) uint8 RGB
    labels: np.ndarray  # (N,) int64 index into CLASSES
    train: np.ndarray  # indices of the training split
    test: np.ndarray  # indices of the held-out split: never used for pretraining or DQN
    source: str = "arrays"  # the photo folder, or the embedded generated set
    digest: str = ""  # its disk cache entry's key digest (data.cache.digest)

    def counts(self) -> dict[str, tuple[int, int]]:
        """Images per class in the (train, test) splits."""
        return {
            c: (int((self.labels[self.train] == k).sum()), int((self.labels[self.test] == k).sum()))
            for k, c in enumerate(CLASSES)
        }

    def split(self, part: str, classes: tuple[str, ...] = CLASSES) -> tuple[np.ndarray, np.ndarray]:
        """(images, labels) of one split restricted to `classes`, in index order."""
        idx = split_indices(self.labels, getattr(self, part), classes)
        return self.images[idx], self.labels[idx]


def split_indices(labels: np.ndarray, part: np.ndarray, classes: tuple[str, ...]) -> np.ndarray:
    """The indices of `part` whose label is one of `classes`."""
    return part[np.isin(labels[part], [CLASSES.index(c) for c in classes])]


def stratified_split(labels: np.ndarray, test_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Per class, a seeded `test_fraction` of the images goes to the test split (at least one)."""
    rng = np.random.default_rng(seed)
    train, test = [], []
    for c in np.unique(labels):
        idx = rng.permutation(np.flatnonzero(labels == c))
        n_test = max(1, round(len(idx) * test_fraction)) if len(idx) > 1 else 0
        test.append(idx[:n_test])
        train.append(idx[n_test:])
    return np.sort(np.concatenate(train)), np.sort(np.concatenate(test))


def generated_key(images_cfg: DictConfig, size: int) -> dict:
    return {
        "source": "generated",
        "count": images_cfg.count,
        "size": size,
        "seed": images_cfg.seed,
        "mid_change": images_cfg.mid_change,
        "version": synthetic.VERSION,
    }


def generated(images_cfg: DictConfig, size: int) -> tuple[np.ndarray, np.ndarray]:
    """The embedded set at `size`, generated once and cached."""
    key = generated_key(images_cfg, size)

    def build() -> dict[str, np.ndarray]:
        start = time.perf_counter()
        log.info("generating %d rock-paper-scissors images at %dx%d (seed %d)", images_cfg.count, size, size, images_cfg.seed)
        images, labels = synthetic.generate(images_cfg.count, size, images_cfg.seed, images_cfg.workers, images_cfg.mid_change)
        log.info("generated %d images in %.1f s", images_cfg.count, time.perf_counter() - start)
        return {"images": images, "labels": labels}

    arrays = cached_arrays(paths.cache(images_cfg.cache), key, build)
    return arrays["images"], arrays["labels"]


def load(images_cfg: DictConfig, size: int) -> ImageSet:
    """The configured image set at `size` x `size`, with its train/test split (its counts logged)."""
    is_test = None  # an explicit split (train/ and test/ photo folders)
    if images_cfg.path:
        arrays = photos.load(images_cfg.path, size, paths.cache(images_cfg.cache))
        images, labels, is_test = arrays["images"], arrays["labels"], arrays.get("is_test")
    else:
        images, labels = generated(images_cfg, size)
    if is_test is None:
        train, test = stratified_split(labels, images_cfg.test_fraction, images_cfg.split_seed)
    else:
        train, test = np.flatnonzero(~is_test), np.flatnonzero(is_test)
    source = images_cfg.path or "the embedded generated set"
    if images_cfg.path:
        key = photos.cache_key(Path(images_cfg.path).expanduser().resolve(), size)
    else:
        key = generated_key(images_cfg, size)
    image_set = ImageSet(images, labels, train, test, source, digest(key))
    log.info(
        "image set %s at %dx%d: %s",
        source,
        size,
        size,
        "; ".join(f"{c}: {train} train, {test} test" for c, (train, test) in image_set.counts().items()),
    )
    return image_set


@functools.lru_cache(maxsize=4)
def _loaded(images_yaml: str, size: int) -> ImageSet:
    images_cfg = OmegaConf.create(images_yaml)
    assert isinstance(images_cfg, DictConfig)
    return load(images_cfg, size)


def for_env(env_cfg: DictConfig) -> ImageSet:
    """The image set of an RPS env config, loaded once per process and config."""
    return _loaded(OmegaConf.to_yaml(env_cfg.images, resolve=True), env_cfg.image_size)


def hands(size: int, photo_folder: str | None, split: str) -> tuple[np.ndarray | synthetic.Rendered, np.ndarray]:
    """The hand images (and labels) of one split, without a config: the embedded set or a photo folder.

    The embedded set's hands are rendered when read (synthetic.Rendered), pixel for pixel those the
    generated cache holds, so a bare `gym.make` starts at once instead of generating 50k images.
    """
    if split not in SPLITS:
        raise ValueError(f"split={split!r}; valid: {', '.join(SPLITS)}")
    spec = OmegaConf.create(EMBEDDED | {"path": photo_folder})
    if photo_folder:
        return load(spec, size).split(split, HANDS)
    labels = synthetic.labels_for(spec.count)
    part = dict(zip(SPLITS, stratified_split(labels, spec.test_fraction, spec.split_seed), strict=False))[split]
    idx = split_indices(labels, part, HANDS)
    return synthetic.Rendered(idx, size, spec.seed, spec.mid_change), labels[idx]
