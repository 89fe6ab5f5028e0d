"""Redraw the paper's comparison from MLflow: the verdict, the results table, learning curves and
rliable-style aggregates.

python -m analysis.report --experiment daqn-cartpole [--parent RUN_ID | --sweep-id DIR] [--protocol P]
                          [--metric eval/reward] [--at-step 3000] [--threshold 190] --out reports/cartpole

Each replicate (variant, protocol, seed) counts once, as its newest finished run, and protocols are
never averaged together: a sweep's report (`--parent`) has one section per protocol; any other
selection that spans several is refused, naming them (`--protocol` picks one). Without a dqn arm,
the experiment's dqn runs of the same protocol and seeds are the baseline, named as such.
Writes verdict.md, results.md/.csv, runs.csv, curves and aggregates (.png/.pdf) to `--out`; with
`--parent` it also logs them, with rounded summary metrics and the verdict as the description's
opening, to that sweep's parent run. A sweep does this itself when it ends; a tuned one's verdict
(analysis/tuning.py) also says how each method was tuned and sets the untuned verdict beside it.
"""

import argparse
import json
import logging
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from analysis import command_parser


def options() -> argparse.ArgumentParser:
    parser = command_parser("python -m analysis.report", __doc__, "the analysis")
    parser.add_argument("--protocol", default=None, help="one protocol (tag protocol) of a selection that spans several")
    parser.add_argument("--filter", default=None, help="extra MLflow filter, e.g. \"tags.corpus = 'all'\"")
    parser.add_argument("--metric", default=None, help="default: the env's headline metric (its runs' env.headline_metric)")
    parser.add_argument("--at-step", type=int, default=None, help="step of the table (default: the last all variants logged)")
    parser.add_argument(
        "--threshold", type=float, default=None, help="default: the paper's (RPS: 0.9), else 90%% of the best variant's mean"
    )
    parser.add_argument(
        "--effect", default=None,
        help="a difference in the metric (10) or a speed-up (1.25x): the verdict names the seeds that would detect it "
        "(default: the one measured)",
    )  # fmt: skip
    parser.add_argument("--title", default=None)
    parser.add_argument("--out", required=True, help="folder for the figures and tables")
    parser.add_argument("--tracking-uri", default=None)
    return parser


if __name__ == "__main__":  # --help and a bad flag answer before the imports below, which take seconds on a busy machine
    options().parse_args()


import mlflow
import numpy as np
import pandas as pd
from mlflow.entities import Metric
from mlflow.exceptions import MlflowException

from analysis import figures, stats, tuning, verdict, words
from analysis import frame as frames
from analysis.sequential import Design, Sequential
from analysis.verdict import BASELINE, Study, order
from daqn import terminal, video
from daqn.study import naming, plan, record
from daqn.study.naming import METHOD_KEYS, METHOD_SECTIONS, VERDICT_END
from daqn.tracking import ui
from daqn.tracking.store import tracking_uri as default_uri

log = logging.getLogger(__name__)

DEFAULT_METRIC = "eval/reward"  # for runs that predate the logged env.headline_metric
# Params that say what a method is, not which protocol it ran: left out when protocols are told apart.
METHOD_PARAMS = ("overrides", *(section if section == "seed" else f"{section}." for section in METHOD_SECTIONS))


def headline(runs: list) -> str:
    """The metric the runs' env reports (their `env.headline_metric` param)."""
    found = Counter(r.data.params.get("env.headline_metric", DEFAULT_METRIC) for r in runs)
    return found.most_common(1)[0][0]


def _protocol_params(run) -> dict[str, str]:
    return {k: v for k, v in run.data.params.items() if not k.startswith(METHOD_PARAMS)}


def protocols_line(groups: dict[str, list]) -> str:
    """The protocols found, each with how many runs it has and the values that set it apart."""
    params = {p: _protocol_params(runs[0]) for p, runs in groups.items()}
    keys = set().union(*params.values())
    differing = sorted(k for k in keys if len({params[p].get(k) for p in params}) > 1)
    parts = []
    for protocol, runs in sorted(groups.items(), key=lambda item: -len(item[1])):
        shown = ", ".join(f"{k}={params[protocol].get(k, 'unset')}" for k in differing[:4]) or "the same params"
        parts.append(f"{protocol[:8]} ({len(runs)} run{'s' if len(runs) != 1 else ''}: {shown})")
    return "; ".join(parts)


