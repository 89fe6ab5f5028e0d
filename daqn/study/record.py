"""What a DAQN study records about each run: the tags the analysis groups by, its description, and
how its experiment reads in MLflow's UI. The MLflow plumbing is daqn.tracking's; the vocabulary
(env, corpus, method, variant, transfer, protocol) is here.

Every run carries env, seed, stage and corpus; DQN runs also method, variant and transfer.
A run of a sweep hangs under the sweep's parent run and carries its folder (`sweep_id`).
"""

import json
from pathlib import Path

import mlflow
from mlflow.entities import Run as StoredRun
from mlflow.utils.mlflow_tags import MLFLOW_GIT_COMMIT, MLFLOW_SOURCE_NAME
from omegaconf import DictConfig

from daqn.data import datasets
from daqn.study import naming
from daqn.study.naming import Method, Names
from daqn.tracking import provenance, runs, sweep, ui
from daqn.tracking.store import Store

VIEW_KEY = "daqn-methods"


def comparison_view(headline: str) -> dict:
    """The UI state of the method comparison: finished DQN runs, the newest of each replicate (a
    rerun seed counts once), grouped by protocol, then variant (averaged over seeds): protocols never mix."""
    return {
        "searchFilter": "tags.stage = 'dqn' and tags.replicate = 'newest'",
        "orderByKey": "attributes.start_time",
        "orderByAsc": False,
        "selectedColumns": [
            *(f"tags.`{tag}`" for tag in ("protocol", "variant", "seed", "stage")),
            f"metrics.`{headline}`",
            "attributes.`Models`",
        ],
        "groupBy": {
            "aggregateFunction": "average",
            "groupByKeys": [{"mode": "tag", "groupByData": "protocol"}, {"mode": "tag", "groupByData": "variant"}],
        },
        "groupsExpanded": {},
        "runListHidden": False,
    }


def experiment_description(name: str, experiment_id: str, headline: str) -> str:
    view = ui.experiment_link(experiment_id, viewStateShareKey=VIEW_KEY)
    return (
        f"DAQN runs on **{name}**: plain DQN, DAQN (the whole pretrained encoder) and the first-layer transfer, "
        f"per pretraining corpus and seed.\n\n"
        f"- **[Methods side by side]({view})**: the finished DQN runs, the newest of each seed, grouped by "
        f"protocol (tag `protocol`: every setting but the seed and the method) and variant, with `{headline}` "
        "(the headline metric) as a column. A sweep's own verdict is in its parent run's description.\n"
        "- A sweep is one parent run (`sweep-…`): its description says what it compared; its artifacts "
        "hold the analysis figures and table (`analysis/`).\n"
        "- Auto-encoder runs are tagged `stage = autoencoder`; the filter `tags.stage = 'dqn'` hides them.\n"
    )


def present_experiment(store: Store, name: str, headline: str) -> None:
    """Our experiment's (`name`'s) kind, description and comparison view, where it lacks them."""
    ui.present_experiment(  # cached per process: the store is asked once, not at every run's start
        store.uri,
        store.experiment_id,
        {
            ui.DESCRIPTION: experiment_description(name, store.experiment_id, headline),
            ui.view_tag(VIEW_KEY): json.dumps(comparison_view(headline)),
        },
    )


def job_context(cfg: DictConfig, store: Store) -> sweep.JobContext:
    """This job's sweep (its folder, parent run and swept keys), found by the sweep's token; empty outside one."""
    return sweep.job_context(store.uri, cfg.launch.sweep if "launch" in cfg else None)


def at_evaluation(metrics: dict[str, float]) -> bool:
    """When a run's buffered metrics reach the store at once: at every evaluation (runs.Run's `flush_when`)."""
    return any(k.startswith("eval/") for k in metrics)


def start(
    cfg: DictConfig,
    store: Store,
    job: sweep.JobContext,
    stage: str,
    name: str,
    tags: dict[str, str],
    local: Path | None = None,
    names: Names | None = None,
) -> runs.Run:
    """A run of this job with the study's tags: env, seed, stage and corpus (where it has one); a DQN run (`names`
    given) also its variant (its method's tags come in `tags`). Under the job's sweep parent, if any."""
    present_experiment(store, cfg.tracking.experiment, cfg.env.headline_metric)
    base = {"env": cfg.env.name, "seed": str(cfg.seed), "stage": stage}
    if "pretrain" in cfg:  # a classifier run (python -m daqn.commands.preexperiment) pretrains nothing
        base["corpus"] = cfg.pretrain.corpus
    if names is not None:  # an auto-encoder run serves every method that reuses it: it carries no method
        base["variant"] = names.variant
    if job.sweep_id:
        base["sweep_id"] = job.sweep_id
    return runs.open_run(store, name, base | tags, local=local, parent=job.parent, flush_when=at_evaluation)


