"""A tuned study's verdict (`tune.trials`, hydra_plugins/daqn_study_sweeper/_tuning.py): how each method was
tuned, its verdict at its best on the test seeds, the verdict at the defaults on the same seeds beside it,
and whether tuning changed the conclusion. The sweep's report calls it when the parent run says the study
was tuned (tag `tuning`); `python -m analysis.report --parent RUN_ID` redraws it.
"""

import json

import mlflow
import pandas as pd

from analysis import verdict
from daqn.study import tune
from daqn.study.naming import VERDICT_END
from daqn.tracking import ui

OBJECTIVE_WORDS = {"auc": "the mean of {metric} over its evaluation curve", "final": "{metric} at the last evaluation"}


def heading(record: dict) -> str:
    """What the verdict below it compares: each method at its best of N trials, where it was tuned and tested. The
    best configurations are a list: MLflow's UI draws a description's table with no borders or cell padding (its
    renderer drops HTML attributes too), so a table's columns would touch."""
    objective = OBJECTIVE_WORDS[record["objective"]].format(metric=f"`{record['metric']}`")
    rows = [
        f"- **{arm}** (tuning score {record['values'][arm]:.4g}): {', '.join(f'`{tune.shown(k, v)}`' for k, v in best.items())}"
        for arm, best in record["best"].items()
    ]
    opening = (
        f"**Tuned**: each method at its best of {record['trials']} trials (Optuna's TPE; the score: {objective}, the mean "
        f"over the tuning seeds) on seeds {tune.seed_span(record['seeds'])}; tested on seeds "
        f"{tune.seed_span(record['test_seeds'])}, which the tuning never saw. Each at its best:"
    )
    return "\n".join([opening, "", *rows, ""])


def changes(tuned: pd.DataFrame, untuned: pd.DataFrame) -> str:
    """Per variant, its call against the baseline at the defaults and at its best, and whether it moved."""
    calls = {}
    for name, frame in (("untuned", untuned), ("tuned", tuned)):
        for row in verdict.compared(frame):
            calls.setdefault(f"{row['variant']} vs {row['baseline']}", {})[name] = verdict.call(row)
    lines = ["**Did tuning change the conclusion?**"]
    for pair, found in sorted(calls.items()):
        before, after = found.get("untuned", "not run"), found.get("tuned", "not run")
        if verdict.UNDECIDED in (before, after):
            moved = "cannot be told from these seeds (from 5 on, the verdict gives intervals)"
        else:
            moved = "the conclusion held" if before == after else "the conclusion changed"
        lines.append(f"- {pair}: at the defaults {before}; each at its best {after}: {moved}")
    return "\n".join(lines) + "\n"


Verdict = tuple[pd.DataFrame, str]  # a report's results table and its verdict's text


def frame_verdict(client: mlflow.MlflowClient, parent: str, record: dict, tuned: Verdict, untuned: Verdict | None) -> str:
    """The tuned study's full verdict, written as the opening of the parent's description (the verdict the
    report wrote there stays between the heading and the untuned one)."""
    text = heading(record) + "\n" + tuned[1]
    if untuned is not None:
        text += (
            "\n**Untuned**: every method at the defaults on the same test seeds.\n\n"
            + untuned[1]
            + "\n"
            + changes(tuned[0], untuned[0])
        )
    description = client.get_run(parent).data.tags.get(ui.DESCRIPTION, "")
    compared = description.split(VERDICT_END, 1)[-1].lstrip("\n")
    client.set_tag(parent, ui.DESCRIPTION, f"{text}\n{VERDICT_END}\n\n{compared}")
    return text


def record_of(tags: dict) -> dict | None:
    return json.loads(tags[tune.TAG]) if tune.TAG in tags else None