def baseline_command(run, seeds: list[int]) -> str:
    """The command that adds dqn runs of `run`'s protocol for `seeds`."""
    kept = [
        o for o in run.data.params.get("overrides", "").split() if o.partition("=")[0].lstrip("+~") not in METHOD_KEYS | {"seed"}
    ]
    return " ".join(["python run.py", *kept, "pretrain=none", "-m", f"seed={','.join(map(str, sorted(seeds)))}"])


def baseline_runs(client, experiments: list[str], protocol: str, runs: list) -> tuple[list, str]:
    """When a study has no dqn arm: the experiment's dqn runs of its protocol and seeds, and a note naming them."""
    seeds = sorted({int(r.data.tags.get("seed", -1)) for r in runs})
    found = frames.search(client, experiments, protocol=protocol, filter_string=f"tags.method = '{BASELINE}'")
    chosen = [r for r in frames.replicates(found).runs if int(r.data.tags.get("seed", -1)) in seeds]
    if not chosen:
        return [], (
            f"this study has no {BASELINE} runs and the experiment none of its protocol and seeds; add them with: "
            f"`{baseline_command(runs[0], seeds)}`"
        )
    named = ", ".join(f"seed {r.data.tags.get('seed')}: {r.info.run_id}" for r in chosen)
    return chosen, f"the {BASELINE} baseline comes from outside this study, the experiment's runs of the same protocol ({named})"


def paired_only(data: pd.DataFrame, runs: list, notes: list[str]) -> pd.DataFrame:
    """The histories of the seeds both sides have: a variant's seed without a dqn run of the protocol, and a dqn seed
    no variant has, are left out (an unpaired mean beside a paired difference would compare other seeds), each named
    in a note, with the command that adds the missing dqn runs."""
    base, others = set(data.seed[data.variant == BASELINE]), data.variant != BASELINE
    if not base or not others.any():
        return data
    lacking = sorted(set(data.seed[others]) - base)
    unmatched = sorted(base - set(data.seed[others]))
    if lacking:
        many = len(lacking) > 1
        variant_run = next(r for r in runs if r.data.tags.get("method") != BASELINE)  # its overrides, less the method
        notes.append(
            f"seed{'s' if many else ''} {', '.join(map(str, lacking))} ha{'ve' if many else 's'} no {BASELINE} run of this "
            f"protocol, so {len(lacking)} seed{'s' if many else ''} left out of the comparison; "
            f"add {'them' if many else 'it'} with: `{baseline_command(variant_run, lacking)}`"
        )
    if unmatched:
        many = len(unmatched) > 1
        seeds = ", ".join(map(str, unmatched))
        notes.append(f"{BASELINE}'s seed{'s' if many else ''} {seeds} left out: no variant has {'them' if many else 'it'}")
    if not lacking and not unmatched:
        return data
    return data[data.seed.isin(base & set(data.seed[others]))]


@dataclass(frozen=True)
class Query:
    """What a report compares: the DQN runs of `experiments` that `selection` picks (frames.search's filters: sweep_id,
    parent, filter_string, protocol), at `metric` (default: the env's headline) and `at_step` (default: the last
    common one), `threshold` for the steps-to-threshold (default: verdict.threshold_for's), the sweep `parent` the
    results are written to, the `effect` whose seeds the verdict names, and a sequential study's looks."""

    experiments: list[str]
    selection: dict = field(default_factory=dict)
    metric: str | None = None
    at_step: int | None = None
    threshold: float | None = None
    parent: str | None = None
    effect: float | None = None
    sequential: Sequential | None = None
    speedup_effect: float | None = None  # a speed-up whose seeds to detect it the verdict names (analysis.effect=1.25x)

    @classmethod
    def of_sweep(cls, experiment: str, parent: str, **settings) -> "Query":
        """A sweep's own runs, its report written to its parent run."""
        return cls([experiment], {"parent": parent}, parent=parent, **settings)


