"""Contrastive pretraining: InfoNCE over a projection head that is dropped at transfer.

A batch's anchors are matched against their positives among the batch (the other positives are
the negatives), by cosine similarity over `temperature`. Positives are, with `positives: auto`:
- the next observation of the same rollout where the corpus has time order (random-policy
  rollouts: CartPole, Breakout), as ATC (Stooke et al. 2021) pretrains an encoder with no reward;
  a rollout's episode end pairs its last observation with the next episode's first, a rare wrong pair;
- otherwise two random shifts of one image (CURL, Laskin et al. 2020; DrQ), or for vectors two
  Gaussian jitters.
With `momentum`, the positives go through a slowly following copy of the encoder and head (the
momentum target of MoCo and CURL); null sends both through the online network (SimCLR).
"""

import copy
from dataclasses import dataclass

import torch
from omegaconf import DictConfig
from torch import nn
from torch.nn import functional as F

from daqn import optim
from daqn.data.augment import augment
from daqn.errors import ConfigError
from daqn.nets import EncoderModel
from daqn.objectives import Objective, Step, check_level, noise_like
from daqn.precision import Forward

POSITIVES = ("auto", "temporal", "augmented")


class ContrastiveModel(EncoderModel):
    """The shared encoder under a two-layer projection head."""

    def __init__(self, network: DictConfig, obs_shape: tuple, projection: int):
        super().__init__(network, obs_shape)
        self.projection = nn.Sequential(nn.Linear(self.code_size, projection), nn.ReLU(), nn.Linear(projection, projection))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Unit-length projections of a preprocessed batch."""
        return F.normalize(self.projection(self.encoder(x)), dim=1)


@dataclass(frozen=True)
class Contrastive(Objective):
    temperature: float = 0.1
    projection: int = 128
    momentum: float | None = 0.99  # the target's share of itself per step (MoCo/CURL); null: no target
    positives: str = "auto"
    shift: float = 0.1  # augmented positives: images shifted by up to this share of their size; vectors jittered by it

    def check_settings(self) -> None:
        if self.positives not in POSITIVES:
            raise ConfigError(f"pretrain.objective.positives={self.positives!r}; valid: {', '.join(POSITIVES)}")
        if not (isinstance(self.temperature, int | float) and self.temperature > 0):
            raise ConfigError(f"pretrain.objective.temperature={self.temperature!r}; valid: a number > 0")
        if not (isinstance(self.projection, int) and self.projection > 0):
            raise ConfigError(f"pretrain.objective.projection={self.projection!r}; valid: a positive integer")
        if self.momentum is not None:
            check_level(self.momentum, "pretrain.objective.momentum")
        check_level(self.shift, "pretrain.objective.shift")

    def build(self, network: DictConfig, obs_shape: tuple) -> EncoderModel:
        return ContrastiveModel(network, obs_shape, self.projection)

    def temporal(self, stride: int | None) -> bool:
        if self.positives == "temporal" and stride is None:
            raise ConfigError("pretrain.objective.positives=temporal, but this corpus has no time order; valid: auto, augmented")
        return self.positives == "temporal" or (self.positives == "auto" and stride is not None)

    def anchors(self, corpus_size: int, stride: int | None) -> int:
        return corpus_size - stride if self.temporal(stride) and stride is not None else corpus_size

    def view(self, x: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """A random view of a batch: a shifted image, or a jittered vector."""
        if x.dim() == 4:
            return augment(x, DictConfig({"shift": self.shift, "rotate": 0.0, "flip": False}), generator)
        return x + self.shift * noise_like(x, generator)

    def step(
        self, model: EncoderModel, optimizer: torch.optim.Optimizer, corpus: torch.Tensor, stride: int | None, forward: Forward
    ) -> Step:
        assert isinstance(model, ContrastiveModel)
        temporal = self.temporal(stride)
        target = copy.deepcopy(model).requires_grad_(False) if self.momentum is not None else None
        online, following = list(model.parameters()), list(target.parameters()) if target is not None else []

        def step(x: torch.Tensor, idx: torch.Tensor, generator: torch.Generator) -> dict[str, float]:
            if temporal:
                anchor, positive = x, model.preprocess(corpus[idx + int(stride or 0)].to(x.device))
            else:
                anchor, positive = self.view(x, generator), self.view(x, generator)
            with forward():
                queries = model(anchor)
                if target is not None:
                    with torch.no_grad():
                        keys = target(positive)
                else:
                    keys = model(positive)
            logits = queries.float() @ keys.float().t() / self.temperature
            labels = torch.arange(len(logits), device=logits.device)
            loss = optim.descend(optimizer, F.cross_entropy(logits, labels))
            if target is not None:
                with torch.no_grad():
                    torch._foreach_lerp_(following, online, 1.0 - float(self.momentum))  # type: ignore[arg-type]
            return {"loss": loss, "accuracy": (logits.argmax(1) == labels).float().mean().item()}

        return step

    def shows(self) -> str:
        return "retrievals"

    @torch.no_grad()
    def picture(self, model: EncoderModel, shown: torch.Tensor, pool: torch.Tensor) -> list[torch.Tensor]:
        """The inputs over their nearest neighbours in the pool by the encoder's features (cosine)."""
        queries, candidates = (F.normalize(model.encoder(batch), dim=1) for batch in (shown, pool))
        return [shown, pool[(queries @ candidates.t()).argmax(1)]]
