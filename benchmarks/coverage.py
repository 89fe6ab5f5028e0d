"""Coverage of the verdict's intervals, by simulation: at 5, 10 and 20 seeds, on normal, skewed and
bimodal scores, how often each interval the verdict prints holds the true value it estimates.

    python -m benchmarks.coverage [--studies 400] [--resamples 1000] [--out coverage.csv]

The intervals are analysis.stats' own functions: the paired mean difference (t), IQM and
P(improvement) (BCa, beside the percentile bootstrap they replaced) and the speed-up to a
threshold: the verdict's, the geometric mean of the seeds' paired ratios with a t interval on their logs
(stats.paired_speedup), beside the ratio of the mean curves' crossings with a BCa bootstrap it replaced.
The speed-up's cells draw each seed's steps to the threshold (a curve rising linearly to it at that step):
log-normal, skewed (a log-scale lognormal), and with a share of seeds that never get there within the run
("censored": counted at the last step, the quantity the verdict then estimates). The truths come from a
million draws of each distribution. A bootstrap here draws
`--resamples` (the verdict draws stats.RESAMPLES); the coverage of `--studies` studies has a
standard error of about 1 point at 400.
"""

import argparse
import time
from collections.abc import Callable

import numpy as np
import pandas as pd

from analysis import stats

SEEDS = (5, 10, 20)
TRUTH_DRAWS = 1_000_000


def normal(rng: np.random.Generator, size) -> np.ndarray:
    return rng.normal(0.0, 1.0, size)


def skewed(rng: np.random.Generator, size) -> np.ndarray:
    """Lognormal (sigma 1): most seeds modest, a few far above, as returns often are."""
    return rng.lognormal(0.0, 1.0, size)


def bimodal(rng: np.random.Generator, size) -> np.ndarray:
    """A third of the seeds fail (around 0), the rest learn (around 4): the RL study's usual mixture."""
    return np.where(rng.random(size) < 1 / 3, rng.normal(0.0, 0.5, size), rng.normal(4.0, 0.5, size))


SHAPES: dict[str, Callable] = {"normal": normal, "skewed": skewed, "bimodal": bimodal}
SPEED = 1.5  # the method's true speed-up in the speed-up cells
SHIFT = 0.5  # the method's scores: the baseline's shape moved by this much


def percentile_iqm(values):
    return stats.bootstrap((stats._runs(values),), lambda x: stats.iqm(stats.present(x[:, 0])))


def percentile_improvement(x, y):
    improvement = lambda a, b: stats.probability_of_improvement(stats.present(a[:, 0]), stats.present(b[:, 0]))
    return stats.bootstrap((stats._runs(x), stats._runs(y)), improvement)


STEPS = np.linspace(0, 1000, 21)
THRESHOLD = 1.0


def crossing_steps(rng: np.random.Generator, luck: int, shape: str, seeds: int, speed: float = 1.0) -> np.ndarray:
    """Each seed's steps to the threshold: log 300, plus the seed's own difficulty (drawn from `luck`, so that the
    two methods' seed i share it: paired), plus noise of the shape drawn from `rng`, over `speed`. `censored`: a fifth
    of the seeds take 4 times as long, most of them past the run's 1,000 steps."""
    difficulty = np.random.default_rng(luck).normal(0.0, 0.4, seeds)
    skewed_noise = shape == "skewed"  # a lognormal's, centred: mean 0, a long right tail
    noise = 0.3 * (rng.lognormal(0.0, 1.0, seeds) - np.exp(0.5)) if skewed_noise else rng.normal(0.0, 0.3, seeds)
    steps = np.exp(np.log(300.0) + difficulty + noise) / speed
    if shape == "censored":
        steps = np.where(rng.random(seeds) < 0.2, 4 * steps, steps)
    return steps


def ramps(steps_to: np.ndarray) -> pd.DataFrame:
    """Curves that rise linearly from 0 to THRESHOLD at each seed's step (and on, to 1.5 times it)."""
    return pd.DataFrame(np.minimum(np.outer(1 / steps_to, STEPS), 1.5) * THRESHOLD, columns=STEPS)


def mean_curve_speedup_ci(baseline: pd.DataFrame, method: pd.DataFrame, threshold: float, seed: int = 0):
    """The estimator the verdict used before: the ratio of the mean curves' crossings, a paired BCa bootstrap."""
    steps = baseline.columns.to_numpy(float)

    def ratio(both: np.ndarray) -> float:
        steps_a, steps_b = (stats._steps_to(both[:, 0, :, k], steps, threshold) for k in (0, 1))
        return steps_a / steps_b if np.isfinite(steps_a) and np.isfinite(steps_b) and steps_b > 0 else np.nan

    both = np.stack([baseline.to_numpy(float), method.to_numpy(float)], axis=-1)[:, None]  # seeds × 1 × steps × 2
    point = ratio(both)
    return (point, np.nan, np.nan) if np.isnan(point) else stats.bootstrap((both,), ratio, seed, bca=True)


