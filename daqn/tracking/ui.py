"""How our experiments and runs read in MLflow's UI: what a reviewer sees first, and links to click.

- An experiment is of the runs-table kind (tag `mlflow.experimentKind`), and carries a description and a saved view
  (`mlflow.sharedViewState.<key>`, the UI's own "share view" record) that shows the DQN runs
  grouped by method with method, seed, stage and the headline metric as columns. MLflow's UI
  has no server-side default columns, and 3.18 opens an experiment in the workflow the browser
  last chose (GenAI, "Send your first trace", until the user switches to "Model training"): the
  links we write and print name the Model training workflow, and the view is one click from the
  experiment's description.
- Auto-encoder runs stay in the experiment (the DQN runs' lineage, auto-encoder reuse and the
  analysis read one experiment; the UI nests a sweep's runs only within one), tagged
  `stage=autoencoder`: the view hides them, and `tags.stage = 'dqn'` does it by hand.
- Run descriptions (`mlflow.note.content`, markdown) link a run to its auto-encoder, sweep and
  data set; links are the UI's own routes, so they work on any server and in `mlflow ui`.
"""

import functools
import json
import urllib.parse

import mlflow

from daqn.tracking import store

EXPERIMENT_KIND = "custom_model_development"  # the runs-table kind in MLflow 3.18's UI
DESCRIPTION = "mlflow.note.content"  # MLflow's own description field, experiments' and runs'
VIEW_KEY = "daqn-methods"
VIEW_TAG = f"mlflow.sharedViewState.{VIEW_KEY}"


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


def experiment_link(experiment_id: str, **query: str) -> str:
    """The experiment's runs table (a hash route of the UI), with `query` (searchFilter, viewStateShareKey).

    It names the "Model training" workflow: MLflow 3.18 opens an experiment in the workflow the
    browser last chose, GenAI unless the user switched, whatever the experiment's kind."""
    query = {"workflowType": "machine_learning"} | query
    return f"#/experiments/{experiment_id}/runs?{urllib.parse.urlencode(query, quote_via=urllib.parse.quote)}"


def run_link(experiment_id: str, run_id: str) -> str:
    """A run's page, in the "Model training" workflow (see experiment_link)."""
    return f"#/experiments/{experiment_id}/runs/{run_id}?workflowType=machine_learning"


def absolute(link: str, tracking_uri: str) -> str | None:
    """A link as a browser address, when the store is a server (for `mlflow ui` it depends on its port)."""
    if tracking_uri.startswith(("http://", "https://")):
        return f"{tracking_uri.rstrip('/')}/{link}"
    return None


def where(link: str, tracking_uri: str) -> str:
    """How to open `link`: its address on a server, else the `mlflow ui` command and the address it serves."""
    return absolute(link, tracking_uri) or f"mlflow ui --backend-store-uri {tracking_uri}, then http://127.0.0.1:5000/{link}"


def experiment_description(name: str, experiment_id: str, headline: str) -> str:
    view = experiment_link(experiment_id, viewStateShareKey=VIEW_KEY)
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


@functools.lru_cache(maxsize=32)
def present_experiment(tracking_uri: str, experiment_id: str, headline: str) -> None:
    """Give the experiment our kind, description and comparison view, where it lacks them (once per
    process; the look and the writes under the store's lock, so jobs starting together write each once)."""
    client = mlflow.MlflowClient(tracking_uri)
    with store.exclusive(tracking_uri):
        experiment = client.get_experiment(experiment_id)
        wanted = {
            "mlflow.experimentKind": EXPERIMENT_KIND,
            DESCRIPTION: experiment_description(experiment.name, experiment_id, headline),
            VIEW_TAG: json.dumps(comparison_view(headline)),
        }
        for key, value in wanted.items():
            if key not in experiment.tags:  # a description or view the user edited stays theirs
                client.set_experiment_tag(experiment_id, key, value)


def markdown_list(items: dict[str, str]) -> str:
    return "".join(f"- **{key}**: {value}\n" for key, value in items.items() if value)