def study(
    client: mlflow.MlflowClient, query: Query, protocol: str, runs: list, notes: list[str], metric: str
) -> tuple[Study, pd.DataFrame]:
    """One protocol's comparison and the metric histories behind it (variants as the sweep the query selects labels
    them)."""
    notes, scope = list(notes), query.selection.get("parent")
    data = frames.histories(client, runs, [metric], scope)
    if not verdict.has_baseline(set(data.variant)):
        extra, note = baseline_runs(client, query.experiments, protocol, runs)
        data = pd.concat([data, frames.histories(client, extra, [metric])], ignore_index=True)
        notes.append(note)
    data = paired_only(data, runs, notes)
    tables = stats.curves(data, metric)
    if not tables:
        logged = sorted({k for r in runs for k in r.data.metrics})
        raise SystemExit(f"the selected finished runs logged no {metric}; they have: {', '.join(logged)}")
    notes.append(machines_line(runs))
    envs = {r.data.tags.get("env") for r in runs} - {None}
    env = envs.pop() if len(envs) == 1 else None
    # the game of an env of several: MinAtar's env.game, or env=gym's env.id
    games = {r.data.params.get("env.id" if r.data.tags.get("env") == "gym" else "env.game") for r in runs}
    step = verdict.table_step(tables, query.at_step)
    level, how = verdict.threshold_for(tables, step, query.threshold, env)
    level, how = above_floor(level, how, runs, metric)
    found = Study(
        protocol,
        env,
        metric,
        tables,
        step,
        level,
        how,
        notes=notes,
        effect=query.effect,
        sequential=query.sequential,
        game=games.pop() if len(games) == 1 else None,
        speedup_effect=query.speedup_effect,
    )
    found.results = verdict.compare(found)
    return found, data


def above_floor(level: float | None, how: str, runs: list, metric: str) -> tuple[float | None, str]:
    """A threshold the random policy already reaches (its score on each run's own test episodes, logged at step 0)
    measures no learning: one given (or the paper's) is refused, naming the floor; the default one (relative to
    the best variant, which may not have learnt yet) gives no speed-up, and says why."""
    floors = [r.data.metrics[naming.random_metric(metric)] for r in runs if naming.random_metric(metric) in r.data.metrics]
    if level is None or not floors or level > max(floors):
        return level, how
    floor = f"the random policy's {metric} ({max(floors):.4g} on some run's test episodes)"
    if how in ("given", "the paper's"):
        raise SystemExit(
            f"the threshold {level:g} is at or below {floor}: a speed-up to it measures no learning; give a higher one "
            "(--threshold, analysis.threshold)"
        )
    return None, f"none: {how}, {level:.4g}, is at or below {floor}"


def machines_line(runs: list) -> str:
    """Which machines the runs ran on: the same seed takes another path on another CPU, so a study across
    machines is said to be one (it is not refused: its seeds are replicates either way)."""
    found = Counter(naming.machine_label(r.data.tags) or "not recorded" for r in runs)
    if len(found) == 1:
        return f"ran on {next(iter(found))}"
    shown = "; ".join(f"{machine} ({n} run{'s' if n > 1 else ''})" for machine, n in found.most_common())
    return f"warning: the runs come from {len(found)} machines, whose kernels round differently: {shown}"


def write_to_parent(client: mlflow.MlflowClient, parent: str, studies: list[Study], files: list[Path], text: str) -> None:
    """The analysis files under `analysis/`, exact summary metrics, and the verdict as the
    opening of the parent's description (what the sweep compared follows it)."""
    for path in files:
        client.log_artifact(parent, str(path), "analysis")
    now = int(time.time() * 1000)
    seen = Counter(v for s in studies for v in s.tables)
    repeated = {v for v, n in seen.items() if n > 1}
    metrics = []
    for s in studies:
        metrics += [Metric(k, v, now, s.step) for k, v in verdict.summary_metrics(s, repeated).items()]
    client.log_batch(parent, metrics=metrics)
    description = client.get_run(parent).data.tags.get(ui.DESCRIPTION, "")
    compared = description.split(VERDICT_END, 1)[-1].lstrip("\n")
    client.set_tag(parent, ui.DESCRIPTION, f"{text}\n{VERDICT_END}\n\n{compared}")


