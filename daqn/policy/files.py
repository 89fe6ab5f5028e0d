"""A trained Q-network as a policy: its greedy actions, and the qnetwork.pt file that rebuilds it."""

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn

from daqn import torchfile
from daqn.nets import QNetwork, evaluating


@torch.no_grad()
def greedy_actions(qnet: nn.Module, observations: Sequence[np.ndarray] | np.ndarray, batch: int = 256) -> np.ndarray:
    """argmax_a Q(s, a) for every observation, in eval mode and in batches: the test policy
    (and a classifier's prediction, since class logits are Q values of that network)."""
    device = next(qnet.parameters()).device
    with evaluating(qnet):
        chosen = [
            qnet(torch.as_tensor(np.asarray(observations[i : i + batch]), device=device)).argmax(dim=1).cpu().numpy()
            for i in range(0, len(observations), batch)
        ]
    return np.concatenate(chosen)


def save_policy(qnet: QNetwork, network: DictConfig, path: Path) -> Path:
    """A Q-network with what it takes to rebuild it (network spec, observation shape, actions)."""
    torchfile.save(
        {
            "state_dict": qnet.state_dict(),
            "network": OmegaConf.to_container(network, resolve=True),
            "obs_shape": qnet.obs_shape,
            "n_actions": qnet.head.out_features,
        },
        path,
        "Q-network",
    )
    return path


def load_policy(path: Path) -> QNetwork:
    saved = torchfile.load(path, "Q-network (qnetwork.pt)")
    qnet = QNetwork(OmegaConf.create(saved["network"]), saved["obs_shape"], saved["n_actions"])
    qnet.load_state_dict(saved["state_dict"])
    return qnet.eval()
