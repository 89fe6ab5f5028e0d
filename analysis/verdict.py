"""The answer of a study, per variant against the baseline (dqn): the paired difference at the
table's step (t interval), P(improvement), steps to a threshold and the speed-up (BCa bootstrap
intervals), each at 95% and rounded to what the seeds support; and one sentence per variant that says it.

With fewer than MIN_SEEDS seeds an interval would mean little: the means are given, no interval.
"""

import math
import re
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from analysis import stats, words
from analysis.paper import REPORTED
from analysis.sequential import Sequential
from daqn.study import plan

BASELINE = "dqn"
MIN_SEEDS = 5
RELATIVE_THRESHOLD = 0.9  # default threshold: this share of the best variant's mean at the table's step


def method_of(variant: str) -> str:
    """`daqn-all[autoencoder.epochs=5]` -> `daqn-all`."""
    return variant.partition("[")[0]


def order(variants) -> list[str]:
    return sorted(variants, key=lambda v: (method_of(v) != BASELINE, v))


def baseline_of(variant: str, variants) -> str | None:
    """The dqn variant `variant` is compared with: the one with the same swept values
    (`dqn[agent.lr=0.1]` for `daqn-all[agent.lr=0.1]`), else the study's only dqn variant."""
    if method_of(variant) == BASELINE:
        return None
    same = BASELINE + variant[len(method_of(variant)) :]
    candidates = [v for v in variants if method_of(v) == BASELINE]
    if same in candidates:
        return same
    return candidates[0] if len(candidates) == 1 else None


def has_baseline(variants) -> bool:
    return any(method_of(v) == BASELINE for v in variants)


@dataclass(frozen=True)
class Column:
    """One statistic of the results table, defined once: its keys in a results row (value and interval),
    the count its interval rests on (`seeds`, or `pairs` against the baseline), its short header
    (MLflow's artifact view cuts long ones) and what the legend says of it."""

    header: str
    key: str
    low: str
    high: str
    legend: str
    count: str = "seeds"
    signed: bool = False
    needs_seeds: bool = False  # no value at all below MIN_SEEDS (a share of pairs from one pair is 0 or 1: certainty)

    def fill(self, row: dict, estimate: tuple) -> None:
        row[self.key], row[self.low], row[self.high] = estimate[:3]

    def cell(self, row: dict, counts: dict[str, int]) -> str:
        if self.needs_seeds and counts[self.count] < MIN_SEEDS:
            return "–"
        return interval(_get(row, self.key), _get(row, self.low), _get(row, self.high), counts[self.count], self.signed)


MEAN = Column("mean", "mean", "ci_low", "ci_high", "over seeds")
IQM = Column("IQM", "iqm", "iqm_low", "iqm_high", "interquartile mean over seeds")
DIFF = Column(f"Δ vs {BASELINE}", "diff", "diff_low", "diff_high", f"paired difference from {BASELINE} over the seeds both ran",
              count="pairs", signed=True)  # fmt: skip
P_IMPROVE = Column("P(improve)", "p_improve", "p_low", "p_high",
                   f"probability that a seed of the variant beats one of {BASELINE} (from {MIN_SEEDS} seeds on)", count="pairs",
                   needs_seeds=True)  # fmt: skip
STEPS_TO = Column("steps to {threshold}", "steps_to", "steps_low", "steps_high",
                  "where the mean curve over seeds first reaches the threshold (descriptive)")  # fmt: skip
SPEEDUP = Column("speed-up", "speedup", "speedup_low", "speedup_high",
                 f"per seed, {BASELINE}'s steps to the threshold over the variant's: their geometric mean",
                 count="pairs")  # fmt: skip
COLUMNS = (MEAN, IQM, DIFF, P_IMPROVE, STEPS_TO, SPEEDUP)  # the table's order, between `seeds` and `paper`


