"""One loader for every analysis script: MLflow runs as a tidy frame
(run, method, variant, env, seed, sweep_id, protocol, step, metric, value).

A replicate is (variant, protocol, seed): `variant` is the method plus what the run's sweep varied
besides it (tag `variant`; runs logged before that tag existed fall back to their method), and
`protocol` the digest of every config value but the seed and the method's own choices (daqn.resume;
older runs: "untagged"). Each replicate counts once, as its newest finished run (`replicates`).
A sweep's runs are its members (daqn.tracking.sweep.enroll): the jobs it ran, resumed or reused.
"""

from dataclasses import dataclass

import mlflow
import pandas as pd

from daqn.tracking.sweep import member_filter, variant_tag

COLUMNS = ["run", "method", "variant", "env", "seed", "sweep_id", "protocol", "step", "metric", "value"]
UNTAGGED = "untagged"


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
    protocol: str | None = None,
) -> list:
    """Runs of `stage` in `experiments`: of one sweep folder, the members of one sweep parent run,
    of one protocol, and/or matching an MLflow filter."""
    clauses = [f"tags.stage = '{stage}'"]
    if sweep_id:
        clauses.append(f"tags.sweep_id = '{sweep_id}'")
    if parent:
        clauses.append(member_filter(parent))
    if protocol:
        clauses.append(f"tags.protocol = '{protocol}'")
    if filter_string:
        clauses.append(filter_string)
    runs, token = [], None
    while True:
        page = client.search_runs(_experiment_ids(client, experiments), " and ".join(clauses), max_results=1000, page_token=token)
        runs += list(page)
        token = page.token
        if not token:
            return runs


def variant_of(run, parent: str | None = None) -> str:
    """The run's variant: as sweep `parent` labels its members, else as the sweep that ran it did."""
    tags = run.data.tags
    return tags.get(variant_tag(parent) if parent else "variant") or tags.get("variant", tags.get("method"))


def protocol_of(run) -> str:
    return run.data.tags.get("protocol", UNTAGGED)


@dataclass(frozen=True)
class Replicates:
    runs: list  # the newest finished run of each (variant, protocol, seed)
    notes: list[str]  # a line per replicate that ran more than once


def replicates(runs: list, parent: str | None = None) -> Replicates:
    """The finished runs, one per (variant, protocol, seed): the newest; a note names each one dropped.
    Variants are labelled as sweep `parent` labels them, if given."""
    newest: dict[tuple, list] = {}
    for run in sorted((r for r in runs if r.info.status == "FINISHED"), key=lambda r: r.info.start_time, reverse=True):
        key = (variant_of(run, parent), protocol_of(run), int(run.data.tags.get("seed", -1)))
        newest.setdefault(key, []).append(run)
    notes = [
        f"{variant} seed {seed} ran {len(found)} times (protocol {protocol[:8]}); the newest, {found[0].info.run_id}, is used"
        for (variant, protocol, seed), found in sorted(newest.items())
        if len(found) > 1
    ]
    return Replicates([found[0] for found in newest.values()], notes)


def histories(
    client: mlflow.MlflowClient, runs: list, metrics: list[str] | None = None, parent: str | None = None
) -> pd.DataFrame:
    """Metric histories of `runs` (default: every metric they logged), one row per point; variants
    as sweep `parent` labels them, if given."""
    rows = []
    for run in runs:
        tags = run.data.tags
        for metric in metrics or sorted(run.data.metrics):
            for point in client.get_metric_history(run.info.run_id, metric):
                rows.append(
                    (
                        run.info.run_id,
                        tags.get("method"),
                        variant_of(run, parent),
                        tags.get("env"),
                        int(tags.get("seed", -1)),
                        tags.get("sweep_id"),
                        protocol_of(run),
                        point.step,
                        metric,
                        point.value,
                    )
                )
    return pd.DataFrame(rows, columns=COLUMNS)


def load(tracking_uri: str, experiments: list[str], metrics: list[str] | None = None, **selection) -> pd.DataFrame:
    """Metric histories of the selected runs' replicates (finished runs only, the newest of each)."""
    client = mlflow.MlflowClient(tracking_uri)
    parent = selection.get("parent")
    return histories(client, replicates(search(client, experiments, **selection), parent).runs, metrics, parent)
