"""Sequential studies: seeds added in batches until every variant is decided, at a kept error rate.

A group-sequential design with Lan-DeMets alpha spending (O'Brien-Fleming-type by default, or
Pocock-type). At each look k, with n_k paired seeds of at most N, the spending function gives the
share of the 5% error spent by then, alpha(n_k / N); the look's boundary c_k on the paired t
statistic is the one whose crossing, with no crossing before, spends the rest (calibrated on
simulated studies: `boundaries`). mean +- c_k * sd / sqrt(n_k) is then a repeated confidence
interval (Jennison & Turnbull): the intervals of all looks cover the true difference together with
probability 95% for normal differences, whatever rule stops the study. So the study stops when every
variant's interval excludes 0 (a difference) or lies within +-margin (equivalent), and each of those
claims is wrong at most 5% of the time. Testing a fixed 95% interval after every batch instead would
claim a difference far more often (tests/test_sequential.py).
"""

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

from daqn.study import plan

ALPHA = plan.ALPHA
SPENDING_NAMES = {"obrien_fleming": "O'Brien–Fleming", "pocock": "Pocock"}


def spent(fraction: float, spending: str, alpha: float = ALPHA) -> float:
    """The two-sided error spent by information `fraction` (Lan & DeMets 1983)."""
    fraction = min(max(fraction, 0.0), 1.0)
    if fraction == 0:
        return 0.0
    if spending == "obrien_fleming":
        return float(2 * stats.norm.sf(stats.norm.isf(alpha / 2) / math.sqrt(fraction)))
    if spending == "pocock":
        return float(alpha * math.log(1 + (math.e - 1) * fraction))
    raise ValueError(f"spending {spending!r}; valid: {', '.join(plan.SPENDING)}")


PATHS = 400_000  # simulated null studies that calibrate a design's boundaries (the spent error to about 3e-4)


@functools.lru_cache(maxsize=64)
def boundaries(counts: tuple[int, ...], max_seeds: int, spending: str = "obrien_fleming", alpha: float = ALPHA) -> tuple:
    """The boundary c_k on the paired t statistic at each look that had `counts` seeds (increasing): a
    study whose |t| first reaches c_k at look k claims a difference there, and under no effect that
    happens with the probability the spending function adds at look k (at information n_k / max_seeds).

    The joint law of the looks' t statistics under no effect does not depend on the spread, so the
    boundaries are calibrated exactly, up to simulation error, on simulated normal studies: each
    segment between looks drawn as its mean and its sum of squared deviations, which are independent."""
    if list(counts) != sorted(set(counts)) or counts[0] < 2:
        raise ValueError(f"looks must have increasing seed counts of at least 2: {counts}")
    rng = np.random.default_rng(0)  # the same design, the same boundaries
    total = np.zeros(PATHS)
    squares = np.zeros(PATHS)  # sum of squared deviations from the running mean
    seen, alive, previous_spent, bounds = 0, np.ones(PATHS, bool), 0.0, []
    for n in counts:
        size = n - seen
        segment_mean = rng.normal(size=PATHS) / math.sqrt(size)
        segment_squares = rng.chisquare(size - 1, PATHS) if size > 1 else np.zeros(PATHS)
        mean_before = total / seen if seen else np.zeros(PATHS)
        squares += segment_squares + (seen * size / n) * (segment_mean - mean_before) ** 2
        total += size * segment_mean
        seen = n
        t = np.abs(total / n) / np.sqrt(squares / (n - 1) / n)
        now = spent(min(n, max_seeds) / max_seeds, spending, alpha)
        crossings = round((now - previous_spent) * PATHS)
        candidates = np.sort(t[alive])[::-1]
        bound = float(candidates[crossings - 1]) if crossings > 0 else math.inf
        bounds.append(bound)
        alive &= t < bound
        previous_spent = now
    return tuple(bounds)


