"""What a study's sweep will run, checked before anything runs: a sequential study's design
(`study.until`, `study.batch`, `study.max_seeds`, `study.spending`, `analysis.margin`) and its looks.

Both the sweep's parent run (which records the design) and the sweeper (which runs it batch by
batch) read it from here.
"""

import math

from omegaconf import DictConfig

from daqn.errors import ConfigError

UNTIL = ("decided",)
# Tags on a sweep's parent run that its report reads (analysis/report.py)
SEQUENTIAL_TAG = "sequential"  # JSON: the design below, the seed counts of its looks so far, and why it stopped
EFFECT_TAG = "analysis.effect"  # a difference (`10.0`) or a speed-up (`1.25x`)
THRESHOLD_TAG = "analysis.threshold"  # the steps-to and speed-up threshold, where the sweep names one
# The paper's own thresholds: on the camera game its claim is "about 2.5x faster to 90% wins". Other envs have none:
# their threshold is analysis.threshold, else 90% of the best variant's mean at the verdict's step (analysis.verdict).
PAPER_THRESHOLDS = {"rps": 0.9}
SPENDING = ("obrien_fleming", "pocock")  # analysis.sequential.SPENDING: the boundaries it computes
ALPHA = 0.05


def sequential_design(config: DictConfig) -> dict | None:
    """The sequential design `config` asks for (None: a plain sweep of every job), checked; each bad value
    is a ConfigError naming it and what is valid."""
    study = config.study
    if study.until is None:
        return None
    if study.until not in UNTIL:
        raise ConfigError(f"study.until={study.until}; valid: {', '.join(UNTIL)} (or null: every job of the sweep)")
    if any(o.partition("=")[0].lstrip("+~") == "seed" for o in config.hydra.overrides.task):
        raise ConfigError(
            f"study.until={study.until} draws the seeds itself, 0 to study.max_seeds - 1 in batches of study.batch: "
            "drop the seed=... override"
        )
    batch, most, given = int(study.batch), int(study.max_seeds), config.analysis.margin
    ratio = speedup_ratio(given)  # a speed-up's margin: a ratio, `1.1x`
    on = "difference" if ratio is None else "speedup"
    margin = given if ratio is None else ratio
    if batch < 2:
        raise ConfigError(f"study.batch={batch}: a look needs at least 2 seeds")
    if most < batch:
        raise ConfigError(f"study.max_seeds={most} is below the first batch (study.batch={batch})")
    if study.spending not in SPENDING:
        raise ConfigError(f"study.spending={study.spending}; valid: {', '.join(SPENDING)}")
    if on == "speedup" and not (math.isfinite(margin) and margin > 1):
        raise ConfigError(f"analysis.margin={given}: a speed-up's margin is a ratio above 1, e.g. analysis.margin=1.1x")
    if on == "difference" and margin is not None and not (math.isfinite(_number(margin)) and _number(margin) > 0):
        raise ConfigError(f"analysis.margin={given}: it must be a positive difference in the metric, e.g. analysis.margin=10")
    return {
        "batch": batch,
        "max_seeds": most,
        "spending": str(study.spending),
        # a speed-up study decides on the seeds' log ratios (analysis.stats.paired_speedup): its margin is a log too
        "margin": None if margin is None else (math.log(margin) if on == "speedup" else float(margin)),
        "alpha": ALPHA,
        "on": on,
    }


def effect(config: DictConfig) -> float | str | None:
    """`analysis.effect`: a positive difference in the metric, or a speed-up (`1.25x`, a ratio above 1: the
    verdict sizes a study for it on the seeds' log ratios); None: the verdict uses the measured one."""
    value = config.analysis.effect
    if value is None:
        return None
    ratio = speedup_ratio(value)
    if ratio is not None:
        if not (math.isfinite(ratio) and ratio > 1):
            raise ConfigError(f"analysis.effect={value}: a speed-up is a ratio above 1, e.g. analysis.effect=1.25x")
        return f"{ratio:g}x"
    number = _number(value)
    if not (math.isfinite(number) and number > 0):
        raise ConfigError(
            f"analysis.effect={value}: it must be a positive difference in the metric (e.g. analysis.effect=10) or a "
            "speed-up (e.g. analysis.effect=1.25x)"
        )
    return number


def threshold(config: DictConfig) -> float | None:
    """`analysis.threshold`, checked; None: the verdict's own, the paper's for its env (PAPER_THRESHOLDS, which the
    verdict names as the paper's, not as given) or relative to the best variant."""
    value = config.analysis.get("threshold")
    if value is None:
        return None
    number = _number(value)
    if not math.isfinite(number):
        raise ConfigError(f"analysis.threshold={value}: it must be a number in the metric, e.g. analysis.threshold=195")
    return number


def speedup_ratio(value: object) -> float | None:
    """The ratio of a speed-up written `1.25x` (nan where the number does not read); None for anything else (a
    difference in the metric)."""
    if not (isinstance(value, str) and value.strip().lower().endswith("x")):
        return None
    return _number(value.strip()[:-1])


def _number(value: object) -> float:
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan


def looks(design: dict) -> list[int]:
    """The seed counts after which a sequential study looks: every batch, and its budget."""
    return sorted({*range(design["batch"], design["max_seeds"] + 1, design["batch"]), design["max_seeds"]})
