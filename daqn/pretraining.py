"""Pretraining the encoder without rewards: the paper's auto-encoder or another objective
(daqn.objectives) trained on the corpus, then its encoder handed over; the pretrained model's
reuse key."""

import functools
import hashlib
import logging
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import gymnasium
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from daqn import dense, optim, paths, precision, torchfile
from daqn.data.augment import augment
from daqn.dense import DenseChain
from daqn.nets import EncoderModel, initialise
from daqn.nets.stacked import Stacked
from daqn.objectives import Objective
from daqn.terminal import Progress

PACKAGE = Path(__file__).resolve().parent
# The code a trained auto-encoder depends on: its training, the networks and optimisers, the data and the envs.
CODE = ("pretraining.py", "corpora.py", "objectives/*.py", "nets/*.py", "dense.py", "optim.py", "data/*.py", "envs/*.py")

log = logging.getLogger(__name__)


def fit(
    objective: Objective,
    network: DictConfig,
    corpus: np.ndarray,
    ae_cfg: DictConfig,
    seed: int,
    device: torch.device,
    log_metrics: Callable[[dict, int], None],
    init: str = "keras",
    stride: int | None = None,
    arithmetic: str = "fp32",
) -> EncoderModel:
    """Pretrain `objective`'s model on `corpus` (observations; `stride` apart are consecutive ones of a
    rollout, None: no time order); logs each of the step's terms as `ae/<term>` per epoch (step = epoch).

    With `autoencoder.augment`, each batch is freshly shifted/rotated/flipped before the objective
    sees it. `init` is `semantics.init` (nets.initialise); `arithmetic` is `precision` (daqn.precision).
    """
    with torch.random.fork_rng(devices=[]):  # leave the caller's RNG stream untouched
        model = initial_model(objective, network, corpus.shape[1:], seed, init, device, arithmetic)
        optimizer = optim.make(ae_cfg.optimizer, model.parameters(), ae_cfg.lr, where="autoencoder")
        data = torch.from_numpy(corpus)
        step = objective.step(model, optimizer, data, stride, precision.forward(arithmetic, device))
        order = torch.Generator().manual_seed(seed)
        anchors = objective.anchors(len(data), stride)
        batches = math.ceil(anchors / ae_cfg.batch_size)
        with Progress(ae_cfg.epochs * batches, "pretraining", "batches") as progress:
            for epoch in range(1, ae_cfg.epochs + 1):
                terms: dict[str, list[float]] = {}
                for idx in torch.randperm(anchors, generator=order).split(ae_cfg.batch_size):
                    x = model.preprocess(data[idx].to(device))
                    if ae_cfg.augment:
                        x = augment(x, ae_cfg.augment, order)
                    for term, value in step(x, idx, order).items():
                        terms.setdefault(term, []).append(value)
                    progress.advance()
                means = {term: float(np.mean(values)) for term, values in terms.items()}
                for term, value in means.items():
                    if not math.isfinite(value):  # the run ends FAILED: never reused
                        raise FloatingPointError(f"ae/{term} is {value} at epoch {epoch}; lower autoencoder.lr")
                log_metrics({f"ae/{term}": value for term, value in means.items()}, epoch)
                log.info(
                    "%s epoch %d/%d: %s",
                    objective.name,
                    epoch,
                    ae_cfg.epochs,
                    "  ".join(f"{k} {v:.5g}" for k, v in means.items()),
                )
    return model


def initial_model(
    objective: Objective,
    network: DictConfig,
    obs_shape: tuple,
    seed: int,
    init: str,
    device: torch.device,
    arithmetic: str = "fp32",
) -> EncoderModel:
    """Seed `seed`'s model before pretraining (it draws from torch's global generator: fork it around the call)."""
    torch.manual_seed(seed)
    return precision.prepare(initialise(objective.build(network, obs_shape), init).to(device), arithmetic)


def fit_seeds(
    objective: Objective,
    network: DictConfig,
    corpora: Sequence[np.ndarray],
    ae_cfg: DictConfig,
    seeds: Sequence[int],
    device: torch.device,
    log_metrics: Sequence[Callable[[dict, int], None]],
    init: str = "keras",
    stride: int | None = None,
    arithmetic: str = "fp32",
) -> list[EncoderModel]:
    """K >= 1 seeds' models, each pretrained on its own corpus as `fit` trains it: K > 1 as one (`fit_together`)
    where `apart` finds nothing against it, else seed by seed, with one line saying why."""
    if len(seeds) > 1:
        why = apart(objective, network, corpora, ae_cfg, arithmetic)
        shown = ", ".join(map(str, seeds))
        if why is None:
            print(f"pretraining seeds {shown} together", flush=True)
            return fit_together(objective, network, corpora, ae_cfg, seeds, device, log_metrics, init)
        print(f"pretraining seeds {shown} one by one: {why}", flush=True)
    return [
        fit(objective, network, corpus, ae_cfg, seed, device, log_to, init, stride, arithmetic)
        for corpus, seed, log_to in zip(corpora, seeds, log_metrics, strict=True)
    ]