@dataclass(frozen=True)
class Design:
    """Looks every `batch` seeds up to `max_seeds`, the error spent by `spending`; `margin`: the
    difference within which two methods count as equivalent (None: only a difference decides).
    daqn.study.plan checks the values a study is given."""

    batch: int
    max_seeds: int
    spending: str = "obrien_fleming"
    margin: float | None = None
    alpha: float = plan.ALPHA
    on: str = "difference"  # or "speedup": the differences are the seeds' log ratios, the margin a log ratio

    @property
    def planned(self) -> list[int]:
        return plan.looks(self.as_tag())

    def bounds(self, counts: list[int]) -> tuple[float, ...]:
        """The t boundary of each look that had `counts` seeds."""
        return boundaries(tuple(counts), self.max_seeds, self.spending, self.alpha)

    def interval(self, differences: np.ndarray, counts: list[int]) -> tuple[float, float, float]:
        """The mean of paired `differences` and its repeated confidence interval at the last of the looks
        that had `counts` pairs (the last count is len(differences))."""
        differences = np.asarray(differences, float)
        n = len(differences)
        mean = float(differences.mean()) if n else math.nan
        if n < 2:
            return mean, math.nan, math.nan
        half = self.bounds(counts)[-1] * differences.std(ddof=1) / math.sqrt(n)
        return mean, mean - half, mean + half

    def decision(self, low: float, high: float) -> str | None:
        """'difference', 'equivalent' or None (undecided) for a repeated interval [low, high]."""
        if low > 0 or high < 0:
            return "difference"
        if self.margin is not None and -self.margin < low and high < self.margin:
            return "equivalent"
        return None

    def name(self, looks: int) -> str:
        return f"{SPENDING_NAMES[self.spending]}, {looks} look{'s' if looks != 1 else ''}"

    def as_tag(self) -> dict:
        return {"batch": self.batch, "max_seeds": self.max_seeds, "spending": self.spending, "margin": self.margin,
                "alpha": self.alpha, "on": self.on}  # fmt: skip

    @classmethod
    def from_tag(cls, tag: dict) -> "Design":
        return cls(**{k: tag[k] for k in ("batch", "max_seeds", "spending", "margin", "alpha")}, on=tag.get("on", "difference"))


@dataclass(frozen=True)
class Sequential:
    """A sequential study as its parent run records it: its design and the seed counts of its looks so far."""

    design: Design
    looks: list[int]
    stopped: str | None = None  # why it stopped: "decided" or "budget" (None: still running)

    def sentence(self) -> str:
        how = self.design.name(len(self.looks))
        seeds = self.looks[-1] if self.looks else 0
        if self.stopped == "decided":
            return f"stopped after {seeds} seeds of at most {self.design.max_seeds}: every variant decided ({how})"
        if self.stopped == "budget":
            return f"ran all {seeds} seeds of its budget without deciding every variant ({how})"
        return f"looked at {seeds} seeds of at most {self.design.max_seeds} so far ({how})"


def simulate(design: Design, differences: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Run `design` on simulated studies (rows of paired differences, max_seeds columns, seeds in order):
    per study, whether it stopped on a difference and the seeds it used."""
    studies = differences.shape[0]
    claimed, used = np.zeros(studies, bool), np.full(studies, design.max_seeds)
    open_ = np.ones(studies, bool)
    looks = design.planned
    for n, bound in zip(looks, design.bounds(looks), strict=True):
        part = differences[:, :n]
        mean, sd = part.mean(axis=1), part.std(axis=1, ddof=1)
        half = bound * sd / math.sqrt(n)
        low, high = mean - half, mean + half
        different = (low > 0) | (high < 0)
        equivalent = (-design.margin < low) & (high < design.margin) if design.margin is not None else np.zeros(studies, bool)
        stop = open_ & (different | equivalent)
        claimed |= stop & different
        used[stop] = n
        open_ &= ~stop
    return claimed, used
