"""Redraw the paper's comparison from MLflow: learning curves and the results table.

python -m analysis.report --experiment daqn-cartpole [--sweep-id ID | --parent RUN_ID]
                          [--metric eval/reward] [--at-step 3000] [--threshold 190] --out reports/cartpole

Writes curves.png/.pdf, results.md/.csv (and logs them, with per-method summary metrics, to the
sweep's parent run when the selection names one). A sweep does this itself when it ends.
"""

import argparse
import math
import re
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import mlflow
import numpy as np
import pandas as pd
from mlflow.entities import Metric

from analysis import frame as frames
from analysis import stats
from analysis.paper import DEFAULT_METRIC, REPORTED
from daqn.tracking.store import tracking_uri as default_uri

BASELINE = "dqn"


def _order(variants) -> list[str]:
    return sorted(variants, key=lambda v: (method_of(v) != BASELINE, v))


def method_of(variant: str) -> str:
    """`daqn-all[autoencoder.epochs=5]` -> `daqn-all`."""
    return variant.partition("[")[0]


def plot_curves(tables: dict[str, pd.DataFrame], metric: str, title: str, out: Path) -> list[Path]:
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for variant in _order(tables):
        table = tables[variant]
        mean, low, high = stats.curve_band(table)
        steps = table.columns.to_numpy(float)
        ax.plot(steps, mean, label=f"{variant} (n={len(table)})")
        ax.fill_between(steps, low, high, alpha=0.2)
    ax.set_xlabel("DQN training steps")
    ax.set_ylabel(metric)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    paths = [out / "curves.png", out / "curves.pdf"]
    for path in paths:
        fig.savefig(path, dpi=150)
    plt.close(fig)
    return paths


def _fmt(value: float, low: float, high: float, digits: int) -> str:
    if not np.isfinite(value):
        return "not reached"
    return f"{value:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def results_table(
    tables: dict[str, pd.DataFrame], env: str | None, metric: str, at_step: int | None, threshold: float | None
) -> pd.DataFrame:
    reported: tuple[str | None, int | None, dict[str, float]] = (None, None, {})
    paper_metric, paper_step, paper = REPORTED.get(env or "", reported)
    baseline = tables.get(BASELINE)
    rows = []
    for variant in _order(tables):
        table = tables[variant]
        step, values = stats.value_at(table, at_step)
        mean, low, high = stats.mean_ci(values)
        row = {
            "method": variant,
            "seeds": len(values),
            "step": step,
            "mean": mean,
            "ci_low": low,
            "ci_high": high,
            "iqm": stats.iqm(values),
        }
        if baseline is not None and variant != BASELINE:
            _, base_values = stats.value_at(baseline, step)
            row["p_improve"], row["p_improve_low"], row["p_improve_high"] = stats.probability_of_improvement_ci(
                values, base_values
            )
        if threshold is not None:
            row["steps_to_threshold"], row["steps_low"], row["steps_high"] = stats.steps_to_ci(table, threshold)
            if baseline is not None:
                row["speedup"], row["speedup_low"], row["speedup_high"] = stats.speedup_ci(baseline, table, threshold)
        if paper_metric == metric and method_of(variant) in paper:
            row["paper"] = paper[method_of(variant)]
            row["paper_step"] = paper_step
        rows.append(row)
    return pd.DataFrame(rows)


