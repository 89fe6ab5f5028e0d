"""A seeded subset of a data set, the same under the same seed."""

import numpy as np


def subset(items: np.ndarray, samples: int, seed: int) -> np.ndarray:
    """At most `samples` items, a seeded random subset kept in index order."""
    if len(items) <= samples:
        return np.asarray(items)
    return np.asarray(items[np.sort(np.random.default_rng(seed).choice(len(items), samples, replace=False))])