def speedup_cell(shape: str, seeds: int, studies: int, rng: np.random.Generator) -> dict[str, float]:
    """The coverage of the speed-up's intervals, new and old, over `studies` studies of `seeds` paired seeds. The new
    one's truth is the geometric mean of the paired ratios with steps past the run counted at its end (what it
    estimates); the old one's, the ratio of the population's mean curves' crossings."""
    last, many = STEPS[-1], TRUTH_DRAWS // 10
    base, ours = (crossing_steps(rng, 1, shape, many, speed) for speed in (1.0, SPEED))
    truths = {
        "speed-up, per-seed ratios (t on logs)": float(np.exp(np.mean(np.log(np.minimum(base, last) / np.minimum(ours, last))))),
        "speed-up, mean curves (BCa, before)": stats.steps_to(ramps(base[:20_000]), THRESHOLD)
        / stats.steps_to(ramps(ours[:20_000]), THRESHOLD),
    }
    hits = dict.fromkeys(truths, 0)
    for study in range(studies):
        luck = int(rng.integers(2**32))
        baseline, method = (ramps(crossing_steps(rng, luck, shape, seeds, speed)) for speed in (1.0, SPEED))
        fast = stats.paired_speedup(baseline, method, THRESHOLD)
        intervals = {
            "speed-up, per-seed ratios (t on logs)": (fast.value, fast.low, fast.high),
            "speed-up, mean curves (BCa, before)": mean_curve_speedup_ci(baseline, method, THRESHOLD, study),
        }
        for name, (_, low, high) in intervals.items():
            hits[name] += bool(low <= truths[name] <= high)
    return {name: hits[name] / studies for name in truths}


def cell(draw: Callable, seeds: int, studies: int, rng: np.random.Generator) -> dict[str, float]:
    """The coverage of each interval over `studies` simulated studies of `seeds` seeds."""
    population = draw(rng, TRUTH_DRAWS)
    middle = stats.iqm(population)
    improvement = float(np.mean(rng.permutation(population + SHIFT) > population))  # one truth for both intervals
    truths = {
        "mean difference (t)": SHIFT,
        "IQM (BCa)": middle,
        "IQM (percentile)": middle,
        "P(improvement) (BCa)": improvement,
        "P(improvement) (percentile)": improvement,
    }
    hits = dict.fromkeys(truths, 0)
    for study in range(studies):
        base = draw(rng, seeds)
        ours = draw(rng, seeds) + SHIFT
        intervals = {
            "mean difference (t)": stats.mean_ci(ours - base),
            "IQM (BCa)": stats.iqm_ci(base, seed=study),
            "IQM (percentile)": percentile_iqm(base),
            "P(improvement) (BCa)": stats.probability_of_improvement_ci(ours, base, seed=study),
            "P(improvement) (percentile)": percentile_improvement(ours, base),
        }
        for name, (_, low, high) in intervals.items():
            hits[name] += bool(low <= truths[name] <= high)
    return {name: hits[name] / studies for name in truths}


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.coverage", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--studies", type=int, default=400)
    parser.add_argument("--resamples", type=int, default=1000)
    parser.add_argument("--out", default=None, help="a CSV of the table")
    args = parser.parse_args(argv)
    stats.RESAMPLES = args.resamples
    rows = []
    rng = np.random.default_rng(2026)
    for shape, draw in SHAPES.items():
        for seeds in SEEDS:
            started = time.monotonic()
            for interval, coverage in cell(draw, seeds, args.studies, rng).items():
                rows.append({"interval": interval, "shape": shape, "seeds": seeds, "coverage": coverage})
            print(f"{shape}, {seeds} seeds: {time.monotonic() - started:.0f} s", flush=True)
    for shape in ("normal", "skewed", "censored"):
        for seeds in SEEDS:
            for interval, coverage in speedup_cell(shape, seeds, args.studies, rng).items():
                rows.append({"interval": interval, "shape": f"steps {shape}", "seeds": seeds, "coverage": coverage})
    table = pd.DataFrame(rows).pivot_table(index="interval", columns=["shape", "seeds"], values="coverage")
    print(f"\nCoverage of nominal 95% intervals, {args.studies} studies per cell "
          f"(standard error {100 * np.sqrt(0.95 * 0.05 / args.studies):.1f} points):\n")  # fmt: skip
    print((100 * table).round(1).to_string())
    if args.out:
        table.to_csv(args.out)
    return table


if __name__ == "__main__":
    main()
