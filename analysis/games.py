"""A method against dqn across several games (MinAtar's five), in rliable's style: per game the paired
difference with its interval, across games normalised scores aggregated by IQM with a stratified
bootstrap interval, and the probability of improvement.

python -m analysis.games --experiment daqn-minatar --parent RUN_ID --out reports/minatar [--measure training] [--reference F]

Two measures: `greedy` (default), the greedy test return of the run's headline metric, and
`training`, the mean return of the last 100 training episodes (`train/return_last100`: the
behaviour policy, exploration on), the measure MinAtar's published figures plot. The tables say which.

Each game is its own protocol (tag `protocol`; the game is the run's `env.id`), and each replicate
counts once, as its newest finished run (analysis.frame). A score is normalised per game between the
random policy (0), as each DQN run logged it at step 0 (`random/<metric>`: its own evaluator on its own
test episodes; the analysis reads MLflow and plays no game), and a reference (1):
`--reference`, a JSON file {env id: score} (or with its scores under "scores", as
analysis/references/minatar_dqn.json: MinAtar's published DQN, the default for `--measure training`
on the full 5M-frame protocol), or by default the best method's mean over seeds at the table's step. The bootstrap resamples
the seeds within each game, each variant on its own (rliable's stratified bootstrap), its intervals BCa.
"""

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

# What a table can measure: the greedy test return (the headline metric), or MinAtar's published measure, the mean
# return of the last 100 training episodes that every DQN run logs at its evaluations (daqn.dqn.state.RECENT_RETURN).
MEASURES = {"greedy": None, "training": "train/return_last100"}


from analysis import command_parser


def options() -> argparse.ArgumentParser:
    parser = command_parser("python -m analysis.games", __doc__, "the table")
    parser.add_argument("--metric", default=None, help="the greedy measure's metric (default: the env's headline metric)")
    parser.add_argument(
        "--measure", default="greedy", choices=list(MEASURES),
        help="greedy: the test return (default); training: the last 100 training episodes' mean return, MinAtar's published",
    )  # fmt: skip
    parser.add_argument("--reference", type=Path, default=None, help="JSON {env id: score} for 1 (default: the best method here)")
    parser.add_argument("--out", required=True, help="folder for the table and figure")
    parser.add_argument("--tracking-uri", default=None)
    return parser


if __name__ == "__main__":  # --help and a bad flag answer before the imports below, which take seconds on a busy machine
    options().parse_args()


import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import mlflow
import numpy as np
import pandas as pd

from analysis import frame as frames
from analysis import report as reports
from analysis import stats
from analysis.verdict import BASELINE, MIN_SEEDS, order
from daqn.study.naming import random_metric
from daqn.tracking import store

BEST_HERE = "the best method's mean here"
MEASURED = {False: "the greedy test return", True: "the mean return of the last 100 training episodes (exploration on)"}
PUBLISHED = Path(__file__).parent / "references" / "minatar_dqn.json"
AGGREGATE_COLUMNS = ["variant", "iqm", "iqm_low", "iqm_high", "p_improve", "p_low", "p_high"]


def game_of(run) -> str:
    return run.data.params.get("env.id", run.data.tags.get("env", "?"))


def short(game: str) -> str:
    """A game's id as a table shows it: daqn/MinAtar-Breakout-v0 -> Breakout."""
    return game.rpartition("/")[2].removeprefix("MinAtar-").removesuffix("-v0")


@dataclass
class Games:
    """Final scores (game, variant, seed, value) at each game's last common step, and their anchors."""

    scores: pd.DataFrame
    steps: dict[str, int]
    floor: dict[str, float]  # game -> the random policy's mean score
    top: dict[str, float]  # game -> the reference score
    reference: str  # where `top` comes from
    metric: str

    def unscaled(self) -> list[str]:
        """Games whose reference does not beat the random policy: no scale to normalise them by."""
        return sorted(g for g in self.steps if not self.top[g] > self.floor[g])

    def normalised(self) -> pd.DataFrame:
        """Scores on the scaled games, random 0 and the reference 1."""
        scores = self.scores[~self.scores.game.isin(self.unscaled())]
        floor = scores.game.map(self.floor).astype(float)  # typed: an empty selection would map to text
        return scores.assign(value=(scores.value - floor) / (scores.game.map(self.top).astype(float) - floor))