def sweep_report(client: mlflow.MlflowClient, parent: str, experiment: str, out: Path) -> str:
    """A sweep's own report when it ends (conf/config.yaml gives it to daqn.study.sweep_run.SweepParentRun):
    the verdict on its member runs, written to `out` and its parent run; the verdict's text. The effect a
    sweep names (analysis.effect) and a sequential study's looks come from its parent's tags."""
    tags = client.get_run(parent).data.tags
    named = effects(tags.get(plan.EFFECT_TAG))
    level = float(tags[plan.THRESHOLD_TAG]) if plan.THRESHOLD_TAG in tags else None
    query = Query.of_sweep(experiment, parent, threshold=level, sequential=sequential_of(tags), **named)
    tuned = tuning.record_of(tags)
    label = f"tuned, each at its best of {tuned['trials']} trials: " if tuned else ""
    tested = report(client, query, out, echo=False, index=label)
    if tuned is None:
        return tested[1]
    untuned = tuned.get("untuned")  # the defaults on the same test seeds: a verdict of its own, on its own run
    beside = (
        report(client, Query.of_sweep(experiment, untuned, threshold=level, **named), out / "untuned", echo=False)
        if untuned
        else None
    )
    text = tuning.frame_verdict(client, parent, tuned, tested, beside)
    (out / "verdict.md").write_text(text)
    client.log_artifact(parent, str(out / "verdict.md"), "analysis")
    return text


def effects(given: str | None) -> dict[str, float]:
    """`analysis.effect` as the parent records it (plan.EFFECT_TAG), or as --effect gives it: a difference, or a
    speed-up (`1.25x`); the Query's field for it."""
    if given is None:
        return {}
    ratio = plan.speedup_ratio(given)
    return {"effect": float(given)} if ratio is None else {"speedup_effect": ratio}


def sequential_of(tags: dict) -> Sequential | None:
    """The sequential study a sweep's parent run records (None: a plain sweep)."""
    if plan.SEQUENTIAL_TAG not in tags:
        return None
    found = json.loads(tags[plan.SEQUENTIAL_TAG])
    return Sequential(Design.from_tag(found["design"]), found["looks"], found.get("stopped"))


def sweep_look(client: mlflow.MlflowClient, parent: str, experiment: str, design: dict, seeds: int) -> bool:
    """One look of a sequential study (the sweeper's `look`, after each batch): every variant's repeated
    interval against the baseline over the `seeds` run so far, the look recorded on the parent run;
    whether every variant is decided (a difference, or equivalence within the margin) or the budget spent."""
    tags = client.get_run(parent).data.tags
    earlier = sequential_of(tags)
    looks = [n for n in (earlier.looks if earlier else []) if n < seeds] + [seeds]
    sequential = Sequential(Design.from_tag(design), looks)
    studies = collect(client, Query.of_sweep(experiment, parent, sequential=sequential))[0]
    rows = [r for s in studies for r in verdict.compared(s.results)]
    decisions = [r["decision"] if isinstance(r.get("decision"), str) else None for r in rows]
    for r, decision in zip(rows, decisions, strict=True):
        if r.get("decided_on") == "speedup":
            shown = verdict.interval(r["speedup"], r["speedup_low"], r["speedup_high"], int(r["speedup_pairs"])) + "× as fast"
        else:
            shown = verdict.interval(r["diff"], r["diff_low"], r["diff_high"], int(r["pairs"]), signed=True)
        log.info("look %d (%d seeds): %s vs %s: %s (repeated interval): %s", len(looks), seeds, r["variant"], r["baseline"],
                 shown, decision or "undecided")  # fmt: skip
    decided = bool(rows) and all(decisions)
    stopped = "decided" if decided else "budget" if seeds >= design["max_seeds"] else None
    look = {"design": design, "looks": looks, "stopped": stopped}
    client.set_tag(parent, plan.SEQUENTIAL_TAG, json.dumps(look))
    log.info("sequential study: %s", Sequential(sequential.design, looks, stopped).sentence())
    return decided