@dataclass
class Study:
    """One protocol's variants, compared with its baseline."""

    protocol: str
    env: str | None
    metric: str
    tables: dict[str, pd.DataFrame]  # variant -> (seed x step)
    step: int
    threshold: float | None
    threshold_how: str
    results: pd.DataFrame = field(default_factory=pd.DataFrame)
    notes: list[str] = field(default_factory=list)  # replicates dropped, where the baseline came from
    effect: float | None = None  # the difference whose seeds to detect it the verdict names (None: the measured one)
    speedup_effect: float | None = None  # the speed-up whose seeds to detect it the verdict names (on the log ratios)
    sequential: Sequential | None = None  # a sequential study's design and looks: its differences' repeated intervals
    game: str | None = None  # the game of an env of several (MinAtar's `env.game`), when every run played the same one


def table_step(tables: dict[str, pd.DataFrame], at_step: int | None) -> int:
    """`at_step`, else the last step every variant logged."""
    if at_step is not None:
        return at_step
    common = set.intersection(*(set(t.columns) for t in tables.values()))
    if not common:
        raise SystemExit("the variants share no evaluation step: pass --at-step")
    return int(max(common))


def threshold_for(
    tables: dict[str, pd.DataFrame], step: int, threshold: float | None, env: str | None = None
) -> tuple[float | None, str]:
    """The threshold of 'steps to' and the speed-up, and how it was chosen: given, the paper's for its env
    (plan.PAPER_THRESHOLDS), else RELATIVE_THRESHOLD of the best variant's mean at the verdict's step."""
    if threshold is not None:
        return threshold, "given"
    if env in plan.PAPER_THRESHOLDS:
        return plan.PAPER_THRESHOLDS[env], "the paper's"
    best = max(stats.value_at(t, step)[1].mean() for t in tables.values())
    if not np.isfinite(best) or best <= 0:
        return None, "none (the best mean is not positive)"
    return RELATIVE_THRESHOLD * best, f"{RELATIVE_THRESHOLD:.0%} of the best variant's mean at step {step}"


def compare(study: Study) -> pd.DataFrame:
    """One row per variant: its seeds' mean and IQM at the study's step; against the baseline the
    paired difference, P(improvement) and the speed-up to the threshold, with intervals."""
    paper_metric, paper_step, paper = REPORTED.get(study.env or "", (None, None, {}))
    rows = []
    for variant in order(study.tables):
        table = study.tables[variant]
        against = baseline_of(variant, study.tables)
        baseline = study.tables[against] if against else None
        _, values = stats.value_at(table, study.step)
        row = {"variant": variant, "protocol": study.protocol, "seeds": len(values), "step": study.step}
        MEAN.fill(row, stats.mean_ci(values))
        IQM.fill(row, stats.iqm_ci(values))
        if study.threshold is not None:
            STEPS_TO.fill(row, stats.steps_to_ci(table, study.threshold))
        if baseline is not None:
            row["baseline"] = against
            _, base = stats.value_at(baseline, study.step)
            row["baseline_mean"] = base.loc[base.index.intersection(values.index)].mean()
            differences = stats.paired_differences(base, values)
            sequential = study.sequential if study.sequential is not None and study.sequential.looks else None
            if sequential is not None and sequential.design.on == "difference":  # the repeated interval: 95% over all looks
                design = sequential.design
                DIFF.fill(row, design.interval(differences, study.sequential.looks))
                decided = len(differences) >= MIN_SEEDS  # below that the verdict gives no interval
                row["decision"] = design.decision(row["diff_low"], row["diff_high"]) if decided else None
                row["sequential"], row["margin"] = design.name(len(study.sequential.looks)), design.margin
            else:
                DIFF.fill(row, stats.paired_difference_ci(base, values))
            row["pairs"] = len(differences)
            row["diff_sd"] = float(differences.std(ddof=1)) if len(differences) > 1 else math.nan
            row["detectable"] = stats.detectable(row["diff_sd"], len(differences)) if len(differences) >= MIN_SEEDS else math.nan
            row["effect"] = study.effect
            P_IMPROVE.fill(row, stats.probability_of_improvement_ci(values, base))
            if study.threshold is not None:
                fast = stats.paired_speedup(baseline, table, study.threshold)
                SPEEDUP.fill(row, (fast.value, fast.low, fast.high))
                if sequential is not None and sequential.design.on == "speedup":  # decided on the log ratios' repeated interval
                    design = sequential.design
                    middle, low, high = design.interval(fast.log_ratios, sequential.looks)
                    SPEEDUP.fill(row, (math.exp(middle), math.exp(low), math.exp(high)))
                    row["decision"] = design.decision(low, high) if fast.pairs >= MIN_SEEDS else None
                    row["sequential"], row["margin"] = design.name(len(sequential.looks)), math.exp(design.margin or 0.0)
                    row["decided_on"] = "speedup"
                row["speedup_pairs"], row["reached"], row["baseline_reached"] = (
                    fast.pairs,
                    fast.variant_reached,
                    fast.baseline_reached,
                )
                spread = float(fast.log_ratios.std(ddof=1)) if fast.pairs > 1 else math.nan
                if fast.pairs >= MIN_SEEDS:  # sized on the log ratios, as the difference is on the differences
                    row["speedup_detectable"] = math.exp(stats.detectable(spread, fast.pairs))
                    wanted = study.speedup_effect or (fast.value if fast.low <= 1 <= fast.high else None)
                    if wanted is not None and wanted != 1:
                        row["speedup_wanted"], row["speedup_seeds_for"] = wanted, stats.seeds_for(math.log(wanted), spread)
                row["threshold"] = study.threshold
                earlier = {r["variant"]: r for r in rows}  # the baseline's row comes first (`order`)
                row["baseline_steps_to"] = earlier[against].get("steps_to", math.nan) if against in earlier else math.nan
        if paper_metric == study.metric and method_of(variant) in paper:
            row["paper"], row["paper_step"] = paper[method_of(variant)], paper_step
        rows.append(row)
    return pd.DataFrame(rows)