def markdown(results: pd.DataFrame, metric: str, threshold: float | None) -> str:
    digits = 3 if results["mean"].abs().max() <= 1.5 else 1
    header = ["method", "seeds", f"{metric} @ step (mean [95% CI])", "IQM", "P(improve over dqn)"]
    if threshold is not None:
        header += [f"steps to {threshold:g} [95% CI]", "speed-up vs dqn"]
    header += ["paper"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in results.to_dict("records"):
        cells = [
            r["method"],
            str(r["seeds"]),
            f"{_fmt(r['mean'], r['ci_low'], r['ci_high'], digits)} @ {r['step']}",
            f"{r['iqm']:.{digits}f}",
            _fmt(r["p_improve"], r["p_improve_low"], r["p_improve_high"], 2)
            if not math.isnan(r.get("p_improve", math.nan))
            else "–",
        ]
        if threshold is not None:
            cells.append(_fmt(r["steps_to_threshold"], r["steps_low"], r["steps_high"], 0))
            speed = r.get("speedup", math.nan)
            cells.append(_fmt(speed, r["speedup_low"], r["speedup_high"], 2) if not math.isnan(speed) else "–")
        paper = r.get("paper", math.nan)
        cells.append(f"{paper:g} @ {int(r['paper_step'])}" if not math.isnan(paper) else "–")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def parent_run(runs: list, parent: str | None) -> str | None:
    """The one sweep parent run of the selected runs, if there is exactly one."""
    if parent:
        return parent
    parents = {r.data.tags.get("mlflow.parentRunId") for r in runs} - {None}
    return parents.pop() if len(parents) == 1 else None


def metric_name(text: str) -> str:
    """`text` within MLflow's metric-name characters (a variant's brackets and commas are not)."""
    return re.sub(r"[^\w./\- ]", "_", text)


def report(
    client: mlflow.MlflowClient,
    experiments: list[str],
    out: Path,
    selection: dict,
    metric: str | None = None,
    at_step: int | None = None,
    threshold: float | None = None,
    title: str | None = None,
    parent: str | None = None,
) -> pd.DataFrame:
    """Figures and tables of the selected DQN runs in `out`; logged, with per-method summary metrics,
    to the sweep's parent run (`parent`, or the one parent the runs share)."""
    runs = frames.search(client, experiments, **selection)
    if not runs:
        raise SystemExit("no DQN runs match the selection")
    envs = {r.data.tags.get("env") for r in runs} - {None}
    env = envs.pop() if len(envs) == 1 else None
    metric = metric or DEFAULT_METRIC.get(env or "", "eval/reward")
    data = frames.load(client.tracking_uri, experiments, metrics=[metric], **selection)
    tables = stats.curves(data, metric)
    if not tables:
        logged = sorted({k for r in runs for k in r.data.metrics})
        raise SystemExit(f"the selected finished runs logged no {metric}; they have: {', '.join(logged)}")

    out.mkdir(parents=True, exist_ok=True)
    results = results_table(tables, env, metric, at_step, threshold)
    (out / "results.csv").write_text(results.to_csv(index=False))
    (out / "results.md").write_text(markdown(results, metric, threshold))
    data.to_csv(out / "runs.csv", index=False)
    figures = plot_curves(tables, metric, title or f"{env or ', '.join(experiments)}: {metric}", out)
    print(markdown(results, metric, threshold))
    print(f"figures and tables in {out}/")

    parent = parent_run(runs, parent)
    if parent:
        for path in [*figures, out / "results.md", out / "results.csv"]:
            client.log_artifact(parent, str(path), "analysis")
        summary: dict[str, float] = {}
        for row in results.to_dict("records"):
            name = metric_name(row["method"])
            summary |= {f"{name}/{metric}": row["mean"], f"{name}/iqm": row["iqm"], f"{name}/seeds": row["seeds"]}
            if not math.isnan(row.get("p_improve", math.nan)):
                summary[f"{name}/p_improve"] = row["p_improve"]
        step = int(results["step"].max())
        client.log_batch(parent, metrics=[Metric(k, float(v), int(time.time() * 1000), step) for k, v in summary.items()])
        print(f"logged to the sweep's parent run {parent}")
    return results


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = argparse.ArgumentParser(prog="python -m analysis.report", description=__doc__.splitlines()[0])
    parser.add_argument("--experiment", action="append", required=True, help="MLflow experiment (repeatable)")
    parser.add_argument("--sweep-id", default=None)
    parser.add_argument("--parent", default=None, help="a sweep's parent run id")
    parser.add_argument("--filter", default=None, help="extra MLflow filter, e.g. \"tags.corpus = 'all'\"")
    parser.add_argument("--metric", default=None, help="default: eval/reward, or eval/win_ratio for rps")
    parser.add_argument("--at-step", type=int, default=None, help="step of the table (default: the last)")
    parser.add_argument("--threshold", type=float, default=None, help="report steps to reach this value")
    parser.add_argument("--title", default=None)
    parser.add_argument("--out", required=True, help="folder for the figure and tables")
    parser.add_argument("--tracking-uri", default=None)
    args = parser.parse_args(argv)
    client = mlflow.MlflowClient(default_uri(args.tracking_uri))
    selection = {"sweep_id": args.sweep_id, "parent": args.parent, "filter_string": args.filter}
    return report(
        client, args.experiment, Path(args.out), selection, args.metric, args.at_step, args.threshold, args.title, args.parent
    )


if __name__ == "__main__":
    main()
