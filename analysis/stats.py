"""Comparisons over few seeds: bootstrap intervals, IQM, probability of improvement, steps to a
threshold and speed-ups.

One interval engine, `bootstrap`, shaped like rliable's: every statistic is computed on score
arrays of runs × tasks (× steps), and its interval comes from resampling each method's runs within
each task, each method on its own (rliable's stratified bootstrap; with one task, the per-method
bootstrap over seeds). Two methods compared seed by seed are one array along a trailing axis, so
their seeds are drawn together. We do not depend on rliable itself: it ships only as a source
package that pulls arch, seaborn and absl.
"""

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

CONFIDENCE = 0.95
RESAMPLES = 2000


def _resample(scores: np.ndarray, runs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """`scores` (runs × tasks × ...) with each task's first `runs[task]` rows drawn with replacement;
    the rows past a task's count (the padding of a task with fewer runs) stay NaN."""
    rows, tasks = scores.shape[:2]
    picked = (rng.random((rows, tasks)) * runs).astype(int)
    drawn = np.take_along_axis(scores, picked.reshape(rows, tasks, *[1] * (scores.ndim - 2)), axis=0)
    padding = np.arange(rows)[:, None] >= runs[None, :]
    if padding.any():
        drawn = drawn.astype(float)
        drawn[padding] = np.nan
    return drawn


BCA = "a BCa bootstrap over seeds (bias-corrected and accelerated: Efron 1987)"
# What benchmarks/coverage.py measured (400 studies a cell, 2026-12-24): below ROUGH_BELOW seeds the IQM's interval
# holds less than it says; the speed-up's (t on the seeds' log ratios) held 93-97% from 5 seeds on.
ROUGH_BELOW = 10
ROUGH = ("below 10 seeds the IQM's interval is rough: in simulation (benchmarks/coverage.py) it held 84-88% at 5 seeds "
         "where it says 95% (the speed-up's, P(improvement)'s and the t intervals 93-98%)")  # fmt: skip


def bootstrap(scores: tuple[np.ndarray, ...], statistic, seed: int = 0, bca: bool = False):
    """`statistic(*scores)` and its bootstrap interval at CONFIDENCE: (point, low, high), floats or, for
    a statistic that returns one value per step, arrays. `bca`: BCa's interval (BCA) in place of the
    percentile one, whose coverage falls short at the seeds a study affords (benchmarks/coverage.py).

    Each array of `scores` is one method's (runs, tasks, ...) scores; a task with fewer runs than the
    others is padded with NaN rows at the end. Each resample draws every array's runs with
    replacement within each task, each array on its own (a task with one run adds no spread). With no
    task of two runs or more, there is no interval: low and high are the point. A statistic undefined
    on some resample (NaN: a threshold one resample never reaches in a ratio) has no interval (NaN)."""
    point = np.asarray(statistic(*scores), float)
    runs = [(~np.isnan(s.reshape(*s.shape[:2], -1)[:, :, 0].astype(float))).sum(axis=0) for s in scores]
    if any(int(r.max()) < 2 for r in runs):  # no task of some method has two runs to draw from
        return _shaped(point, point, point)
    rng = np.random.default_rng(seed)
    draws = np.stack([np.asarray(statistic(*(_resample(s, r, rng) for s, r in zip(scores, runs, strict=True))), float)
                      for _ in range(RESAMPLES)])  # fmt: skip
    tail = (1 - CONFIDENCE) / 2
    levels = np.broadcast_to(np.array([tail, 1 - tail]).reshape(2, *[1] * point.ndim), (2, *point.shape))
    if bca:
        levels = _bca_levels(scores, runs, statistic, point, draws, levels)
    with np.errstate(invalid="ignore"):  # a resample that never reaches a threshold is inf; its interval end is NaN
        low, high = (_quantile(draws, level) for level in levels)
    undefined = np.isnan(draws).any(axis=0)
    return _shaped(point, np.where(undefined, np.nan, low), np.where(undefined, np.nan, high))


def _quantile(draws: np.ndarray, level: np.ndarray) -> np.ndarray:
    """Each element's quantile of its draws at its own `level` (BCa moves the levels element by element)."""
    ordered = np.sort(draws, axis=0)
    position = np.clip(level, 0, 1) * (len(draws) - 1)
    below = np.floor(position).astype(int)
    above = np.minimum(below + 1, len(draws) - 1)
    take = lambda index: np.take_along_axis(ordered, index[None], axis=0)[0]
    with np.errstate(invalid="ignore"):
        return take(below) + (position - below) * (take(above) - take(below))


def _bca_levels(scores, runs, statistic, point, draws, levels) -> np.ndarray:
    """BCa's quantile levels: the percentile ones moved by the bias (the share of draws below the point)
    and by the acceleration (the skewness of the jackknife: each run of each array and task left out)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        below = (draws < point).mean(axis=0) + 0.5 * (draws == point).mean(axis=0)
        bias = stats.norm.ppf(below)
        numerator, denominator = np.zeros(point.shape), np.zeros(point.shape)
        for k, (array, counts) in enumerate(zip(scores, runs, strict=True)):
            left_out = [np.asarray(statistic(*(_without(array, task, row, counts) if i == k else s
                                               for i, s in enumerate(scores))), float)
                        for task in range(array.shape[1]) for row in range(int(counts[task]))]  # fmt: skip
            if len(left_out) < 2:
                continue
            jackknife = np.stack(left_out)
            influence = (len(jackknife) - 1) * (jackknife.mean(axis=0) - jackknife)
            numerator += (influence**3).sum(axis=0) / len(jackknife) ** 3
            denominator += (influence**2).sum(axis=0) / len(jackknife) ** 2
        acceleration = numerator / (6 * denominator**1.5)
        z = stats.norm.ppf(levels)
        moved = stats.norm.cdf(bias + (bias + z) / (1 - acceleration * (bias + z)))
    usable = np.isfinite(moved)  # a point outside all its draws, or a statistic flat on the jackknife: percentile
    return np.where(usable, moved, levels)


def _without(array: np.ndarray, task: int, row: int, counts: np.ndarray) -> np.ndarray:
    """`array` with run `row` of task `task` left out: the task's last run takes its place, NaN padding the end."""
    kept = array.astype(float)
    last = int(counts[task]) - 1
    kept[row, task] = kept[last, task]
    kept[last, task] = np.nan
    if kept.shape[1] == 1:  # one task: the row goes, as the statistics that read the column whole expect
        kept = kept[:last]
    return kept


def _shaped(point: np.ndarray, low: np.ndarray, high: np.ndarray):
    if point.ndim == 0:
        return float(point), float(low), float(high)
    return point, np.asarray(low, float), np.asarray(high, float)


def _runs(values) -> np.ndarray:
    """One method's values over seeds as scores of one task: (runs, 1)."""
    return np.asarray(values, dtype=float).reshape(-1, 1)


def present(values: np.ndarray) -> np.ndarray:
    """The values of a task's column that are not padding."""
    return values[~np.isnan(values)]


def iqm(values) -> float:
    """Interquartile mean: the mean of the middle 50% (robust to outlier seeds), as scipy's trim_mean(0.25)
    cuts it (a quarter of the seeds, rounded down, from each end), without its overhead in a bootstrap."""
    ordered = np.sort(np.asarray(values, dtype=float))
    cut = int(0.25 * len(ordered))
    return float(ordered[cut : len(ordered) - cut].mean()) if len(ordered) else np.nan


MEAN_METHOD = "Student's t interval over the seeds (the paired differences for a difference)"
POWER = 0.8
POWER_METHOD = "a two-sided paired t test at the 5% level, from the paired differences' spread (noncentral t)"


def mean_ci(values, seed: int = 0) -> tuple[float, float, float]:
    """The mean over seeds and its t interval at CONFIDENCE (MEAN_METHOD): a percentile bootstrap of a
    mean over 5-10 seeds covers about 90% where it says 95% (z where t is due, the n rather than n - 1
    spread). `seed` is unused: kept so that every interval function takes one."""
    values = np.asarray(values, dtype=float)
    mean = float(values.mean()) if len(values) else np.nan
    if len(values) < 2:
        return mean, mean, mean
    half = stats.t.ppf(0.5 + CONFIDENCE / 2, len(values) - 1) * values.std(ddof=1) / np.sqrt(len(values))
    return mean, float(mean - half), float(mean + half)


def power(effect: float, spread: float, n: int) -> float:
    """The chance that a two-sided paired t test at the 5% level over `n` seeds detects a true mean
    difference `effect` when the paired differences spread by `spread` (their standard deviation)."""
    if n < 2 or not spread > 0:
        return np.nan
    df, shift = n - 1, abs(effect) / (spread / np.sqrt(n))
    critical = stats.t.ppf(0.5 + CONFIDENCE / 2, df)
    return float(stats.nct.sf(critical, df, shift) + stats.nct.cdf(-critical, df, shift))


def detectable(spread: float, n: int) -> float:
    """The smallest mean difference a study of `n` seeds detects with POWER (its minimum detectable effect)."""
    if n < 2 or not spread > 0:
        return np.nan
    from scipy.optimize import brentq

    high = spread
    while power(high, spread, n) < POWER:
        high *= 2
    tolerance = spread * 1e-6  # at most this much above the exact effect, never below it: its power is at least POWER
    return float(brentq(lambda effect: power(effect, spread, n) - POWER, 0.0, high, xtol=tolerance)) + tolerance


def seeds_for(effect: float, spread: float, most: int = 1_000_000) -> int | None:
    """The fewest seeds that detect a mean difference `effect` with POWER (None beyond `most`, or for no effect)."""
    if not effect or not spread > 0:
        return None
    low, high = 2, 2
    while power(effect, spread, high) < POWER:
        if high >= most:
            return None
        low, high = high, min(2 * high, most)
    while low < high:
        middle = (low + high) // 2
        low, high = (middle + 1, high) if power(effect, spread, middle) < POWER else (low, middle)
    return high


def probability_of_improvement(x, y) -> float:
    """P(X > Y) + P(X = Y) / 2 for a random seed of each (the Mann-Whitney U statistic over n*m)."""
    x, y = np.asarray(x, float)[:, None], np.asarray(y, float)[None, :]
    return float((x > y).mean() + 0.5 * (x == y).mean())


def probability_of_improvement_ci(x, y, seed: int = 0) -> tuple[float, float, float]:
    return bootstrap(
        (_runs(x), _runs(y)), lambda a, b: probability_of_improvement(present(a[:, 0]), present(b[:, 0])), seed, bca=True
    )


def curves(frame: pd.DataFrame, metric: str) -> dict[str, pd.DataFrame]:
    """variant -> (seeds x steps) table of `metric` indexed by seed, on the steps every run of that
    variant logged (one run per seed: frame.replicates drops reruns first).

    A variant is a method plus what its sweep varies besides it (`daqn-all[autoencoder.epochs=5]`),
    so ablations of one method stay apart.
    """
    out = {}
    for variant, part in frame[frame.metric == metric].groupby("variant"):
        table = part.pivot_table(index="seed", columns="step", values="value", aggfunc="last")
        out[variant] = table.dropna(axis=1)
    return out


def curve_band(table: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds per step and its 95% t interval (MEAN_METHOD, as the table's means), each step over the
    seeds that logged it."""
    bands = [mean_ci(column[~np.isnan(column)]) for column in table.to_numpy(float).T]
    mean, low, high = (np.array(part) for part in zip(*bands, strict=True))
    return mean, np.where(np.isnan(low), mean, low), np.where(np.isnan(high), mean, high)


STEPS_TO_METHOD = "the first crossing of the mean curve over seeds, linear between evaluations"


def steps_to(table: pd.DataFrame, threshold: float) -> float:
    """DQN step at which the mean curve over seeds first reaches `threshold` (STEPS_TO_METHOD; inf
    if it never does): read between evaluation points, so the grid does not round a speed-up."""
    return _steps_to(table.to_numpy(float), table.columns.to_numpy(float), threshold)


def _steps_to(values: np.ndarray, steps: np.ndarray, threshold: float) -> float:
    """steps_to on seeds × steps `values` (padding rows, NaN, left out) logged at `steps`."""
    mean = np.nanmean(values, axis=0)
    reached = np.flatnonzero(mean >= threshold)
    if not len(reached):
        return np.inf
    i = reached[0]
    if i == 0:
        return float(steps[0])
    fraction = (threshold - mean[i - 1]) / (mean[i] - mean[i - 1])
    return float(steps[i - 1] + fraction * (steps[i] - steps[i - 1]))


def steps_to_ci(table: pd.DataFrame, threshold: float, seed: int = 0) -> tuple[float, float, float]:
    steps = table.columns.to_numpy(float)
    return bootstrap((table.to_numpy(float)[:, None, :],), lambda x: _steps_to(x[:, 0, :], steps, threshold), seed, bca=True)


def paired(baseline: pd.DataFrame, method: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The two tables on the seeds and steps both have, rows in the same seed order: the seeds of a
    study share their evaluation episodes and starting Q-network, so comparisons pair by seed."""
    seeds = baseline.index.intersection(method.index)
    steps = baseline.columns.intersection(method.columns)
    return baseline.loc[seeds, steps], method.loc[seeds, steps]


SPEEDUP_METHOD = (
    "the geometric mean over seeds of the paired ratio (the baseline's steps to the threshold over the variant's, each "
    "seed's own curve read between evaluations), with Student's t interval on the log ratios; a seed that never gets "
    "there counts at its last step (censored), which moves its ratio toward 1"
)


def seed_steps_to(table: pd.DataFrame, threshold: float) -> tuple[pd.Series, pd.Series]:
    """Each seed's first step at or above `threshold` on its own curve, linear between evaluations, and whether it
    got there; a seed that never does is censored at its last logged step."""
    steps = table.columns.to_numpy(float)
    found, reached = {}, {}
    for seed, row in table.iterrows():
        values = row.to_numpy(float)
        logged = ~np.isnan(values)
        first = _steps_to(values[logged][None, :], steps[logged], threshold) if logged.any() else np.inf
        reached[seed] = bool(np.isfinite(first))
        found[seed] = first if np.isfinite(first) else (float(steps[logged][-1]) if logged.any() else np.nan)
    return pd.Series(found, dtype=float), pd.Series(reached, dtype=bool)


@dataclass(frozen=True)
class SpeedUp:
    """A variant's paired speed-up over its baseline (SPEEDUP_METHOD): the estimate and its interval, the pairs it
    rests on, how many seeds of each side reached the threshold, and the log ratios (for a sequential study)."""

    value: float
    low: float
    high: float
    pairs: int
    baseline_reached: int
    variant_reached: int
    log_ratios: np.ndarray

    def censored(self) -> bool:
        return min(self.baseline_reached, self.variant_reached) < self.pairs


def paired_speedup(baseline: pd.DataFrame, method: pd.DataFrame, threshold: float) -> SpeedUp:
    """`method`'s speed-up over `baseline` to `threshold` on the seeds both ran (SPEEDUP_METHOD); a step-0 crossing
    (a curve that starts at the threshold) counts as the first evaluation step after 0, so no ratio divides by 0."""
    baseline, method = paired(baseline, method)
    base_steps, base_reached = seed_steps_to(baseline, threshold)
    own_steps, own_reached = seed_steps_to(method, threshold)
    floor = float(baseline.columns[baseline.columns > 0].min()) if (baseline.columns > 0).any() else 1.0
    base, own = (np.where(x > 0, x, floor) for x in (base_steps.to_numpy(), own_steps.to_numpy()))
    ratios = np.log(base) - np.log(own)
    ratios = ratios[np.isfinite(ratios)]
    middle, low, high = mean_ci(ratios) if len(ratios) else (np.nan, np.nan, np.nan)
    return SpeedUp(
        float(np.exp(middle)),
        float(np.exp(low)),
        float(np.exp(high)),
        len(ratios),
        int(base_reached.sum()),
        int(own_reached.sum()),
        ratios,
    )


def paired_differences(baseline: pd.Series, method: pd.Series) -> np.ndarray:
    """(method - baseline) on the seeds both ran."""
    seeds = baseline.index.intersection(method.index)
    return method.loc[seeds].to_numpy(float) - baseline.loc[seeds].to_numpy(float)


def paired_difference_ci(baseline: pd.Series, method: pd.Series, seed: int = 0) -> tuple[float, float, float, int]:
    """Mean over the seeds both ran of (method - baseline), its 95% t interval and the number of pairs."""
    difference = paired_differences(baseline, method)
    if not len(difference):
        return np.nan, np.nan, np.nan, 0
    return (*mean_ci(difference, seed), len(difference))


def iqm_ci(values, seed: int = 0) -> tuple[float, float, float]:
    """IQM over seeds (rliable's point estimate) with its BCa bootstrap interval."""
    return bootstrap((_runs(values),), lambda x: iqm(present(x[:, 0])), seed, bca=True)


def value_at(table: pd.DataFrame, step: int | None) -> tuple[int, pd.Series]:
    """Each seed's value at `step` (default: the last step all seeds logged), indexed by seed."""
    if step is None:
        step = int(table.columns.max())
    if step not in table.columns:
        raise SystemExit(f"no evaluation at step {step}; logged steps: {list(table.columns)[:10]} …")
    return step, table[step].astype(float)


def decimals(spread: float, value: float = 0.0) -> int:
    """Decimals that `spread` (an interval's half-width, a standard error) supports: two significant
    digits of it; without a spread, three significant digits of `value`."""
    # a spread within rounding error of the value (a bootstrap of equal values) is no spread
    spread_known = np.isfinite(spread) and spread > 1e-9 * max(abs(value), 1.0)
    scale = spread if spread_known else abs(value) / 10
    if not np.isfinite(scale) or scale <= 0:
        return 0
    return max(0, 1 - int(np.floor(np.log10(scale))))
