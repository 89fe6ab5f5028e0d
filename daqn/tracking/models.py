"""Trained Q-networks as MLflow models, and back: by MLflow URI, run id or qnetwork.pt file.

A DQN run logs its greedy policy with `mlflow.pytorch.log_model`, named after its variant and
seed (`daqn-all-seed3`: the Models list tells them apart), at the step of its final evaluation
(so the model's page shows the final metrics), with a signature and an input example: it is
listed under the run's and the experiment's Models,
can be registered and served, and `mlflow.pyfunc.load_model(uri).predict(observations)`
returns the actions (for RPS the hands: 0 rock, 1 paper, 2 scissors, named in its metadata).
"""

import logging
import re
from pathlib import Path

import mlflow
import numpy as np
import torch
from mlflow.models import infer_signature

from daqn.nets import GreedyPolicy, QNetwork, load_policy
from daqn.tracking import store

URI_SCHEMES = ("runs:/", "models:/")


class _OwnPickles(logging.Filter):
    """MLflow warns at every pickled PyTorch model; ours hold our own classes, loaded by our code
    (its safe `pt2` format fixes the batch size of the example, so a policy could not serve a batch)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "Pickle or CloudPickle" not in record.getMessage()


logging.getLogger("mlflow.pytorch").addFilter(_OwnPickles())


def model_name(variant: str, seed: int) -> str:
    """The logged model's name: `daqn-all-seed3`; a variant's swept values within MLflow's model-name
    characters (no `.`, `/`, `:`, `%` or quotes): `daqn-all[agent.lr=0.001]` -> `daqn-all_agent_lr_0_001-seed3`."""
    return re.sub(r"[^\w\-]+", "_", variant).strip("_") + f"-seed{seed}"


def log_policy(
    tracking_uri: str,
    experiment_id: str,
    run_id: str,
    qnet: QNetwork,
    examples: np.ndarray,
    action_names: list[str],
    name: str,
    step: int,
) -> str:
    """Log `qnet`'s greedy policy as the run's MLflow model `name`, with the run's metrics at `step`; its URI."""
    policy = GreedyPolicy(qnet).eval()
    with torch.no_grad():
        actions = policy(torch.from_numpy(np.ascontiguousarray(examples))).numpy()
    # MLflow's model logging reads the fluent (process-wide) store and experiment, not a client's.
    mlflow.set_tracking_uri(tracking_uri)
    mlflow.set_experiment(experiment_id=experiment_id)
    info = mlflow.pytorch.log_model(
        policy,
        name=name,
        run_id=run_id,
        step=step,
        signature=infer_signature(examples, actions),
        input_example=examples[:1],
        serialization_format="pickle",
        pip_requirements=[f"torch=={torch.__version__}", f"numpy=={np.__version__}", f"mlflow=={mlflow.__version__}"],
        metadata={"actions": action_names, "observation_shape": list(qnet.obs_shape)},
    )
    return info.model_uri


def fetch_policy(model: str, tracking_uri: str | None = None) -> QNetwork:
    """`model` is an MLflow model URI (`runs:/<run id>/<model name>`, `models:/<model id>`,
    `models:/<registered name>/<version>`), a qnetwork.pt file, or the id of a DQN run."""
    if model.startswith(URI_SCHEMES):
        mlflow.set_tracking_uri(store.tracking_uri(tracking_uri))
        loaded = mlflow.pytorch.load_model(model, map_location="cpu")
        if not isinstance(loaded, GreedyPolicy):
            raise ValueError(f"{model} holds a {type(loaded).__name__}, not a DAQN policy")
        return loaded.qnet.eval()
    path = Path(model)
    if not path.is_file():
        path = store.download(model, "qnetwork.pt", None, tracking_uri)
    return load_policy(path)
