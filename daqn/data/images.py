"""Rock-paper-scissors image sets: the generated default or a folder of the user's photos.

Either way the result is an ImageSet: uint8 RGB images of one size, integer labels into
CLASSES, and a fixed train/test split. Loaded sets are cached as .npy files (memory-mapped
on load), keyed by everything that changes their content.
"""

import hashlib
import json
import logging
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from omegaconf import DictConfig

from daqn.data import synthetic
from daqn.errors import ConfigError

log = logging.getLogger(__name__)

CLASSES = synthetic.CLASSES
HANDS = synthetic.HANDS
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")


@dataclass(frozen=True)
class ImageSet:
    images: np.ndarray   # (N, H, W, 3) uint8 RGB
    labels: np.ndarray   # (N,) int64 index into CLASSES
    train: np.ndarray    # indices of the training split
    test: np.ndarray     # indices of the held-out split: never used for pretraining or DQN

    def split(self, part: str, classes: tuple[str, ...] = CLASSES) -> tuple[np.ndarray, np.ndarray]:
        """(images, labels) of one split restricted to `classes`, in index order."""
        wanted = [CLASSES.index(c) for c in classes]
        idx = getattr(self, part)
        idx = idx[np.isin(self.labels[idx], wanted)]
        return self.images[idx], self.labels[idx]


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


def _cache_dir(images_cfg: DictConfig) -> Path:
    path = Path(images_cfg.cache).expanduser()
    path.mkdir(parents=True, exist_ok=True)
    return path


def _cached(images_cfg: DictConfig, key: dict, build) -> dict[str, np.ndarray]:
    """Arrays from `build()` (a dict of name -> array), stored once per `key`; images memory-mapped."""
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    folder = _cache_dir(images_cfg) / f"{key['source']}-{digest}"
    if not folder.exists():
        arrays = build()
        # Written aside, then renamed into place: a crash or a parallel job never sees half an entry.
        staging = Path(tempfile.mkdtemp(prefix=folder.name + ".", dir=folder.parent))
        for name, array in arrays.items():
            np.save(staging / f"{name}.npy", array)
        (staging / "key.json").write_text(json.dumps(key, indent=1))
        try:
            staging.rename(folder)
        except OSError:  # another job finished the same entry first
            shutil.rmtree(staging)
    return {p.stem: np.load(p, mmap_mode="r" if p.stem == "images" else None) for p in folder.glob("*.npy")}


def generated(images_cfg: DictConfig, size: int) -> tuple[np.ndarray, np.ndarray]:
    key = {"source": "generated", "count": images_cfg.count, "size": size, "seed": images_cfg.seed,
           "mid_change": images_cfg.mid_change, "version": synthetic.VERSION}

    def build():
        start = time.perf_counter()
        log.info("generating %d rock-paper-scissors images at %dx%d (seed %d)", images_cfg.count, size, size, images_cfg.seed)
        images, labels = synthetic.generate(images_cfg.count, size, images_cfg.seed, images_cfg.workers, images_cfg.mid_change)
        log.info("generated %d images in %.1f s", images_cfg.count, time.perf_counter() - start)
        return {"images": images, "labels": labels}

    arrays = _cached(images_cfg, key, build)
    return arrays["images"], arrays["labels"]


def square_rgb(bgr: np.ndarray, size: int) -> np.ndarray:
    """A BGR picture of any shape as size x size RGB: centre-cropped to a square, then resized."""
    h, w = bgr.shape[:2]
    side = min(h, w)
    top, left = (h - side) // 2, (w - side) // 2
    square = bgr[top : top + side, left : left + side]
    interpolation = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    return cv2.cvtColor(cv2.resize(square, (size, size), interpolation=interpolation), cv2.COLOR_BGR2RGB)


def read_image(path: Path, size: int) -> np.ndarray:
    """A photo file as size x size RGB."""
    data = np.fromfile(path, dtype=np.uint8)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise ValueError("unreadable or empty image")
    return square_rgb(bgr, size)