def _number(value: float, digits: int, signed: bool = False) -> str:
    text = f"{value:+.{digits}f}" if signed else f"{value:.{digits}f}"
    return text.replace("-", "−")


def interval(value: float, low: float, high: float, n: int, signed: bool = False) -> str:
    """`value [low, high]` rounded to the interval's width; with too few seeds the value alone."""
    if not np.isfinite(value):
        return "not reached" if value == np.inf else "–"
    if n < MIN_SEEDS or not (np.isfinite(low) and np.isfinite(high)):
        return _number(value, stats.decimals(math.nan, value), signed)
    digits = stats.decimals((high - low) / 2, value)
    return f"{_number(value, digits, signed)} [{_number(low, digits)}, {_number(high, digits)}]"


def compared(results: pd.DataFrame) -> list[dict]:
    """The results' rows of variants compared with a baseline (the baseline's own row has none)."""
    return [r for r in results.to_dict("records") if isinstance(r.get("baseline"), str)]


def level(threshold: float) -> str:
    """A threshold as the verdict writes it: to the digits its own value shows."""
    return _number(threshold, stats.decimals(math.nan, threshold))


TOO_FEW = "too few seeds for an interval"


def _seeds(n: int) -> str:
    return f"{n} seed{'s' if n != 1 else ''}"


def _pairs(row: dict) -> int:
    return 0 if math.isnan(_get(row, "pairs")) else int(_get(row, "pairs"))


def _get(row: dict, key: str) -> float:
    value = row.get(key, math.nan)
    return math.nan if value is None or (isinstance(value, float) and math.isnan(value)) else float(value)


UNDECIDED = "undecided (too few seeds)"


def call(row: dict) -> str:
    """A variant's call against its baseline, as its sentence makes it: better, worse, equivalent, no difference,
    or, under MIN_SEEDS pairs (the verdict then gives no interval) or without an interval, UNDECIDED."""
    pairs, low, high = _get(row, "pairs"), _get(row, "diff_low"), _get(row, "diff_high")
    if math.isnan(pairs) or pairs < MIN_SEEDS or math.isnan(low) or math.isnan(high):
        return UNDECIDED
    if low > 0:
        return "better"
    if high < 0:
        return "worse"
    if row.get("decision") == "equivalent" and isinstance(row.get("margin"), float) and row.get("decided_on") != "speedup":
        return "equivalent"
    return "no difference"


