"""A contact sheet of an image set: one labelled row of training images per class, for a reviewer to look at."""

from pathlib import Path

import cv2
import numpy as np

from daqn.data.classes import CLASSES
from daqn.data.imageset import ImageSet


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
