"""How our experiments and runs read in MLflow's UI: what a reviewer sees first, and links to click.

- An experiment is of the runs-table kind (tag `mlflow.experimentKind`), and carries a description and saved views
  (`mlflow.sharedViewState.<key>`, the UI's own "share view" record; the study's, grouped by
  protocol and variant, is daqn.study.record's). MLflow's UI
  has no server-side default columns, and opens an experiment in the workflow the browser last
  chose (GenAI until the user switches to "Model training"): the links we write and print name
  the Model training workflow, and the view is one click from the experiment's description. The
  description shows above both workflows' first page (the runs table, GenAI's overview), folded to its
  first line: the study's index of verdicts lives there (daqn.study.record.index_study).
- Auto-encoder runs stay in the experiment (the DQN runs' lineage, auto-encoder reuse and the
  analysis read one experiment; the UI nests a sweep's runs only within one), tagged
  `stage=autoencoder`: the view hides them, and `tags.stage = 'dqn'` does it by hand.
- Run descriptions (`mlflow.note.content`, markdown) link a run to its auto-encoder, sweep and
  data set; links are the UI's own routes, so they work on any server and in `mlflow ui`.
"""

import functools
import urllib.parse

import mlflow

from daqn.tracking import store

EXPERIMENT_KIND = "custom_model_development"  # the runs-table kind in MLflow's UI
DESCRIPTION = "mlflow.note.content"  # MLflow's own description field, experiments' and runs'


def experiment_link(experiment_id: str, **query: str) -> str:
    """The experiment's runs table (a hash route of the UI), with `query` (searchFilter, viewStateShareKey).

    It names the "Model training" workflow: MLflow 3.18 opens an experiment in the workflow the
    browser last chose, GenAI unless the user switched, whatever the experiment's kind."""
    query = {"workflowType": "machine_learning"} | query
    return f"#/experiments/{experiment_id}/runs?{urllib.parse.urlencode(query, quote_via=urllib.parse.quote)}"


def run_link(experiment_id: str, run_id: str) -> str:
    """A run's page, in the "Model training" workflow (see experiment_link)."""
    return f"#/experiments/{experiment_id}/runs/{run_id}?workflowType=machine_learning"


def artifact_link(experiment_id: str, run_id: str, path: str) -> str:
    """A run's artifact `path`, shown in place on the run's Artifacts tab (see experiment_link)."""
    return f"#/experiments/{experiment_id}/runs/{run_id}/artifacts/{path}?workflowType=machine_learning"


def absolute(link: str, tracking_uri: str) -> str | None:
    """A link as a browser address, when the store is a server (for `mlflow ui` it depends on its port)."""
    if tracking_uri.startswith(("http://", "https://")):
        return f"{tracking_uri.rstrip('/')}/{link}"
    return None


def where(link: str, tracking_uri: str) -> str:
    """How to open `link`: its address on a server, else the `mlflow ui` command and the address it serves."""
    return absolute(link, tracking_uri) or f"mlflow ui --backend-store-uri {tracking_uri}, then http://127.0.0.1:5000/{link}"


def view_tag(key: str) -> str:
    """The experiment tag that holds a saved view (the UI's own "share view" record)."""
    return f"mlflow.sharedViewState.{key}"


@functools.lru_cache(maxsize=32)
def _present(tracking_uri: str, experiment_id: str, wanted: tuple[tuple[str, str], ...]) -> None:
    client = mlflow.MlflowClient(tracking_uri)
    with store.exclusive(tracking_uri):
        experiment = client.get_experiment(experiment_id)
        for key, value in wanted:
            if key not in experiment.tags:  # a description or view the user edited stays theirs
                client.set_experiment_tag(experiment_id, key, value)


def present_experiment(tracking_uri: str, experiment_id: str, tags: dict[str, str]) -> None:
    """Give the experiment the runs-table kind and `tags` (a description, saved views), where it lacks
    them (once per process; the look and the writes under the store's lock, so jobs starting together
    write each once)."""
    _present(tracking_uri, experiment_id, tuple({"mlflow.experimentKind": EXPERIMENT_KIND, **tags}.items()))


def markdown_list(items: dict[str, str]) -> str:
    return "".join(f"- **{key}**: {value}\n" for key, value in items.items() if value)
