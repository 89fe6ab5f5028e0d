"""Auto-encoder pretraining: reconstruct the corpus with MSE, then hand over the encoder."""

import functools
import hashlib
import logging
import math
from collections.abc import Callable
from pathlib import Path

import cv2
import gymnasium
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from daqn import optim, paths, torchfile
from daqn.dense import reconstruction_step_of
from daqn.errors import ConfigError, number_in
from daqn.nets import AutoEncoder, initialise
from daqn.terminal import Progress

PACKAGE = Path(__file__).resolve().parent
# The code a trained auto-encoder depends on: its training, the networks and optimisers, the data and the envs.
CODE = ("autoencoder.py", "corpora.py", "nets/*.py", "dense.py", "optim.py", "data/*.py", "envs/*.py")

log = logging.getLogger(__name__)


AUGMENTS = ("shift", "rotate", "flip")


def check_augment(aug: object) -> None:
    """`autoencoder.augment` is null or a section of shift (a fraction), rotate (degrees) and flip (true/false)."""
    if aug is None:
        return
    if not isinstance(aug, DictConfig) or set(aug) - set(AUGMENTS):
        shown = aug if not isinstance(aug, DictConfig) else ", ".join(sorted(set(aug) - set(AUGMENTS)))
        raise ConfigError(f"autoencoder.augment={shown}; it must be null or a section with {', '.join(AUGMENTS)}")
    number_in(aug.get("shift", 0), "autoencoder.augment.shift", 0.0, 1.0)
    number_in(aug.get("rotate", 0), "autoencoder.augment.rotate", 0.0, 180.0)
    if not isinstance(aug.get("flip", False), bool):
        raise ConfigError(f"autoencoder.augment.flip={aug.flip!r}; it must be true or false")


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
    init: str = "keras",
) -> AutoEncoder:
    """Train an auto-encoder on `corpus` (observations); logs `ae/loss` per epoch (step = epoch).

    With `autoencoder.augment`, each batch is freshly shifted/rotated/flipped and the
    auto-encoder reconstructs the augmented image. `init` is `semantics.init` (nets.initialise).
    """
    with torch.random.fork_rng(devices=[]):  # leave the caller's RNG stream untouched
        torch.manual_seed(seed)
        ae = initialise(AutoEncoder(network, corpus.shape[1:]), init).to(device)
        optimizer = optim.make(ae_cfg.optimizer, ae.parameters(), ae_cfg.lr, where="autoencoder")
        step = reconstruction_step_of(ae, optimizer)
        data = torch.from_numpy(corpus)
        order = torch.Generator().manual_seed(seed)
        batches = math.ceil(len(data) / ae_cfg.batch_size)
        with Progress(ae_cfg.epochs * batches, "auto-encoder", "batches") as progress:
            for epoch in range(1, ae_cfg.epochs + 1):
                losses = []
                for idx in torch.randperm(len(data), generator=order).split(ae_cfg.batch_size):
                    x = ae.preprocess(data[idx].to(device))
                    if ae_cfg.augment:
                        x = augment(x, ae_cfg.augment, order)
                    losses.append(step(x))
                    progress.advance()
                log_metrics({"ae/loss": float(np.mean(losses))}, epoch)
                log.info("auto-encoder epoch %d/%d: loss %.5g", epoch, ae_cfg.epochs, np.mean(losses))
    return ae


@torch.no_grad()
def reconstruction_grid(ae: AutoEncoder, observations: np.ndarray, device: torch.device, scale: int = 2) -> np.ndarray:
    """Inputs (top row) over their reconstructions (bottom row), as one RGB uint8 image; a stacked
    observation (Atari) shows its newest frame."""
    x = ae.preprocess(torch.from_numpy(np.ascontiguousarray(observations)).to(device))
    rows = []
    for batch in (x, ae(x)):
        frames = batch if batch.shape[1] == 3 else batch[:, -1:].expand(-1, 3, -1, -1)
        pixels = (frames.clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy()
        rows.append(np.concatenate(list(pixels), axis=1))
    grid = np.concatenate(rows, axis=0)
    return cv2.resize(grid, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


@functools.cache
def code_digest() -> str:
    """SHA-256 over the source files an auto-encoder's weights depend on, read once per process:
    the code a long sweep worker runs, even if the files change under it."""
    digest = hashlib.sha256()
    for path in sorted(p for pattern in CODE for p in PACKAGE.glob(pattern)):
        digest.update(str(path.relative_to(PACKAGE)).encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def corpus_key(cfg: DictConfig, data: dict) -> str:
    """What determines the corpus: the env, the corpus settings, the seed and `data` (corpus_fingerprint).
    Its MLflow data set's digest, and part of the auto-encoder's key."""
    identity = OmegaConf.to_container(OmegaConf.masked_copy(cfg, ["env", "pretrain", "seed"]), resolve=True)
    return paths.json_digest([identity, data], 16)


def cache_key(cfg: DictConfig, data: dict) -> str:
    """Everything that determines a trained auto-encoder, so that reuse never returns a stale one:
    the env (data and network), corpus, settings, seed and initialisation; the corpus's `data`
    (the env plug-in's corpus_fingerprint: MNIST file, photo folder, generator version); our code;
    and the libraries that compute it."""
    identity = OmegaConf.to_container(OmegaConf.masked_copy(cfg, ["env", "pretrain", "autoencoder", "seed"]), resolve=True)
    assert isinstance(identity, dict)
    for how_it_is_found in ("reuse", "wait_minutes"):
        identity["autoencoder"].pop(how_it_is_found, None)
    identity |= {
        "init": cfg.semantics.init,
        "data": data,
        "corpus": corpus_key(cfg, data),
        "code": code_digest(),
        "libraries": {
            "torch": torch.__version__,
            "numpy": np.__version__,
            "gymnasium": gymnasium.__version__,
            "opencv": cv2.__version__,
        },
    }
    return paths.json_digest(identity)


def load(network: DictConfig, obs_shape: tuple, path: Path, device: torch.device) -> AutoEncoder:
    ae = AutoEncoder(network, obs_shape).to(device)
    ae.load_state_dict(torchfile.load(path, "auto-encoder (autoencoder.pt)"))
    return ae