def _class_files(folder: Path) -> dict[str, list[Path]]:
    """Image files per class sub-folder; the hand classes are required, background optional."""
    if not folder.is_dir():
        raise ConfigError(f"image folder {folder} does not exist or is not a folder")
    missing = [c for c in HANDS if not (folder / c).is_dir()]
    if missing:
        found = sorted(p.name for p in folder.iterdir() if p.is_dir())
        raise ConfigError(
            f"image folder {folder} lacks class sub-folder(s) {', '.join(missing)}; "
            f"expected {', '.join(HANDS)} (and optionally background); found: {', '.join(found) or 'none'}"
        )
    files = {}
    for c in CLASSES:
        if (folder / c).is_dir():
            files[c] = sorted(p for p in (folder / c).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not files[c]:
                raise ConfigError(f"{folder / c} holds no images (looked for {', '.join(IMAGE_SUFFIXES)})")
    return files


def _read_folder(folder: Path, size: int) -> tuple[np.ndarray, np.ndarray]:
    files = _class_files(folder)
    images, labels, bad = [], [], []
    for c, paths in files.items():
        for path in paths:
            try:
                images.append(read_image(path, size))
                labels.append(CLASSES.index(c))
            except ValueError as error:
                bad.append(f"{path} ({error})")
    if bad:
        shown = "\n  ".join(bad[:20]) + (f"\n  … and {len(bad) - 20} more" if len(bad) > 20 else "")
        raise ConfigError(f"{len(bad)} image file(s) could not be read:\n  {shown}")
    return np.stack(images), np.asarray(labels, dtype=np.int64)


def folder_fingerprint(folder: Path) -> list:
    return [(str(p.relative_to(folder)), p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()]


def from_folder(images_cfg: DictConfig, size: int) -> dict[str, np.ndarray]:
    """A user folder: class sub-folders, or `train/` and `test/` each holding class sub-folders.

    Returns images and labels, and for an explicit split also a boolean `is_test` per image.
    """
    folder = Path(images_cfg.path).expanduser().resolve()
    explicit = (folder / "train").is_dir() and (folder / "test").is_dir()
    key = {"source": "folder", "path": str(folder), "size": size, "files": folder_fingerprint(folder) if folder.is_dir() else []}

    def build():
        if not explicit:
            images, labels = _read_folder(folder, size)
            return {"images": images, "labels": labels}
        (train_x, train_y), (test_x, test_y) = (_read_folder(folder / part, size) for part in ("train", "test"))
        return {"images": np.concatenate([train_x, test_x]), "labels": np.concatenate([train_y, test_y]),
                "is_test": np.arange(len(train_y) + len(test_y)) >= len(train_y)}

    return _cached(images_cfg, key, build)


def load(images_cfg: DictConfig, size: int) -> ImageSet:
    """The configured image set at `size` x `size`, with its train/test split."""
    if images_cfg.path:
        arrays = from_folder(images_cfg, size)
        images, labels = arrays["images"], arrays["labels"]
        if "is_test" in arrays:
            return ImageSet(images, labels, np.flatnonzero(~arrays["is_test"]), np.flatnonzero(arrays["is_test"]))
    else:
        images, labels = generated(images_cfg, size)
    train, test = stratified_split(labels, images_cfg.test_fraction, images_cfg.split_seed)
    return ImageSet(images, labels, train, test)


def contact_sheet(image_set: ImageSet, per_class: int = 8, seed: int = 0) -> np.ndarray:
    """One row per class of randomly chosen training images, labelled: an RGB uint8 picture."""
    rng = np.random.default_rng(seed)
    size = image_set.images.shape[1]
    label_w = max(90, size)
    rows = []
    for c, name in enumerate(CLASSES):
        idx = image_set.train[image_set.labels[image_set.train] == c]
        if len(idx) == 0:
            continue
        chosen = np.sort(rng.choice(idx, size=min(per_class, len(idx)), replace=False))
        tiles = [np.asarray(image_set.images[i]) for i in chosen]
        tiles += [np.full_like(tiles[0], 255)] * (per_class - len(tiles))
        label = np.full((size, label_w, 3), 255, np.uint8)
        cv2.putText(label, name, (5, size // 2 + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        rows.append(np.concatenate([label, *tiles], axis=1))
    return np.concatenate(rows, axis=0)


def save_png(rgb: np.ndarray, path: Path) -> Path:
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return path