def collect(client: mlflow.MlflowClient, query: Query) -> tuple[list[Study], list[pd.DataFrame], dict[str, list]]:
    """The query's comparison, one Study per protocol, with the histories behind each and the runs of each protocol."""
    found = frames.search(client, query.experiments, **query.selection)
    if not found:
        raise SystemExit("no DQN runs match the selection")
    chosen = frames.replicates(found, query.selection.get("parent"))  # a sweep labels its members' variants
    if not chosen.runs:
        raise SystemExit(f"none of the {len(found)} selected DQN runs finished")
    groups: dict[str, list] = {}
    for run in chosen.runs:
        groups.setdefault(frames.protocol_of(run), []).append(run)
    if len(groups) > 1 and query.parent is None:
        raise SystemExit(
            f"the selection mixes {len(groups)} protocols, which are never averaged together: {protocols_line(groups)}; "
            "choose one with --protocol"
        )
    metric = query.metric or headline(chosen.runs)
    studies, histories = [], []
    for protocol, runs in sorted(groups.items(), key=lambda item: -len(item[1])):
        notes = [n for n in chosen.notes if f"(protocol {protocol[:8]})" in n]
        found_study, data = study(client, query, protocol, runs, notes, metric)
        studies.append(found_study)
        histories.append(data)
    return studies, histories, groups


def report(
    client: mlflow.MlflowClient,
    query: Query,
    out: Path,
    title: str | None = None,
    echo: bool = True,
    index: str | None = None,
) -> tuple[pd.DataFrame, str]:
    """The verdict, tables and figures of the query's runs in `out` (and, with its `parent`, in that sweep's parent
    run), printed if `echo`; the results table and the verdict text. With `index` (a label, "" for none) the study
    is also listed in its experiment's description (daqn.study.record.index_study)."""
    studies, histories, groups = collect(client, query)
    parent = query.parent
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for found_study in studies:
        stem = "" if len(groups) == 1 else f"-{found_study.protocol[:8]}"
        files += figures.curves(found_study, out, f"curves{stem}", title)
        files += figures.aggregates(found_study, out, f"aggregates{stem}")
    several = f"_{len(groups)} protocols, each compared on its own: {protocols_line(groups)}_\n\n" if len(groups) > 1 else ""
    text = several + "\n".join(verdict.block(s) for s in studies)
    tables = "\n".join(verdict.markdown_table(s) for s in studies)
    results = pd.concat([s.results for s in studies], ignore_index=True)
    (out / "verdict.md").write_text(text)
    (out / "results.md").write_text(text + "\n" + tables)
    (out / "results.csv").write_text(results.to_csv(index=False))
    pd.concat(histories, ignore_index=True).to_csv(out / "runs.csv", index=False)
    files += [out / "verdict.md", out / "results.md", out / "results.csv"]
    if echo:
        print(terminal.plain(text) + "\n" + tables + f"\nfigures and tables in {out}/", flush=True)
    if parent:
        experiment_id = client.get_run(parent).info.experiment_id
        text += figure_links(experiment_id, parent, files) + side_by_side(client, parent, experiment_id, studies, histories, out)
        write_to_parent(client, parent, studies, files, text)
        if index is not None:
            calls, lines = index_entry(studies)
            record.index_study(client, experiment_id, parent, index + calls, lines)
    return results, text


def index_entry(studies: list[Study]) -> tuple[str, list[str]]:
    """A study's entry in its experiment's index: every variant's call in one line, and a line per variant (its
    protocol named where the study has several) under what was compared."""
    several = len(studies) > 1
    calls, lines = [], []
    for s in studies:
        where = f" (protocol {s.protocol[:8]})" if several else ""
        calls.append(verdict.calls(s.results) + where)
        lines.append(f"{words.env_name(s.env, s.game)}, `{s.metric}`{where}:")
        lines += [f"- {verdict.headline(r, s.metric)}" for r in verdict.compared(s.results)] or ["- nothing to compare with dqn"]
    return "; ".join(calls), lines


