"""The user's own photos: a folder with one sub-folder per class, read at one square size.

Layout: rock/ paper/ scissors/ [background/], or train/ and test/ each holding those (an
explicit split). Any format OpenCV reads, any size: each photo is centre-cropped to a square
and resized. The pixels read are cached (data.cache), keyed by the folder's files.
"""

import contextlib
import logging
import os
import stat
from pathlib import Path

import cv2
import numpy as np

from daqn.data.cache import cached_arrays
from daqn.data.classes import CLASSES, HANDS
from daqn.errors import ConfigError, shown

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")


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


def named(path: Path) -> str:
    """A file's name as a message shows it: quoted, escaped (a newline in it cannot forge a log line)."""
    return shown(path, 300)


def class_files(folder: Path, top: Path | None = None) -> tuple[dict[str, list[Path]], list[str]]:
    """Image files per class sub-folder (the hand classes required, background optional), and every
    entry that is not read, named relative to `top` with the reason."""
    if not folder.is_dir():
        raise ConfigError(f"image folder {named(folder)} does not exist or is not a folder")
    missing = [c for c in HANDS if not (folder / c).is_dir()]
    if missing:
        found = sorted(p.name for p in folder.iterdir() if p.is_dir())
        raise ConfigError(
            f"image folder {named(folder)} lacks class sub-folder(s) {', '.join(missing)}; "
            f"expected {', '.join(HANDS)} (and optionally background); found: {', '.join(found) or 'none'}"
        )
    top = top or folder
    files: dict[str, list[Path]] = {}
    skipped = [
        f"{named(entry.relative_to(top))} (not a class: {', '.join(CLASSES)})"
        for entry in sorted(folder.iterdir())
        if entry.name not in CLASSES
    ]
    for c in CLASSES:
        if not (folder / c).is_dir():
            continue
        files[c] = []
        for entry in sorted((folder / c).iterdir()):
            if entry.suffix.lower() in IMAGE_SUFFIXES:
                regular_file(entry)
            if entry.is_dir():
                skipped.append(f"{named(entry.relative_to(top))} (a sub-folder: photos go directly in the class folder)")
            elif entry.suffix.lower() not in IMAGE_SUFFIXES:
                skipped.append(f"{named(entry.relative_to(top))} (not a format read here: {', '.join(IMAGE_SUFFIXES)})")
            else:
                files[c].append(entry)
        if not files[c]:
            raise ConfigError(f"{named(folder / c)} holds no images (looked for {', '.join(IMAGE_SUFFIXES)})")
    return files, skipped


def regular_file(path: Path) -> Path:
    """`path` if it is a readable regular file; a looping or dangling link, a FIFO, a socket or a
    device named like a photo is refused in one line (reading a FIFO would wait forever)."""
    try:
        mode = path.stat().st_mode  # follows links: a looping one raises ELOOP
    except OSError as error:
        raise ConfigError(f"{named(path)} cannot be read ({error.strerror}): remove it, or point the link at a photo") from error
    if not stat.S_ISREG(mode):
        raise ConfigError(f"{named(path)} is not a regular file (a FIFO, socket or device named like a photo): remove it")
    return path


def report_skipped(folder: Path, skipped: list[str], shown: int = 10) -> None:
    if skipped:
        names = "; ".join(skipped[:shown]) + (f"; … and {len(skipped) - shown} more" if len(skipped) > shown else "")
        log.warning("%d file(s) or folder(s) in %s not read: %s", len(skipped), folder, names)


def read_folder(folder: Path, size: int) -> tuple[np.ndarray, np.ndarray]:
    """All photos of a class-folder layout: (N, size, size, 3) uint8 RGB and labels into CLASSES."""
    images, labels, bad = [], [], []
    files, _ = class_files(folder)
    for c, paths in files.items():
        for path in paths:
            try:
                images.append(read_image(path, size))
                labels.append(CLASSES.index(c))
            except ValueError as error:
                bad.append(f"{named(path)} ({error})")
    if bad:
        listed = "; ".join(bad[:20]) + (f"; … and {len(bad) - 20} more" if len(bad) > 20 else "")
        raise ConfigError(f"{len(bad)} image file(s) could not be read: {listed}")
    return np.stack(images), np.asarray(labels, dtype=np.int64)


def fingerprint(folder: Path) -> list[tuple[str, int, int]]:
    """Every file below `folder` as (relative name, size, modification time): a changed photo changes it.
    Linked folders are followed (a class folder may be a link to photos kept elsewhere), each real folder once."""
    found, seen = [], set()
    for top, folders, files in os.walk(folder, followlinks=True):
        real = os.path.realpath(top)
        if real in seen:  # a link back up the tree: walked already
            folders.clear()
            continue
        seen.add(real)
        for name in files:
            path = Path(top) / name
            with contextlib.suppress(OSError):  # a dangling link: no photo, and class_files says so
                info = path.stat()
                found.append((str(path.relative_to(folder)), info.st_size, info.st_mtime_ns))
    return sorted(found, key=lambda entry: Path(entry[0]).parts)  # pathlib's order, as before links were followed


def cache_key(folder: Path, size: int) -> dict:
    """What a folder's images at `size` are read from: its path and every file's name, size and time."""
    return {"source": "folder", "path": str(folder), "size": size, "files": fingerprint(folder) if folder.is_dir() else []}


def load(path: str | Path, size: int, cache: Path) -> dict[str, np.ndarray]:
    """`images` and `labels` of a photo folder, and for an explicit train/test split a boolean `is_test`."""
    folder = Path(path).expanduser().resolve()
    explicit = (folder / "train").is_dir() and (folder / "test").is_dir()
    if explicit:
        skipped = [
            f"{entry.name} (not train/ or test/)" for entry in sorted(folder.iterdir()) if entry.name not in ("train", "test")
        ]
        for part in ("train", "test"):
            skipped += class_files(folder / part, folder)[1]
    else:
        skipped = class_files(folder)[1]
    report_skipped(folder, skipped)
    key = cache_key(folder, size)

    def build() -> dict[str, np.ndarray]:
        if not explicit:
            images, labels = read_folder(folder, size)
            return {"images": images, "labels": labels}
        (train_x, train_y), (test_x, test_y) = (read_folder(folder / part, size) for part in ("train", "test"))
        return {
            "images": np.concatenate([train_x, test_x]),
            "labels": np.concatenate([train_y, test_y]),
            "is_test": np.arange(len(train_y) + len(test_y)) >= len(train_y),
        }

    return cached_arrays(cache, key, build)