def sentence(row: dict, metric: str) -> str:
    """One variant's answer, e.g.
    `daqn-all vs dqn: +4.1 [−8.0, 15.9] reward at step 3000 over 10 seeds: no detectable difference`."""
    pairs = _pairs(row)
    head = f"{row['variant']} vs {row['baseline']}: "
    unit = f"{words.in_sentence(metric)} at step {row['step']} over {_seeds(pairs)}"
    diff, low, high = _get(row, "diff"), _get(row, "diff_low"), _get(row, "diff_high")
    if pairs < MIN_SEEDS:
        mean, base = row["mean"], _get(row, "baseline_mean")
        means = f"{interval(mean, math.nan, math.nan, pairs)} vs {interval(base, math.nan, math.nan, pairs)}"
        return f"{head}{means} ({interval(diff, math.nan, math.nan, pairs, signed=True)}) {unit}: {TOO_FEW}, or to estimate power"
    text = f"{head}{interval(diff, low, high, pairs, signed=True)} {unit}: {judgement(row)}" + power_clause(row, low, high)
    if np.isfinite(_get(row, "p_improve")):
        text += f"; P(improvement) {P_IMPROVE.cell(row, {'pairs': pairs})}"
    text += reach_clause(row)
    return text + speedup_clause(row)


def judgement(row: dict) -> str:
    """A variant's call against its baseline in words (its sentence's), e.g. `better than dqn`."""
    made = call(row)
    if made in ("better", "worse"):
        said = f"{made} than {row['baseline']}"
    elif made == "equivalent":
        said = f"equivalent to {row['baseline']} within ±{row['margin']:g}"
    elif made == UNDECIDED:
        said = made
    else:
        said = "no detectable difference"
    if isinstance(row.get("sequential"), str) and row.get("decided_on") != "speedup":
        said += f" ({row['sequential']})"
    return said


def headline(row: dict, metric: str) -> str:
    """A variant's answer in one short line, for the experiment's index of its studies: the paired difference and
    its call, and the speed-up where the seeds give it an interval (the power, the reach and how many seeds got
    there are the full sentence's, in the parent run), e.g.
    `daqn-all vs dqn: +4.1 [−8.0, 15.9] reward at step 3000, 10 seeds: no detectable difference`."""
    pairs = _pairs(row)
    diff, low, high = _get(row, "diff"), _get(row, "diff_low"), _get(row, "diff_high")
    head = f"{row['variant']} vs {row['baseline']}: {interval(diff, low, high, pairs, signed=True)} "
    head += f"{words.in_sentence(metric)} at step {row['step']}, {_seeds(pairs)}: "
    if pairs < MIN_SEEDS:  # as its sentence says: no call without an interval
        return head + TOO_FEW
    text = head + judgement(row)
    speedup, speedup_pairs = _get(row, "speedup"), _get(row, "speedup_pairs")
    if np.isfinite(speedup) and np.isfinite(speedup_pairs) and speedup_pairs >= MIN_SEEDS:
        text += f"; {as_fast(row, int(speedup_pairs))}"
    return text


def calls(results: pd.DataFrame) -> str:
    """Every variant's call against its baseline in one line, e.g. `daqn-all: better than dqn; first-layer-all: no
    detectable difference`: what a collapsed index shows of a study."""
    return "; ".join(f"{r['variant']}: {judgement(r)}" for r in compared(results)) or "nothing to compare"


def as_fast(row: dict, pairs: int) -> str:
    """The speed-up to the threshold with its interval over `pairs` seeds, e.g. `1.12 [0.83, 1.51]× as fast to 228`."""
    shown = interval(_get(row, "speedup"), _get(row, "speedup_low"), _get(row, "speedup_high"), pairs)
    return f"{shown}× as fast to {level(row['threshold'])}"


