"""Coverage of the verdict's intervals, by simulation: at 5, 10 and 20 seeds, on normal, skewed and
bimodal scores, how often each interval the verdict prints holds the true value it estimates.

    python -m benchmarks.coverage [--studies 400] [--resamples 1000] [--out coverage.csv]

The intervals are analysis.stats' own functions: the paired mean difference (t), IQM and
P(improvement) (BCa, beside the percentile bootstrap they replaced) and the speed-up to a
threshold (BCa). The truths come from a million draws of each distribution. A bootstrap here draws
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
SHIFT = 0.5  # the method's scores: the baseline's shape moved by this much


def percentile_iqm(values):
    return stats.bootstrap((stats._runs(values),), lambda x: stats.iqm(stats.present(x[:, 0])))


def percentile_improvement(x, y):
    improvement = lambda a, b: stats.probability_of_improvement(stats.present(a[:, 0]), stats.present(b[:, 0]))
    return stats.bootstrap((stats._runs(x), stats._runs(y)), improvement)


STEPS = np.linspace(0, 1000, 11)


def curves(rng: np.random.Generator, draw: Callable, seeds: int, speed: float) -> pd.DataFrame:
    """Learning curves 1 - exp(-step * rate / 200) whose rate per seed is |a draw of the shape| + 0.2, times `speed`."""
    rates = (np.abs(draw(rng, seeds)) + 0.2) * speed
    return pd.DataFrame(1 - np.exp(-np.outer(rates, STEPS) / 200), columns=STEPS)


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
    threshold = 0.6
    big = 200_000
    truths["speed-up (BCa)"] = stats.steps_to(curves(rng, draw, big, 1.0), threshold) / stats.steps_to(
        curves(rng, draw, big, 1.5), threshold
    )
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
            "speed-up (BCa)": stats.speedup_ci(curves(rng, draw, seeds, 1.0), curves(rng, draw, seeds, 1.5), threshold, study),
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
    table = pd.DataFrame(rows).pivot_table(index="interval", columns=["shape", "seeds"], values="coverage")
    print(f"\nCoverage of nominal 95% intervals, {args.studies} studies per cell "
          f"(standard error {100 * np.sqrt(0.95 * 0.05 / args.studies):.1f} points):\n")  # fmt: skip
    print((100 * table).round(1).to_string())
    if args.out:
        table.to_csv(args.out)
    return table


if __name__ == "__main__":
    main()
