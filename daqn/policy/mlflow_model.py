"""Trained Q-networks as MLflow models, and back: by MLflow URI, run id or qnetwork.pt file.

A DQN run logs its greedy policy as an MLflow model from code (daqn/policy/model_code.py is
the model; its weights are the artifact `qnetwork`, a qnetwork.pt loaded with weights only), named
after its variant and seed (`daqn-all-seed3`: the Models list tells them apart), at the step of its
final evaluation (so the model's page shows the final metrics), with a signature and an input
example. It is listed under the run's and the experiment's Models, can be registered and served,
and `mlflow.pyfunc.load_model(uri).predict(observations)` returns the actions (for RPS the hands:
0 rock, 1 paper, 2 scissors, named in its metadata).

Why from code rather than a pickled module (MLflow's default for PyTorch) or `torch.export`: a
pickle runs whatever code a planted file names when it is loaded; an exported program fixes the
batch size of its example (a policy could not serve a batch) unless every network declares its
dynamic dimensions. Our own loader (`fetch_policy`, e.g. for the camera) does not even run the
stored model file: it reads the `qnetwork` artifact with weights only.
"""

import logging
import warnings
from collections.abc import Callable
from pathlib import Path

import mlflow
import numpy as np
import torch
from mlflow.models import Model, infer_signature

from daqn.nets import QNetwork
from daqn.policy.files import greedy_actions, load_policy
from daqn.tracking import offline, runs, store

URI_SCHEMES = ("runs:/", "models:/")
MODEL_CODE = Path(__file__).with_name("model_code.py")
WEIGHTS = "qnetwork"  # the model's artifact: a qnetwork.pt
KEPT = "policy"  # what a journal keeps of the model (offline.Journal.keep)


def log_policy(
    tracking_uri: str,
    experiment_id: str,
    run_id: str,
    qnet: QNetwork,
    examples: np.ndarray,
    action_names: list[str],
    name: str,
    step: int,
    weights: Path,
) -> str:
    """Log `qnet`'s greedy policy (its weights saved at `weights`, a qnetwork.pt) as the run's MLflow
    model `name`, with the run's metrics at `step`; its URI."""
    actions = greedy_actions(qnet, examples)
    # A process killed while it logged this model (a resumed run logs the same final weights again) left it PENDING,
    # already linked to the run, or READY: a run keeps one model, so the earlier one is completed or kept, never doubled
    client = mlflow.MlflowClient(tracking_uri)
    earlier = client.search_logged_models([experiment_id], filter_string=f"source_run_id = '{run_id}' AND name = '{name}'")
    ready = [m for m in earlier if str(m.status) == "READY"]
    if ready:
        return f"models:/{ready[0].model_id}"
    into = earlier[0].model_id if earlier else None
    outputs = client.get_run(run_id).outputs
    linked = {o.model_id for o in (outputs.model_outputs if outputs else [])}
    # MLflow's model logging reads the fluent (process-wide) store and experiment, not a client's.
    mlflow.set_tracking_uri(tracking_uri)
    mlflow.set_experiment(experiment_id=experiment_id)
    requirements = [f"torch=={torch.__version__}", f"numpy=={np.__version__}", f"mlflow=={mlflow.__version__}", "daqn"]
    pyfunc_log = logging.getLogger("mlflow.pyfunc")  # its "Validating input example" line, once per job, says nothing
    level = pyfunc_log.level
    pyfunc_log.setLevel(logging.WARNING)
    try:
        with warnings.catch_warnings():  # MLflow asks for type hints it validates lists and frames with; ours are arrays
            warnings.filterwarnings("ignore", message=".*type hints to the `predict` method")
            info = Model.log(  # what mlflow.pyfunc.log_model calls, which takes no run id
                artifact_path=None,
                flavor=mlflow.pyfunc,
                name=name,
                python_model=str(MODEL_CODE),
                artifacts={WEIGHTS: str(weights)},
                model_id=into,
                run_id=None if into in linked else run_id,  # MLflow links the model to a run given, a second time fails
                step=step,
                signature=infer_signature(examples, actions),
                input_example=examples[:1],
                pip_requirements=requirements,
                metadata={"actions": action_names, "observation_shape": list(qnet.obs_shape)},
            )
    finally:
        pyfunc_log.setLevel(level)
    return info.model_uri


def fetch_policy(model: str, tracking_uri: str | None = None) -> QNetwork:
    """`model` is an MLflow model URI (`runs:/<run id>/<model name>`, `models:/<model id>`,
    `models:/<registered name>/<version>`), a qnetwork.pt file, or the id of a DQN run. A model's
    weights are read with weights only; its stored code is not run."""
    if model.startswith(URI_SCHEMES):
        mlflow.set_tracking_uri(store.tracking_uri(tracking_uri))
        folder = Path(mlflow.artifacts.download_artifacts(artifact_uri=model))
        found = sorted(folder.rglob("qnetwork.pt"))
        if not found:
            raise ValueError(f"{model} holds no qnetwork.pt: not a DAQN policy model")
        return load_policy(found[0])
    path = Path(model)
    if not path.is_file():
        path = store.download(model, "qnetwork.pt", None, tracking_uri)
    return load_policy(path)


def keep_policy(journal: offline.Journal, examples: np.ndarray, action_names: list[str], name: str, step: int) -> None:
    """What the upload needs to log the policy model of a run that finished offline (beside its qnetwork.pt)."""
    journal.keep(KEPT, {"examples": examples}, {"actions": action_names, "name": name, "step": step})


def kept_policy(journal: offline.Journal) -> Callable[[mlflow.MlflowClient, runs.Run], None] | None:
    """What logs the policy model of a run that finished offline, read from its journal before the upload
    sends anything (runs.upload's `model`): a weights file that asks to run code is refused first."""
    kept = journal.kept(KEPT)
    qnetwork = next((p for p, folder in journal.artifacts() if p.name == "qnetwork.pt" and folder is None), None)
    if kept is None or qnetwork is None:
        return None
    arrays, meta = kept
    try:
        examples, actions = arrays["examples"], [str(a) for a in meta["actions"]]
        name, step = str(meta["name"]), int(meta["step"])
    except (KeyError, TypeError, ValueError) as error:
        raise offline.DamagedJournal(f"{journal.folder}'s kept policy lacks what a policy model needs ({error})") from error
    qnet = load_policy(qnetwork)

    def log(client: mlflow.MlflowClient, run: runs.Run) -> None:
        log_policy(client.tracking_uri, run.experiment_id, run.id, qnet, examples, actions, name, step, qnetwork)

    return log