def speedup_clause(row: dict) -> str:
    """The paired speed-up to the threshold (stats.SPEEDUP_METHOD) and how many seeds of each side got there: a
    seed that never does is in the estimate, at its last step, and the reader is told how many there are."""
    speedup, pairs = _get(row, "speedup"), _get(row, "speedup_pairs")
    if not (np.isfinite(speedup) and np.isfinite(pairs) and pairs):
        return ""
    pairs = int(pairs)
    reached = int(row["reached"]), int(row["baseline_reached"])
    text = f"; {as_fast(row, pairs)} (geometric mean of the {pairs} seeds' ratios"
    detectable = _get(row, "speedup_detectable")
    if np.isfinite(detectable):
        text += f"; the study could detect {detectable:.2f}× ({stats.POWER:.0%} power)"
        wanted, seeds = _get(row, "speedup_wanted"), _get(row, "speedup_seeds_for")
        if np.isfinite(wanted):
            shown_seeds = f"{int(seeds)} seeds would detect" if np.isfinite(seeds) else "no affordable study detects"
            text += f", {shown_seeds} {wanted:.2f}×"
    if row.get("decided_on") == "speedup":  # a sequential study that decides on the speed-up says what it decided
        text += f"; repeated interval ({row['sequential']}): " + {
            "difference": "faster" if _get(row, "speedup_low") > 1 else "slower",
            "equivalent": f"as fast within {_get(row, 'margin'):.3g}×",
        }.get(str(row.get("decision")), "undecided")
    if min(reached) < pairs:
        return (
            text + f"; reached by {reached[0]} of {pairs} seeds, {row['baseline']}'s by {reached[1]}: "
            "the others count at their last step)"
        )
    return text + ")"


def reach_clause(row: dict) -> str:
    """Where one side never reaches the threshold (in the mean curve over its seeds), the verdict says so: no speed-up
    exists to give."""
    mine, theirs = _get(row, "steps_to"), _get(row, "baseline_steps_to")
    if math.isnan(mine) or math.isnan(theirs) or (np.isfinite(mine) and np.isfinite(theirs)):
        return ""
    shown = level(row["threshold"])
    if np.isfinite(theirs):
        return f"; never reaches the threshold {shown} ({row['baseline']} does, at step {theirs:,.0f})"
    if np.isfinite(mine):
        return f"; reaches the threshold {shown} at step {mine:,.0f}, which {row['baseline']} never does"
    return f"; neither reaches the threshold {shown}"


def power_clause(row: dict, low: float, high: float) -> str:
    """What the study could have seen (stats.POWER_METHOD): the smallest difference it detects at its seeds
    and, where it saw none, the seeds that would detect the difference it measured."""
    detectable, diff = _get(row, "detectable"), _get(row, "diff")
    if not np.isfinite(detectable):
        return "" if _get(row, "diff_sd") == 0 else "; too few seeds to estimate power"
    digits = stats.decimals((high - low) / 2, diff)
    text = f"; the study could detect ±{_number(detectable, digits)} ({stats.POWER:.0%} power)"
    effect = _get(row, "effect")
    if low <= 0 <= high or np.isfinite(effect):  # what would decide it: the measured difference, or the one named
        wanted = effect if np.isfinite(effect) else diff
        needed = stats.seeds_for(wanted, _get(row, "diff_sd"))
        size = _number(abs(wanted), digits)
        text += (
            f"; about {needed:,} seeds would detect a difference of {size}"
            if needed
            else "; no number of seeds detects a zero difference"
        )
    return text


def block(study: Study) -> str:
    """The verdict as markdown: a line per variant against the baseline, then how it was read."""
    lines = [sentence(r, study.metric) for r in compared(study.results)]
    if not has_baseline(study.tables):
        lines = [f"no {BASELINE} runs of this protocol to compare with"]
    elif not lines:
        lines = [f"only {BASELINE} ran: nothing to compare with it"]
    header = f"**Verdict** on {words.env_name(study.env, study.game)}, `{study.metric}` (protocol `{study.protocol[:8]}`):"
    how = [
        "differences are paired by seed (the seeds share their test episodes and starting Q-network); intervals are 95%, "
        f"given from {MIN_SEEDS} seeds on: means and differences by {stats.MEAN_METHOD}, speed-ups by a t interval on "
        f"the seeds' log ratios, IQM and P(improvement) by {stats.BCA}; {stats.POWER:.0%} power: " + stats.POWER_METHOD,
    ]
    if MIN_SEEDS <= min((int(t.shape[0]) for t in study.tables.values()), default=0) < stats.ROUGH_BELOW:
        how.append(stats.ROUGH)  # below MIN_SEEDS the verdict prints no interval to be rough
    if study.sequential is not None:
        how.insert(0, f"a sequential study: {study.sequential.sentence()}; its differences' intervals are repeated confidence "
                   "intervals on each look's boundary (Jennison & Turnbull), 95% over all its looks together, "
                   "whenever it stopped")  # fmt: skip
    if study.threshold is not None:
        how.append(f"threshold {level(study.threshold)} ({study.threshold_how}); steps to it: {stats.STEPS_TO_METHOD}")
        how.append(f"speed-up: {stats.SPEEDUP_METHOD}")
    return "\n".join([header, *(f"- {line}" for line in lines), "", *(f"_{line}_  " for line in how + study.notes)]) + "\n"


