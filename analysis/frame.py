"""One loader for every analysis script: MLflow runs as a tidy frame
(run, method, variant, env, seed, sweep_id, step, metric, value).

`variant` is the method plus what the run's sweep varied besides it (tag `variant`); runs
logged before that tag existed fall back to their method."""

import mlflow
import pandas as pd

COLUMNS = ["run", "method", "variant", "env", "seed", "sweep_id", "step", "metric", "value"]


def _experiment_ids(client: mlflow.MlflowClient, names: list[str]) -> list[str]:
    ids = []
    for name in names:
        experiment = client.get_experiment_by_name(name)
        if experiment is None:
            known = ", ".join(e.name for e in client.search_experiments())
            raise SystemExit(f"no MLflow experiment named {name!r}; the store has: {known or 'none'}")
        ids.append(experiment.experiment_id)
    return ids


def search(
    client: mlflow.MlflowClient,
    experiments: list[str],
    stage: str = "dqn",
    sweep_id: str | None = None,
    parent: str | None = None,
    filter_string: str | None = None,
) -> list:
    clauses = [f"tags.stage = '{stage}'"]
    if sweep_id:
        clauses.append(f"tags.sweep_id = '{sweep_id}'")
    if parent:
        clauses.append(f"tags.mlflow.parentRunId = '{parent}'")
    if filter_string:
        clauses.append(filter_string)
    runs, token = [], None
    while True:
        page = client.search_runs(_experiment_ids(client, experiments), " and ".join(clauses), max_results=1000, page_token=token)
        runs += list(page)
        token = page.token
        if not token:
            return runs


def load(tracking_uri: str, experiments: list[str], metrics: list[str] | None = None, **selection) -> pd.DataFrame:
    """Metric histories of the selected runs (default: every metric they logged), finished runs only."""
    client = mlflow.MlflowClient(tracking_uri)
    rows = []
    for run in search(client, experiments, **selection):
        if run.info.status != "FINISHED":
            continue
        tags = run.data.tags
        for metric in metrics or sorted(run.data.metrics):
            for point in client.get_metric_history(run.info.run_id, metric):
                rows.append(
                    (
                        run.info.run_id,
                        tags.get("method"),
                        tags.get("variant", tags.get("method")),
                        tags.get("env"),
                        int(tags.get("seed", -1)),
                        tags.get("sweep_id"),
                        point.step,
                        metric,
                        point.value,
                    )
                )
    return pd.DataFrame(rows, columns=COLUMNS)
