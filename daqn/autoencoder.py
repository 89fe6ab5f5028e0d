"""Auto-encoder pretraining: reconstruct the corpus with MSE, then hand over the encoder."""

import hashlib
import logging
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from daqn.dqn.learner import make_optimizer
from daqn.nets import AutoEncoder

log = logging.getLogger(__name__)


def augment(x: torch.Tensor, aug: DictConfig, generator: torch.Generator) -> torch.Tensor:
    """Random shift, rotation and horizontal flip of an image batch (N, C, H, W), on x's device."""
    n = x.shape[0]
    draws = torch.rand(n, 4, generator=generator).to(x.device)
    angle = (draws[:, 0] * 2 - 1) * math.radians(aug.rotate)
    flip = torch.where(draws[:, 1] < 0.5, -1.0, 1.0) if aug.flip else torch.ones(n, device=x.device)
    shift = (draws[:, 2:] * 2 - 1) * aug.shift * 2  # affine_grid spans [-1, 1]: a width is 2
    cos, sin = torch.cos(angle), torch.sin(angle)
    theta = torch.stack([torch.stack([cos * flip, -sin, shift[:, 0]], 1), torch.stack([sin * flip, cos, shift[:, 1]], 1)], 1)
    grid = torch.nn.functional.affine_grid(theta, list(x.shape), align_corners=False)
    return torch.nn.functional.grid_sample(x, grid, padding_mode="border", align_corners=False)


def fit(
    network: DictConfig,
    corpus: np.ndarray,
    ae_cfg: DictConfig,
    seed: int,
    device: torch.device,
    log_metrics: Callable[[dict, int], None],
) -> AutoEncoder:
    """Train an auto-encoder on `corpus` (observations); logs `ae/loss` per epoch (step = epoch).

    With `autoencoder.augment`, each batch is freshly shifted/rotated/flipped and the
    auto-encoder reconstructs the augmented image.
    """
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
                if ae_cfg.augment:
                    x = augment(x, ae_cfg.augment, order)
                loss = torch.nn.functional.mse_loss(ae(x), x)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                losses.append(loss.item())
            log_metrics({"ae/loss": float(np.mean(losses))}, epoch)
            log.info("auto-encoder epoch %d/%d: loss %.5g", epoch, ae_cfg.epochs, np.mean(losses))
    return ae


def cache_key(cfg: DictConfig) -> str:
    """Everything that determines a trained auto-encoder: env (data and network), corpus, settings, seed."""
    identity = OmegaConf.to_container(OmegaConf.masked_copy(cfg, ["env", "pretrain", "autoencoder", "seed"]), resolve=True)
    identity["autoencoder"].pop("reuse", None)
    return hashlib.sha256(OmegaConf.to_yaml(OmegaConf.create(identity)).encode()).hexdigest()[:20]


def load(network: DictConfig, obs_shape: tuple, path: Path, device: torch.device) -> AutoEncoder:
    ae = AutoEncoder(network, obs_shape).to(device)
    ae.load_state_dict(torch.load(path, map_location=device))
    return ae
