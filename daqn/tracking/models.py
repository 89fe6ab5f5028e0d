"""Trained Q-networks by reference: a qnetwork.pt file, or the `qnetwork.pt` artifact of an MLflow run."""

from pathlib import Path

from daqn.nets import QNetwork, load_policy
from daqn.tracking import store


def fetch_policy(model: str, tracking_uri: str | None = None) -> QNetwork:
    """`model` is a path to a saved policy, else the id of a DQN run in the store `tracking_uri` names."""
    path = Path(model)
    if not path.is_file():
        path = store.download(model, "qnetwork.pt", None, tracking_uri)
    return load_policy(path)