FIGURES = {"curves": "learning curves", "aggregates": "aggregates (the paired differences, IQM, P(improvement))"}


def figure_links(experiment_id: str, parent: str, files: list[Path]) -> str:
    """The verdict's line that links its figures, each shown in place on the parent's Artifacts tab (a study of
    several protocols draws each its own: `curves-<protocol>.png`)."""
    links = []
    for path in files:
        kind, _, protocol = path.stem.partition("-")
        if path.suffix == ".png" and kind in FIGURES:
            label = FIGURES[kind] + (f" (protocol {protocol})" if protocol else "")
            links.append(f"[{label}]({ui.artifact_link(experiment_id, parent, f'analysis/{path.name}')})")
    return "\n\n**Figures**: " + ", ".join(links) + "\n" if links else ""


def side_by_side(client: mlflow.MlflowClient, parent: str, experiment_id: str, studies: list[Study],
                 histories: list[pd.DataFrame], out: Path) -> str:  # fmt: skip
    """Each study's methods filmed at their last evaluation on one seed they all ran, in one artifact of the parent
    (`videos/`), and the line of the verdict that links it; nothing where a method's runs filmed nothing."""
    lines = []
    for found_study, data in zip(studies, histories, strict=True):
        seeds = set.intersection(*(set(data.seed[data.variant == v]) for v in found_study.tables))
        if not seeds:
            continue
        seed, variants = min(seeds), order(found_study.tables)
        files = []
        for variant in variants:
            run_id = data.run[(data.variant == variant) & (data.seed == seed)].iloc[0]
            filmed = [f"{video.FOLDER}/{Path(a.path).name}" for a in client.list_artifacts(run_id, video.FOLDER)]
            if not filmed:
                break
            last = max(filmed, key=video.step_of)
            into = out / "films" / variant
            into.mkdir(parents=True, exist_ok=True)
            try:
                files.append(Path(client.download_artifacts(run_id, last, str(into))))
            except (MlflowException, OSError) as error:  # a picture, not a result: the verdict goes on without it
                log.warning("no side-by-side film: %s of run %s could not be read (%s)", last, run_id, error)
                break
        if len(files) != len(variants):
            continue
        step = video.step_of(files[0].name)
        stem = f"side_by_side-seed{seed}" + ("" if len(studies) == 1 else f"-{found_study.protocol[:8]}")
        tiled = video.side_by_side(files, variants, out / stem, video.FPS, video.MAX_BYTES * len(files))
        client.log_artifact(parent, str(tiled), video.FOLDER)
        link = ui.artifact_link(experiment_id, parent, f"{video.FOLDER}/{tiled.name}")
        lines.append(f"- [{', '.join(variants)} side by side]({link}): seed {seed} at step {step:,}, as each was tested")
    return "\n\n**Watch them**\n" + "\n".join(lines) + "\n" if lines else ""


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = options()
    args = parser.parse_args(argv)
    try:
        named = effects(args.effect)
    except ValueError:
        named = {"effect": np.nan}
    ratio, difference = named.get("speedup_effect", 2.0), named.get("effect", 1.0)
    if not (np.isfinite(difference) and difference > 0 and np.isfinite(ratio) and ratio > 1):
        parser.exit(2, f"error: --effect {args.effect}: it must be a positive difference in the metric (--effect 10) or a "
                       "speed-up above 1 (--effect 1.25x)\n")  # fmt: skip
    client = mlflow.MlflowClient(default_uri(args.tracking_uri))
    selection = {"sweep_id": args.sweep_id, "parent": args.parent, "filter_string": args.filter, "protocol": args.protocol}
    if args.parent and tuning.record_of(client.get_run(args.parent).data.tags):  # a tuned study: its verdict as it ended
        print(terminal.plain(sweep_report(client, args.parent, args.experiment[0], Path(args.out))), flush=True)
        return pd.read_csv(Path(args.out) / "results.csv")
    query = Query(args.experiment, selection, args.metric, args.at_step, args.threshold, args.parent, **named)
    return report(client, query, Path(args.out), args.title)[0]


if __name__ == "__main__":
    main()