def mark_newest(client: mlflow.MlflowClient, experiment_id: str, run_id: str, run_key: str) -> None:
    """Tag finished DQN run `run_id` `replicate=newest`, and its finished elders of the same `run_key`
    (the same config and seed, run again with `resume=false`) `replicate=superseded`: a replicate
    counts once, in MLflow's comparison view as in the analysis."""
    elders = client.search_runs(
        [experiment_id], f"tags.stage = 'dqn' and tags.run_key = '{run_key}' and attributes.status = 'FINISHED'"
    )
    for elder in elders:
        if elder.info.run_id != run_id and elder.data.tags.get("replicate") != "superseded":
            client.set_tag(elder.info.run_id, "replicate", "superseded")
    client.set_tag(run_id, "replicate", "newest")


def uploaded(client: mlflow.MlflowClient, run: StoredRun) -> None:
    """A DQN run the upload finished is its replicate's newest (runs.upload's `finished`)."""
    if run.data.tags.get("stage") == "dqn" and "run_key" in run.data.tags:
        mark_newest(client, run.info.experiment_id, run.info.run_id, run.data.tags["run_key"])


def describe(run: runs.Run, job: sweep.JobContext, items: dict[str, str]) -> None:
    """The run's description: `items` (label: markdown), then its sweep, overrides and code."""
    parent = job.parent
    overrides = " ".join(provenance.hydra_overrides())
    source = provenance.source_tags()
    run.describe(
        items
        | {
            "sweep": f"[its parent run]({ui.run_link(run.experiment_id, parent)})" if parent else "",
            "overrides": f"`{overrides}`" if overrides else "none (the defaults)",
            "code": f"`{source[MLFLOW_SOURCE_NAME]}` at commit `{source[MLFLOW_GIT_COMMIT][:12]}`",
        }
    )


def pretraining_notes(
    run: runs.Run, cfg: DictConfig, objective: str, corpus: str, key: str, data: datasets.Record, shows: str | None
) -> dict[str, str]:
    """A pretraining run's description: what it learnt from, its data, its picture (`shows`, None for
    vector observations) and the DQN runs that took its encoder."""
    used_by = ui.experiment_link(run.experiment_id, searchFilter=f"tags.pretrain_run_id = '{run.id}'")
    return {
        "auto-encoder": f"objective **{objective}** on corpus **{corpus}** of {cfg.env.name}, "
        f"seed {cfg.seed}, {cfg.autoencoder.epochs} epochs; reuse key `{key}`",
        "data": f"`{data.name}` ({data.source}), digest `{data.digest}`",
        **({shows: f"`{shows}.png`: inputs (top) over their {shows} (bottom)"} if shows else {}),
        "used by": f"[the DQN runs that took its encoder]({used_by})",
    }


def protocol_words(cfg: DictConfig, key: str) -> str:
    """The protocol a reviewer reads, not its hash: e.g. `3,000 DQN steps, 100 greedy test episodes every 250 steps,
    keras-rl's loop (protocol fdf9a955)`."""
    loop = "keras-rl's loop" if cfg.semantics.name == "keras_rl" else f"the {cfg.semantics.name} loop"
    game = f" of {cfg.env.game}" if "game" in cfg.env else ""
    return (
        f"{cfg.train.steps:,} DQN steps{game}, {cfg.eval.episodes} greedy test episodes every {cfg.eval.every:,} steps, {loop}"
        + f" (protocol `{key[:8]}`)"
    )


def dqn_notes(
    run: runs.Run,
    cfg: DictConfig,
    method: Method,
    names: Names,
    lineage: dict[str, str],
    data: list[datasets.Record],
    protocol: str,
) -> dict[str, str]:
    """A DQN run's description: what it is, its protocol in words (`protocol`: its key), where its encoder and data
    come from, where its model is."""
    items = {
        "run": f"**{method.name}**, seed {cfg.seed}, on {naming.task_of(cfg.env)}; headline metric `{cfg.env.headline_metric}`"
    }
    if lineage:
        reused = " (reused)" if lineage["pretrain_reused"] == "true" else ""
        items["encoder"] = (
            f"from [its auto-encoder run]({ui.run_link(run.experiment_id, lineage['pretrain_run_id'])}){reused}; "
            f"layers copied: {lineage['transferred_layers']}"
        )
    else:
        items["encoder"] = "randomly initialised (no pretraining)"
    items["data"] = ", ".join(f"`{d.name}` ({d.context}, digest `{d.digest}`)" for d in data) or "the env itself"
    items["model"] = f"`{names.model}` under Models: `runs:/{run.id}/{names.model}`"
    items["compare"] = f"[all methods side by side]({ui.experiment_link(run.experiment_id, viewStateShareKey=VIEW_KEY)})"
    items["protocol"] = protocol_words(cfg, protocol)  # last: MLflow folds a long description, and the links come first
    return items