def finals(client, runs: list, metric: str, scope: str | None) -> tuple[pd.DataFrame, dict[str, int]]:
    """Each run's `metric` at its game's last step that every run of the game logged."""
    rows, steps = [], {}
    by_game: dict[str, list] = {}
    for run in runs:
        by_game.setdefault(game_of(run), []).append(run)
    for game, found in sorted(by_game.items()):
        protocols = {frames.protocol_of(r) for r in found}
        if len(protocols) > 1:
            raise SystemExit(f"{game} has runs of {len(protocols)} protocols ({', '.join(sorted(protocols))}); choose one study")
        tables = stats.curves(frames.histories(client, found, [metric], scope), metric)
        if BASELINE not in tables:
            raise SystemExit(f"{game} has no {BASELINE} runs to compare with")
        common = set.intersection(*(set(t.columns) for t in tables.values()))
        steps[game] = int(max(common))
        for variant, table in tables.items():
            rows += [(game, variant, int(seed), float(v)) for seed, v in table[steps[game]].items()]
    return pd.DataFrame(rows, columns=["game", "variant", "seed", "value"]), steps


def random_floor(runs: list, metric: str) -> float:
    """The uniformly random policy's mean `metric` over the seeds of `runs` (one game's): what each DQN run
    logged at step 0, played by its own evaluator on its own test episodes (study.naming.random_metric)."""
    name = random_metric(metric)
    by_seed = {r.data.tags.get("seed"): r.data.metrics[name] for r in runs if name in r.data.metrics}
    lacking = sorted(r.info.run_id for r in runs if name not in r.data.metrics)
    if lacking:
        raise SystemExit(
            f"{len(lacking)} run(s) did not log {name}, the random policy's score (DQN runs log it since it was added): "
            f"{', '.join(lacking[:5])}{' …' if len(lacking) > 5 else ''}; run the study again with resume=false to get it"
        )
    return float(np.mean(list(by_seed.values())))


def measured(runs: list, measure: str, headline: str) -> str:
    """The metric `measure` reads: the headline (greedy) or the training return; runs that lack it are one line."""
    if measure not in MEASURES:
        raise SystemExit(f"--measure {measure}; valid: {', '.join(MEASURES)}")
    metric = MEASURES[measure] or headline
    lacking = sorted(r.info.run_id for r in runs if metric not in r.data.metrics)
    if lacking:
        raise SystemExit(
            f"--measure {measure} reads {metric}, which {len(lacking)} run(s) did not log (runs from before it was logged, "
            f"or runs that ended no training episode): "
            f"{', '.join(lacking[:5])}{' …' if len(lacking) > 5 else ''}; run them again with resume=false to log it, "
            "or use --measure greedy"
        )
    return metric


def default_reference(runs: list, measure: str) -> Path | None:
    """MinAtar's published DQN for the training measure of the full protocol (its 5M frames); else None."""
    published = json.loads(PUBLISHED.read_text())
    full = all(r.data.params.get("train.steps") == str(published["steps"]) for r in runs)
    minatar = all(r.data.params.get("env.name") == "minatar" for r in runs)
    return PUBLISHED if measure == published["measure"] and full and minatar else None


def reference_scores(reference: Path) -> dict[str, float]:
    """{env id: score} from a reference file: a plain map, or one with its scores under "scores"."""
    found = json.loads(reference.read_text())
    return {game: float(v) for game, v in found.get("scores", found).items()}


