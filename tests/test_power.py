"""The verdict's intervals and power, checked by simulation (thousands of studies, no RL): the
nominal error rates hold at the seeds a study can afford, and the check can fail."""

import numpy as np
import pandas as pd
import pytest

from analysis import stats, verdict

STUDIES = 4000


def detected(differences: np.ndarray) -> np.ndarray:
    """Per simulated study (a row of paired differences): whether its t interval excludes 0."""
    found = [stats.mean_ci(row) for row in differences]
    return np.array([low > 0 or high < 0 for _, low, high in found])


def covered(differences: np.ndarray, truth: float) -> float:
    found = [stats.mean_ci(row) for row in differences]
    return float(np.mean([low <= truth <= high for _, low, high in found]))


@pytest.mark.parametrize("seeds", [5, 10, 20])
def test_the_difference_interval_holds_its_level_and_no_effect_is_seldom_called_one(seeds):
    rng = np.random.default_rng(seeds)
    normal = rng.normal(0.0, 3.0, size=(STUDIES, seeds))
    error = 1.96 * np.sqrt(0.05 * 0.95 / STUDIES)  # two standard errors of a simulated 5% rate
    assert abs(covered(normal, 0.0) - 0.95) <= max(0.015, error)
    assert detected(normal).mean() <= 0.05 + error  # "difference detected" under no effect: at most the nominal 5%


def test_a_percentile_bootstrap_of_the_mean_would_fail_the_same_check_at_five_seeds():
    rng = np.random.default_rng(1)
    samples = rng.normal(size=(1000, 5))
    draws = samples[np.arange(1000)[:, None, None], rng.integers(5, size=(1000, 1000, 5))].mean(axis=2)
    low, high = np.percentile(draws, [2.5, 97.5], axis=1)
    percentile_coverage = np.mean((low <= 0) & (high >= 0))
    assert percentile_coverage < 0.95 - 0.015 < covered(samples, 0.0)  # the old interval under-covers; t does not


@pytest.mark.parametrize("seeds", [5, 10, 20])
def test_the_minimum_detectable_effect_is_detected_as_often_as_the_power_says(seeds):
    rng = np.random.default_rng(100 + seeds)
    effect = stats.detectable(2.0, seeds)
    studies = rng.normal(effect, 2.0, size=(STUDIES, seeds))
    assert detected(studies).mean() == pytest.approx(stats.POWER, abs=0.03)
    assert stats.POWER <= stats.power(effect, 2.0, seeds) < stats.POWER + 1e-4  # the smallest such effect
    needed = stats.seeds_for(effect, 2.0)
    assert needed == seeds or (needed < seeds and stats.power(effect, 2.0, needed - 1) < stats.POWER)


def test_a_verdict_says_what_it_could_detect_and_how_many_seeds_would_decide():
    base = pd.Series([10.0, 12.0, 9.0, 14.0, 11.0, 13.0, 10.0, 12.0, 15.0, 9.0])
    method = base + pd.Series([-20.0, 15.0, 3.0, -8.0, 12.0, -5.0, 9.0, -14.0, 6.0, -4.0])
    row = {"variant": "daqn-all", "baseline": "dqn", "step": 3000, "mean": method.mean(), "baseline_mean": base.mean()}
    diff, low, high, pairs = stats.paired_difference_ci(base, method)
    spread = float(stats.paired_differences(base, method).std(ddof=1))
    row |= {"diff": diff, "diff_low": low, "diff_high": high, "pairs": pairs, "diff_sd": spread,
            "detectable": stats.detectable(spread, pairs)}  # fmt: skip
    text = verdict.sentence(row, "eval/reward")
    assert "over 10 seeds: no detectable difference; the study could detect ±" in text
    assert f"(80% power); about {stats.seeds_for(diff, spread):,} seeds would detect a difference of " in text
    few = row | {"pairs": 3, "detectable": float("nan")}
    assert verdict.sentence(few, "eval/reward").endswith("too few seeds for an interval, or to estimate power")
    assert verdict.headline(row, "eval/reward").endswith("reward at step 3000, 10 seeds: no detectable difference")
    assert verdict.headline(few, "eval/reward").endswith("3 seeds: too few seeds for an interval")  # as its sentence: no call


def test_a_named_effect_replaces_the_measured_one_and_a_zero_effect_is_one_error_line(capsys):
    from analysis import report

    base = pd.Series([10.0, 12.0, 9.0, 14.0, 11.0, 13.0])
    method = base + pd.Series([1.0, -2.0, 3.0, 0.5, -1.0, 2.0])
    diff, low, high, pairs = stats.paired_difference_ci(base, method)
    spread = float(stats.paired_differences(base, method).std(ddof=1))
    row = {"variant": "daqn-all", "baseline": "dqn", "step": 100, "mean": method.mean(), "baseline_mean": base.mean(),
           "diff": diff, "diff_low": low, "diff_high": high, "pairs": pairs, "diff_sd": spread,
           "detectable": stats.detectable(spread, pairs), "effect": 4.0}  # fmt: skip
    assert f"about {stats.seeds_for(4.0, spread):,} seeds would detect a difference of 4" in verdict.sentence(row, "eval/reward")
    with pytest.raises(SystemExit) as refused:
        report.main(["--experiment", "x", "--out", "unused", "--effect", "0"])
    assert refused.value.code == 2 and capsys.readouterr().err.startswith("error: --effect 0: it must be a positive")


def test_bca_moves_a_skewed_statistics_interval_towards_its_long_tail_and_leaves_a_symmetric_one():
    skewed = np.random.default_rng(4).lognormal(0.0, 1.0, size=20)
    mean = lambda x: np.nanmean(x[:, 0])
    _, low, high = stats.bootstrap((skewed[:, None],), mean)
    _, bca_low, bca_high = stats.bootstrap((skewed[:, None],), mean, bca=True)
    assert bca_low > low and bca_high > high  # right-skewed: the percentile interval sits too far left
    symmetric = np.linspace(-1.0, 1.0, 21)
    _, low, high = stats.bootstrap((symmetric[:, None],), mean)
    _, bca_low, bca_high = stats.bootstrap((symmetric[:, None],), mean, bca=True)
    assert bca_low == pytest.approx(low, abs=0.03) and bca_high == pytest.approx(high, abs=0.03)
