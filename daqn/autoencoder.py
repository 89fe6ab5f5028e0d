"""Auto-encoder pretraining: reconstruct the corpus with MSE, then hand over the encoder."""

import logging
from collections.abc import Callable

import numpy as np
import torch
from omegaconf import DictConfig

from daqn.dqn.learner import make_optimizer
from daqn.nets import AutoEncoder

log = logging.getLogger(__name__)


def fit(
    network: DictConfig,
    corpus: np.ndarray,
    ae_cfg: DictConfig,
    seed: int,
    device: torch.device,
    log_metrics: Callable[[dict, int], None],
) -> AutoEncoder:
    """Train an auto-encoder on `corpus` (observations); logs `ae/loss` per epoch (step = epoch)."""
    with torch.random.fork_rng(devices=[]):  # leave the caller's RNG stream untouched
        torch.manual_seed(seed)
        ae = AutoEncoder(network, corpus.shape[1:]).to(device)
        optimizer = make_optimizer(ae_cfg.optimizer, ae.parameters(), ae_cfg.lr)
        data = torch.from_numpy(corpus)
        order = torch.Generator().manual_seed(seed)
        for epoch in range(1, ae_cfg.epochs + 1):
            losses = []
            for idx in torch.randperm(len(data), generator=order).split(ae_cfg.batch_size):
                x = ae.preprocess(data[idx].to(device))
                loss = torch.nn.functional.mse_loss(ae(x), x)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                losses.append(loss.item())
            log_metrics({"ae/loss": float(np.mean(losses))}, epoch)
            log.info("auto-encoder epoch %d/%d: loss %.5g", epoch, ae_cfg.epochs, np.mean(losses))
    return ae
