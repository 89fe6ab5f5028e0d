"""What a DAQN study records about each run: the tags the analysis groups by, its description, and
how its experiment reads in MLflow's UI. The MLflow plumbing is daqn.tracking's; the vocabulary
(env, corpus, method, variant, transfer, protocol) is here.

Every run carries env, seed, stage and corpus; DQN runs also method, variant and transfer.
A run of a sweep hangs under the sweep's parent run and carries its folder (`sweep_id`).
"""

import hashlib
import json
import logging
import time
from pathlib import Path

import mlflow
from mlflow.entities import Run as StoredRun
from mlflow.utils.mlflow_tags import MLFLOW_GIT_COMMIT, MLFLOW_SOURCE_NAME
from mlflow.utils.validation import MAX_EXPERIMENT_TAG_VAL_LENGTH, MAX_TAG_VAL_LENGTH
from omegaconf import DictConfig

from daqn.data import datasets
from daqn.study import naming
from daqn.study.naming import Method, Names
from daqn.tracking import provenance, runs, sweep, ui
from daqn.tracking.store import Store, exclusive

log = logging.getLogger(__name__)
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


ABOUT = "DAQN runs on **"  # how the part of the description that says what the experiment holds begins
# The last line of a description DAQN wrote: the digest of the text above it, a comment MLflow's markdown does not
# show (an experiment tag would: the experiments list shows every tag). A hand edit leaves it false, and the text theirs.
SIGNED = "<!-- drawn by DAQN: {} -->"
INDEX_CALLS, INDEX_LINES = "index.calls", "index.lines"  # a parent run's entry in its experiment's index of studies
SHOWN_STUDIES = 5  # the studies the experiment's description lists, newest first; the runs table holds them all


def experiment_description(name: str, experiment_id: str, headline: str) -> str:
    view = ui.experiment_link(experiment_id, viewStateShareKey=VIEW_KEY)
    return (
        f"{ABOUT}{name}**: plain DQN, DAQN (the whole pretrained encoder) and the first-layer transfer, "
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
            ui.DESCRIPTION: signed(experiment_description(name, store.experiment_id, headline)),
            ui.view_tag(VIEW_KEY): json.dumps(comparison_view(headline)),
        },
    )


def signed(text: str) -> str:
    return f"{text}\n{SIGNED.format(hashlib.sha256(text.encode()).hexdigest()[:16])}"


def unsigned(description: str) -> str | None:
    """The text of a description DAQN wrote (signed and unchanged, or from before descriptions were signed: it opens
    as ours); None for one someone wrote or edited."""
    text = description.rpartition("\n")[0]
    if text and signed(text) == description:
        return text
    return description if description.startswith(ABOUT) and SIGNED.split("{")[0] not in description else None


def index_study(client: mlflow.MlflowClient, experiment_id: str, parent: str, calls: str, lines: list[str]) -> None:
    """A finished study in its experiment's description, which MLflow shows above the runs table (and above the
    GenAI overview an experiment opens on in a new browser): its parent run records its entry (its variants' calls
    in a line, their one-line verdicts), then the description is drawn again from the newest SHOWN_STUDIES parents
    that have one, newest first, so two studies ending together leave both (the last to draw sees both entries).
    A description someone edited by hand (`unsigned`) stays theirs."""
    client.set_tag(parent, INDEX_CALLS, calls[:MAX_TAG_VAL_LENGTH])
    client.set_tag(parent, INDEX_LINES, "\n".join(lines)[:MAX_TAG_VAL_LENGTH])
    with exclusive(client.tracking_uri):
        tags = client.get_experiment(experiment_id).tags
        current = tags.get(ui.DESCRIPTION, "")
        ours = unsigned(current) if current else ""
        if ours is None:
            log.info("the experiment's description was edited by hand: this study is not added to its index (its "
                     "parent run %s holds the verdict)", parent)  # fmt: skip
            return
        about = ours[ours.find(ABOUT) :] if ABOUT in ours else ""
        newest = client.search_runs(
            [experiment_id], "tags.stage = 'sweep'", order_by=["attributes.start_time DESC"], max_results=200
        )
        entries = [r for r in newest if INDEX_LINES in r.data.tags][:SHOWN_STUDIES]
        while True:  # the oldest studies left out until it fits MLflow's limit (a multi-game study's index is long)
            text = signed("\n---\n\n".join(part for part in (index_text(experiment_id, entries), about) if part))
            if len(text) <= MAX_EXPERIMENT_TAG_VAL_LENGTH or len(entries) <= 1:
                break
            entries.pop()
        client.set_experiment_tag(experiment_id, ui.DESCRIPTION, text[:MAX_EXPERIMENT_TAG_VAL_LENGTH])


def index_text(experiment_id: str, parents: list[StoredRun]) -> str:
    """The studies, newest first: a first line short enough to read in the UI's collapsed description (the newest
    study's calls), then each study's name, linking its parent run, and its variants' one-line verdicts."""
    if not parents:
        return ""
    first = parents[0]
    link = ui.run_link(experiment_id, first.info.run_id)
    text = f"Newest verdict: {first.data.tags[INDEX_CALLS]} ([{first.info.run_name}]({link}))\n\n"  # read in the list too
    for run in parents:
        started = time.strftime("%Y-%m-%d %H:%M", time.localtime(run.info.start_time / 1000))
        link = ui.run_link(experiment_id, run.info.run_id)
        text += f"**[{run.info.run_name}]({link})** · {started}\n{run.data.tags[INDEX_LINES]}\n\n"
    return text


# A run's params as MLflow's UI lists them (in the order logged): what a reader compares runs by first (what was
# typed, the method's sections, the seed, then the task and the agent), how the job was launched and recorded last.
READING_ORDER = ("overrides", "pretrain", "transfer", "autoencoder", "seed", "env", "agent", "train", "eval")
LAST = ("study", "tune", "analysis", "log", "tracking", "launch")


def in_reading_order(params: dict[str, str]) -> dict[str, str]:
    """`params` (dotted keys) with READING_ORDER's sections first and LAST's last, each section in its own order."""

    def rank(key: str) -> int:
        section = key.split(".", 1)[0]
        if section in READING_ORDER:
            return READING_ORDER.index(section)
        return len(READING_ORDER) + 1 + LAST.index(section) if section in LAST else len(READING_ORDER)

    return dict(sorted(params.items(), key=lambda item: rank(item[0])))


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