def apart(
    objective: Objective, network: DictConfig, corpora: Sequence[np.ndarray], ae_cfg: DictConfig, arithmetic: str
) -> str | None:
    """Why K seeds' models cannot pretrain as one (`fit_together`), or None where they can: the paper's auto-encoder
    on a dense chain (CartPole's), in fp32, without augmentation, on corpora of one size."""
    if not objective.is_default:
        return f"objective={objective.name} has no batched step (only the paper's auto-encoder has)"
    if ae_cfg.augment:
        return "autoencoder.augment draws each seed's shifts batch by batch"
    if arithmetic != "fp32":
        return f"precision={arithmetic} (the batched step is fp32's)"
    if DenseChain.of(objective.build(network, corpora[0].shape[1:])) is None:
        return "its network is not a chain of dense layers"
    sizes = sorted({len(corpus) for corpus in corpora})
    if len(sizes) > 1:
        return f"their corpora differ in size ({sizes})"
    return None


def fit_together(
    objective: Objective,
    network: DictConfig,
    corpora: Sequence[np.ndarray],
    ae_cfg: DictConfig,
    seeds: Sequence[int],
    device: torch.device,
    log_metrics: Sequence[Callable[[dict, int], None]],
    init: str = "keras",
) -> list[EncoderModel]:
    """`fit` for K seeds at once (where nothing is `apart`), one model each, as `fit` would train it within rounding:
    its own initial weights, corpus and batch order (its seed's generator), its own loss logged to its own
    `log_metrics`. The K auto-encoders are stacked (daqn.nets.stacked) and take the written-out dense step
    (daqn.dense) as one batched computation, one optimiser step over the stacked tensors (elementwise: each
    replicate's own). The corpora must be of one size, so that every seed's epoch has the same batches."""
    sizes = {len(corpus) for corpus in corpora}
    if len(sizes) != 1:
        raise ValueError(f"the seeds' corpora differ in size ({sorted(sizes)}): they cannot pretrain together")
    with torch.random.fork_rng(devices=[]):
        models = [initial_model(objective, network, corpora[0].shape[1:], seed, init, device) for seed in seeds]
    stacked = Stacked(models)
    chain = DenseChain.of_stacked(stacked)
    assert chain is not None, "`apart` says which models can"
    optimizer = optim.make(ae_cfg.optimizer, stacked.trainable(), ae_cfg.lr, where="autoencoder")
    data = [torch.from_numpy(corpus) for corpus in corpora]
    orders = [torch.Generator().manual_seed(seed) for seed in seeds]
    (samples,) = sizes
    batches = math.ceil(samples / ae_cfg.batch_size)
    with Progress(ae_cfg.epochs * batches, f"pretraining {len(seeds)} seeds together", "batches") as progress:
        for epoch in range(1, ae_cfg.epochs + 1):
            losses: list[torch.Tensor] = []
            epoch_orders = [torch.randperm(samples, generator=order).split(ae_cfg.batch_size) for order in orders]
            for indices in zip(*epoch_orders, strict=True):
                x = chain.input(torch.stack([own[idx] for own, idx in zip(data, indices, strict=True)]).to(device))
                losses.append(dense.reconstruction_gradients(chain, x))
                optimizer.step()
                progress.advance()
            means = torch.stack(losses).double().mean(dim=0).tolist()
            for seed, mean in zip(seeds, means, strict=True):
                if not math.isfinite(mean):
                    raise FloatingPointError(f"seed {seed}: ae/loss is {mean} at epoch {epoch}; lower autoencoder.lr")
            for log_to, mean in zip(log_metrics, means, strict=True):
                log_to({"ae/loss": mean}, epoch)
            log.info(
                "%s epoch %d/%d, seeds %s: loss %s",
                objective.name,
                epoch,
                ae_cfg.epochs,
                ", ".join(map(str, seeds)),
                " ".join(f"{m:.5g}" for m in means),
            )
    for k, model in enumerate(models):
        stacked.unstack(k, model)
    return models


@torch.no_grad()
def picture(
    objective: Objective, model: EncoderModel, shown: np.ndarray, pool: np.ndarray, device: torch.device, scale: int = 2
) -> np.ndarray:
    """The pretraining run's picture as one RGB uint8 image: the inputs (top row) over their
    reconstructions or, for an objective without a decoder, their nearest neighbours in `pool`
    (objective.picture); a stacked observation (Atari) shows its newest frame."""

    def preprocessed(observations: np.ndarray) -> torch.Tensor:
        return model.preprocess(torch.from_numpy(np.ascontiguousarray(observations)).to(device))

    rows = []
    for batch in objective.picture(model, preprocessed(shown), preprocessed(pool)):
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
    assert isinstance(identity, dict)
    identity["pretrain"].pop("objective", None)  # how the encoder learns from the corpus is not the corpus
    return paths.json_digest([identity, data], 16)


def cache_key(cfg: DictConfig, data: dict) -> str:
    """Everything that determines a trained auto-encoder, so that reuse never returns a stale one:
    the env (data and network), corpus, objective and its values, settings, seed and initialisation; the corpus's `data`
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


def load(objective: Objective, network: DictConfig, obs_shape: tuple, path: Path, device: torch.device) -> EncoderModel:
    """A pretrained model (its encoder and the objective's head) from its weights file."""
    model = objective.build(network, obs_shape).to(device)
    model.load_state_dict(torchfile.load(path, "pretrained model (autoencoder.pt)"))
    return model