def collect(client, runs: list, metric: str, scope: str | None, reference: Path | None, headline: str | None = None) -> Games:
    """Each game's final scores of `metric` with their anchors: the random policy's score of `headline` (the greedy
    metric its floor is logged under; default `metric`) and the reference."""
    scores, steps = finals(client, runs, metric, scope)
    by_game: dict[str, list] = {}
    for run in runs:
        by_game.setdefault(game_of(run), []).append(run)
    floor = {game: random_floor(by_game[game], headline or metric) for game in steps}
    if reference is not None:
        top = reference_scores(reference)
        missing = sorted(set(steps) - set(top))
        if missing:
            raise SystemExit(f"{reference} has no reference score for {', '.join(missing)}; it has {', '.join(sorted(top))}")
        where = f"{reference.name}"
    else:  # defined wherever any method beats the random policy, dqn's own failures included
        top, where = scores.groupby(["game", "variant"]).value.mean().groupby("game").max().to_dict(), BEST_HERE
    return Games(scores, steps, floor, top, where, metric)


def runs_by_game(normalised: pd.DataFrame, variant: str, games: list[str]) -> np.ndarray:
    """A variant's normalised scores as stats.bootstrap takes them: seeds × games, a game with fewer
    seeds padded with NaN."""
    columns = [normalised[(normalised.variant == variant) & (normalised.game == g)].value.to_numpy(float) for g in games]
    scores = np.full((max(len(c) for c in columns), len(games)), np.nan)
    for g, column in enumerate(columns):
        scores[: len(column), g] = column
    return scores


def iqm_across(scores: np.ndarray) -> float:
    """rliable's IQM over every run of every game."""
    return stats.iqm(stats.present(scores.ravel()))


def improvement_across(scores: np.ndarray, baseline: np.ndarray) -> float:
    """rliable's P(variant > dqn): per game the probability a seed of one beats a seed of the other, averaged over games."""
    per_game = zip(scores.T, baseline.T, strict=True)
    return float(np.mean([stats.probability_of_improvement(stats.present(a), stats.present(b)) for a, b in per_game]))


def tables(games: Games) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per game and variant: mean, the paired difference with dqn and its interval; per variant: IQM and P(improvement)."""
    rows = []
    for game, part in games.scores.groupby("game"):
        base = part[part.variant == BASELINE].set_index("seed").value
        for variant, mine in part.groupby("variant"):
            values = mine.set_index("seed").value
            mean, low, high = stats.mean_ci(values.to_numpy(float))
            row = {"game": game, "variant": variant, "step": games.steps[game], "seeds": len(values)}
            row |= {"mean": mean, "mean_low": low, "mean_high": high, "random": games.floor[game], "reference": games.top[game]}
            if variant != BASELINE:
                diff, d_low, d_high, pairs = stats.paired_difference_ci(base, values)
                spread = stats.paired_differences(base, values).std(ddof=1) if pairs > 1 else np.nan
                detectable = stats.detectable(spread, pairs) if pairs >= MIN_SEEDS else np.nan
                row |= {"diff": diff, "diff_low": d_low, "diff_high": d_high, "pairs": pairs, "detectable": detectable}
            rows.append(row)
    per_game = pd.DataFrame(rows)
    normalised = games.normalised()
    variants = order(normalised.variant.unique())
    scaled = sorted(normalised.game.unique())
    scores = {variant: runs_by_game(normalised, variant, scaled) for variant in variants}
    aggregate = []
    for variant in variants:
        row = dict(zip(["iqm", "iqm_low", "iqm_high"], stats.bootstrap((scores[variant],), iqm_across, bca=True), strict=True))
        if variant != BASELINE:
            found = stats.bootstrap((scores[variant], scores[BASELINE]), improvement_across, bca=True)
            row |= dict(zip(["p_improve", "p_low", "p_high"], found, strict=True))
        aggregate.append({"variant": variant, **row})
    return per_game, pd.DataFrame(aggregate, columns=AGGREGATE_COLUMNS)


def _interval(value: float, low: float, high: float, n: int) -> str:
    """`value [low, high]` rounded to the interval's width; from fewer than MIN_SEEDS seeds the value alone."""
    if not np.isfinite(value):
        return "–"
    if n < MIN_SEEDS:
        return f"{value:.{stats.decimals(np.nan, value)}f}"
    places = stats.decimals((high - low) / 2, value)
    return f"{value:.{places}f} [{low:.{places}f}, {high:.{places}f}]"