def markdown_table(study: Study) -> str:
    """The results table (its columns: COLUMNS), with a legend below it."""
    threshold = "" if study.threshold is None else level(study.threshold)
    columns = [c for c in COLUMNS if threshold or c is not STEPS_TO]
    header = ["variant", "seeds", *(c.header.format(threshold=threshold) for c in columns), "paper"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in study.results.to_dict("records"):
        counts = {"seeds": int(r["seeds"]), "pairs": int(_get(r, "pairs")) if not math.isnan(_get(r, "pairs")) else 0}
        paper = _get(r, "paper")
        cells = [r["variant"], str(counts["seeds"]), *(c.cell(r, counts) for c in columns)]
        cells.append(f"{paper:g} @ {int(r['paper_step'])}" if not math.isnan(paper) else "–")
        lines.append("| " + " | ".join(cells) + " |")
    meanings = ". ".join(f"{c.header.format(threshold='').strip()}: {c.legend}" for c in columns)
    legend = (
        f"\n`{study.metric}` at step {study.step}. {meanings}. [a, b]: 95% interval (means and differences: t; speed-ups: t "
        f"on the seeds' log ratios; the rest: BCa bootstrap), from {MIN_SEEDS} seeds on. "
        "paper: the paper's value at its step.\n"
    )
    return "\n".join(lines) + "\n" + legend


def summary_metrics(study: Study, prefixed: frozenset[str] | set[str] = frozenset()) -> dict[str, float]:
    """Per variant: mean, IQM, paired difference (with its interval's ends, `diff_lo` and `diff_hi`, from
    MIN_SEEDS pairs on), P(improvement) (from MIN_SEEDS pairs on) and the speed-up (its interval's ends likewise);
    and `<variant>/seeds`. Exact: MLflow's own comparison views show them, so only the text rounds.
    Variants in `prefixed` (found in several protocols) are named `<protocol>/<variant>`."""
    out: dict[str, float] = {}
    for r in study.results.to_dict("records"):
        name = (f"{study.protocol[:8]}/" if r["variant"] in prefixed else "") + metric_name(r["variant"])
        out[f"{name}/{study.metric}"] = float(r["mean"])
        out[f"{name}/iqm"] = float(r["iqm"])
        out[f"{name}/seeds"] = float(r["seeds"])
        if not math.isnan(_get(r, "diff")):
            out[f"{name}/diff_vs_{BASELINE}"] = _get(r, "diff")
            low, high = _get(r, "diff_low"), _get(r, "diff_high")
            if _get(r, "pairs") >= MIN_SEEDS:  # below that no interval and no P(improvement), as in the table
                out[f"{name}/p_improve"] = _get(r, "p_improve")
                if np.isfinite(low) and np.isfinite(high):  # the runs table shows the interval
                    out[f"{name}/diff_lo"], out[f"{name}/diff_hi"] = low, high
        if np.isfinite(_get(r, "speedup")):  # the paired speed-up to the threshold, as the verdict gives it
            out[f"{name}/speedup"] = _get(r, "speedup")
            if _get(r, "speedup_pairs") >= MIN_SEEDS and np.isfinite(_get(r, "speedup_low")):
                out[f"{name}/speedup_lo"], out[f"{name}/speedup_hi"] = _get(r, "speedup_low"), _get(r, "speedup_high")
    return out


def metric_name(text: str) -> str:
    """`text` within MLflow's metric-name characters (a variant's brackets and commas are not)."""
    return re.sub(r"[^\w./\- ]", "_", text)
