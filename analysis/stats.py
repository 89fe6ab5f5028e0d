"""Comparisons over few seeds: bootstrap intervals, IQM, probability of improvement, steps to a
threshold and speed-ups.

The resampling is scipy.stats.bootstrap (percentile intervals), each method's seeds resampled
on their own (a bootstrap stratified by method). We use scipy rather than rliable: rliable ships
only as a source package that pulls arch, seaborn and absl, and with one task per experiment its
stratified bootstrap is this same per-method bootstrap over seeds.
"""

import warnings

import numpy as np
import pandas as pd
from scipy import stats

CONFIDENCE = 0.95
RESAMPLES = 2000


def _interval(data: tuple, statistic, seed: int) -> tuple[float, float]:
    """Percentile bootstrap interval of `statistic` over seeds (each array of `data` resampled alone)."""
    point = statistic(*data)
    if min(len(d) for d in data) < 2:
        return point, point
    with warnings.catch_warnings():  # all-equal resamples are expected (e.g. every seed reaches a threshold together)
        warnings.simplefilter("ignore", stats.DegenerateDataWarning)
        result = stats.bootstrap(
            data,
            statistic,
            vectorized=False,
            paired=False,
            confidence_level=CONFIDENCE,
            n_resamples=RESAMPLES,
            method="percentile",
            rng=np.random.default_rng(seed),
        )
    low, high = result.confidence_interval
    if np.isnan(low) or np.isnan(high):  # a degenerate sample (e.g. all seeds equal)
        return point, point
    return float(low), float(high)


def iqm(values) -> float:
    """Interquartile mean: the mean of the middle 50% (robust to outlier seeds)."""
    return float(stats.trim_mean(np.asarray(values, dtype=float), 0.25))


def mean_ci(values, seed: int = 0) -> tuple[float, float, float]:
    values = np.asarray(values, dtype=float)
    low, high = _interval((values,), np.mean, seed)
    return float(values.mean()), low, high


def probability_of_improvement(x, y) -> float:
    """P(X > Y) + P(X = Y) / 2 for a random seed of each (the Mann-Whitney U statistic over n*m)."""
    x, y = np.asarray(x, float)[:, None], np.asarray(y, float)[None, :]
    return float((x > y).mean() + 0.5 * (x == y).mean())


def probability_of_improvement_ci(x, y, seed: int = 0) -> tuple[float, float, float]:
    low, high = _interval((np.asarray(x, float), np.asarray(y, float)), probability_of_improvement, seed)
    return probability_of_improvement(x, y), low, high


def curves(frame: pd.DataFrame, metric: str) -> dict[str, pd.DataFrame]:
    """variant -> (seeds x steps) table of `metric`, on the steps every run of that variant logged.

    A variant is a method plus what its sweep varies besides it (`daqn-all[autoencoder.epochs=5]`),
    so ablations of one method stay apart.
    """
    out = {}
    for variant, part in frame[frame.metric == metric].groupby("variant"):
        table = part.pivot_table(index="run", columns="step", values="value", aggfunc="last")
        out[variant] = table.dropna(axis=1)
    return out


def curve_band(table: pd.DataFrame, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds per step and its 95% bootstrap band."""
    values = table.to_numpy(float)
    mean = values.mean(axis=0)
    if len(values) < 2:
        return mean, mean, mean
    with warnings.catch_warnings():  # steps where every seed agrees give a zero-width band
        warnings.simplefilter("ignore", stats.DegenerateDataWarning)
        result = stats.bootstrap(
            (values,),
            np.mean,
            axis=0,
            confidence_level=CONFIDENCE,
            n_resamples=RESAMPLES,
            method="percentile",
            rng=np.random.default_rng(seed),
        )
    low, high = result.confidence_interval
    return mean, np.where(np.isnan(low), mean, low), np.where(np.isnan(high), mean, high)


def steps_to(table: pd.DataFrame, threshold: float) -> float:
    """First DQN step at which the mean curve over seeds reaches `threshold` (inf if it never does)."""
    mean = table.to_numpy(float).mean(axis=0)
    reached = np.flatnonzero(mean >= threshold)
    return float(table.columns[reached[0]]) if len(reached) else np.inf


def _rows(table: pd.DataFrame):
    return lambda idx: table.iloc[np.asarray(idx, dtype=int)]


def steps_to_ci(table: pd.DataFrame, threshold: float, seed: int = 0) -> tuple[float, float, float]:
    pick = _rows(table)
    idx = np.arange(len(table))
    low, high = _interval((idx,), lambda i: steps_to(pick(i), threshold), seed)
    return steps_to(table, threshold), low, high


def speedup_ci(baseline: pd.DataFrame, method: pd.DataFrame, threshold: float, seed: int = 0) -> tuple[float, float, float]:
    """steps_to(baseline) / steps_to(method) with a bootstrap interval (nan where either never gets there)."""

    def ratio(a, b):
        steps_a, steps_b = steps_to(_rows(baseline)(a), threshold), steps_to(_rows(method)(b), threshold)
        return steps_a / steps_b if np.isfinite(steps_a) and np.isfinite(steps_b) and steps_b > 0 else np.nan

    point = ratio(np.arange(len(baseline)), np.arange(len(method)))
    if np.isnan(point):
        return point, np.nan, np.nan
    low, high = _interval((np.arange(len(baseline)), np.arange(len(method))), ratio, seed)
    return point, low, high


def value_at(table: pd.DataFrame, step: int | None) -> tuple[int, np.ndarray]:
    """Each seed's value at `step` (default: the last step all seeds logged)."""
    if step is None:
        step = int(table.columns.max())
    if step not in table.columns:
        raise SystemExit(f"no evaluation at step {step}; logged steps: {list(table.columns)[:10]} …")
    return step, table[step].to_numpy(float)