def markdown(games: Games, per_game: pd.DataFrame, aggregate: pd.DataFrame) -> str:
    lines = [
        f"## {len(games.steps)} games, {per_game.seeds.max()} seeds: {MEASURED[games.metric.startswith('train/')]} "
        f"(`{games.metric}`) at each game's last evaluation",
        "",
    ]
    variants = order(per_game.variant.unique())
    lines.append("| game | step | random | " + " | ".join(variants) + " |")
    lines.append("|" + "---|" * (3 + len(variants)))
    for game, part in per_game.groupby("game"):
        cells = []
        for variant in variants:
            row = part[part.variant == variant].iloc[0]
            cell = _interval(row["mean"], row.mean_low, row.mean_high, row.seeds)
            if variant != BASELINE:
                cell += f"; Δ {_interval(row['diff'], row.diff_low, row.diff_high, row.pairs)}"
                if np.isfinite(row.detectable):
                    cell += f", detects ±{row.detectable:.{stats.decimals((row.diff_high - row.diff_low) / 2, row['diff'])}f}"
            cells.append(cell)
        lines.append(f"| {short(game)} | {games.steps[game]} | {games.floor[game]:.3g} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Each cell: the mean over seeds [95% t interval, from {MIN_SEEDS} seeds on]; Δ: the mean paired difference with dqn "
        f"(same seeds) [95% t interval]; detects: the smallest difference this many seeds detect with {stats.POWER:.0%} power "
        f"({stats.POWER_METHOD}).",
        "",
        f"### Across games: normalised scores (random policy 0, {games.reference} 1)",
        "",
        *(
            [f"Left out, their reference no better than the random policy: {', '.join(map(short, games.unscaled()))}.", ""]
            if games.unscaled()
            else []
        ),
        "| variant | IQM [95% CI] | P(better than dqn) [95% CI] |",
        "|---|---|---|",
    ]
    fewest = int(per_game.seeds.min())  # the aggregates' intervals and P(better), from MIN_SEEDS seeds of every game on
    for row in aggregate.itertuples():
        improve = (
            _interval(row.p_improve, row.p_low, row.p_high, fewest) if row.variant != BASELINE and fewest >= MIN_SEEDS else "–"
        )
        lines.append(f"| {row.variant} | {_interval(row.iqm, row.iqm_low, row.iqm_high, fewest)} | {improve} |")
    lines += [
        "",
        "IQM: the mean of the middle half of all (game, seed) scores; BCa intervals from a bootstrap over seeds within each "
        f"game (stratified, as rliable), from {MIN_SEEDS} seeds of every game on. P(better): per game the chance that a "
        "seed of the variant beats a seed of dqn, averaged over games; 0.5 is no difference.",
    ]
    return "\n".join(lines) + "\n"


def figure(games: Games, per_game: pd.DataFrame, aggregate: pd.DataFrame, out: Path) -> list[Path]:
    """Left: per game, each method's paired difference with dqn, normalised; right: the IQMs across games."""
    fig, (left, right) = plt.subplots(1, 2, figsize=(10.5, 4.2), gridspec_kw={"width_ratios": [1.6, 1]})
    methods = [v for v in order(per_game.variant.unique()) if v != BASELINE]
    game_names = [g for g in sorted(games.steps) if g not in games.unscaled()]
    width = 0.8 / max(len(methods), 1)
    fewest = int(per_game.seeds.min())
    intervals = fewest >= MIN_SEEDS  # below that no error bars: an interval from one or two seeds claims what they cannot
    for i, variant in enumerate(methods):
        part = per_game[per_game.variant == variant].set_index("game").loc[game_names]
        scale = (part.reference - part.random).to_numpy(float)
        diff = part["diff"].to_numpy(float) / scale
        error = np.abs(np.stack([part.diff_low, part.diff_high]).astype(float) / scale - diff)
        x = np.arange(len(game_names)) + (i - (len(methods) - 1) / 2) * width
        left.bar(x, diff, width, yerr=error if intervals else None, capsize=3, label=variant)
    left.axhline(0, color="black", linewidth=0.8)
    left.set_xticks(np.arange(len(game_names)), [short(g) for g in game_names])
    left.set_ylabel("paired difference with dqn\n(normalised" + (", 95% CI)" if intervals else ")"))
    left.set_title("per game", fontsize=10)
    left.legend(fontsize=8)
    y = np.arange(len(aggregate))
    error = np.abs(np.stack([aggregate.iqm_low, aggregate.iqm_high]) - aggregate.iqm.to_numpy(float))
    right.errorbar(aggregate.iqm, y, xerr=error if intervals else None, fmt="o", capsize=4)
    right.set_title("across games (IQM)", fontsize=10)
    right.set_yticks(y, aggregate.variant)
    right.invert_yaxis()
    right.set_xlabel(f"IQM of normalised score\n(random 0, {games.reference} 1)", fontsize=8)
    seeds = f"{fewest} seed{'s' if fewest != 1 else ''}" + ("" if intervals else f", too few for intervals (from {MIN_SEEDS})")
    fig.suptitle(f"{len(games.steps)} games, {seeds}: {MEASURED[games.metric.startswith('train/')]}", fontsize=11)
    fig.tight_layout()
    paths = [out / "games.png", out / "games.pdf"]
    for path in paths:
        fig.savefig(path, dpi=150)
    plt.close(fig)
    return paths


def games_report(
    client, runs: list, headline: str, out: Path, scope: str | None, reference: Path | None, measure: str = "greedy"
) -> tuple[str, list[Path]]:
    """The multi-game table and figure of `runs` in `out` on `measure`; its text and files."""
    metric = measured(runs, measure, headline)
    games = collect(client, runs, metric, scope, reference or default_reference(runs, measure), headline)
    per_game, aggregate = tables(games)
    text = markdown(games, per_game, aggregate)
    out.mkdir(parents=True, exist_ok=True)
    (out / "games.md").write_text(text)
    per_game.to_csv(out / "games.csv", index=False)
    aggregate.to_csv(out / "games-aggregate.csv", index=False)
    return text, [out / "games.md", out / "games.csv", out / "games-aggregate.csv", *figure(games, per_game, aggregate, out)]


def sweep_report(client: mlflow.MlflowClient, parent: str, experiment: str, out: Path) -> str:
    """A multi-game sweep's report (its `hydra.callbacks.sweep_parent_run.report`): each game's own
    comparison (analysis.report), then the table across games, all logged to the parent run."""
    _, text = reports.report(client, reports.Query.of_sweep(experiment, parent), out, echo=False, index="")
    runs = frames.replicates(frames.search(client, [experiment], parent=parent), parent).runs
    across, files = games_report(client, runs, reports.headline(runs), out, parent, None)
    for path in files:
        client.log_artifact(parent, str(path), "analysis")
    if default_reference(runs, "training") is not None:  # the full protocol: beside MinAtar's published DQN, on its measure
        published, files = games_report(client, runs, reports.headline(runs), out / "training", parent, None, "training")
        for path in files:
            client.log_artifact(parent, str(path), "analysis/training")
        across += "\n" + published
    return across + "\n" + text


def main(argv: list[str] | None = None) -> str:
    parser = options()
    args = parser.parse_args(argv)
    client = mlflow.MlflowClient(store.tracking_uri(args.tracking_uri))
    found = frames.search(client, args.experiment, sweep_id=args.sweep_id, parent=args.parent)
    runs = frames.replicates(found, args.parent).runs
    if not runs:
        raise SystemExit("no finished DQN runs match the selection")
    headline = args.metric or reports.headline(runs)
    text, files = games_report(client, runs, headline, Path(args.out), args.parent, args.reference, args.measure)
    if args.parent:  # as analysis.report does: the parent run holds what was drawn from its jobs
        folder = "analysis" if args.measure == "greedy" else f"analysis/{args.measure}"
        for path in files:
            client.log_artifact(args.parent, str(path), folder)
    print(text + f"\ntable and figure in {args.out}/" + (f" and on parent run {args.parent}" if args.parent else ""), flush=True)
    return text


if __name__ == "__main__":
    main()
