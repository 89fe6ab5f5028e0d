"""How an encoder learns without rewards: one module and one `conf/objective/` file per objective.

Every objective trains the same encoder (`env.network.encoder`, as the Q-network has it) under a
head of its own, which is dropped at transfer as the decoder is: `transfer=all|first`,
`transfer.depth` and `transfer.freeze` work unchanged.

    ae           reconstruct the input (the paper's auto-encoder; the default, bit for bit as before)
    denoising    reconstruct the clean input from a corrupted one (Vincent et al. 2008)
    vae          a Gaussian latent whose mean is the encoder's output; beta weighs the KL (Kingma & Welling
                 2014; Higgins et al. 2017)
    contrastive  InfoNCE over a projection head: temporal positives where the corpus has time order
                 (ATC, Stooke et al. 2021), else two augmentations of one image (CURL, Laskin et al. 2020)

An objective builds its model (`.preprocess`, `.encoder` and its head) and one training step.
The auto-encoder's run logs each of a step's terms as `ae/<term>` per epoch.
"""

from collections.abc import Callable
from dataclasses import dataclass

import hydra
import torch
from omegaconf import DictConfig

from daqn.errors import ConfigError
from daqn.nets import EncoderModel
from daqn.paths import CONF
from daqn.precision import Forward

# A step: (preprocessed batch, its corpus indices, the run's torch generator) -> {term: value}
Step = Callable[[torch.Tensor, torch.Tensor, torch.Generator], dict[str, float]]


@dataclass(frozen=True)
class Objective:
    """`name` is the `objective=` option and the tag `objective`."""

    name: str

    @staticmethod
    def of(section: DictConfig) -> "Objective":
        if not isinstance(section, DictConfig):  # `pretrain.objective=vae`: a value where the group's settings belong
            valid = ", ".join(sorted(p.stem for p in (CONF / "objective").glob("*.yaml")))
            raise ConfigError(
                f"pretrain.objective={section!r} replaces the objective's settings with a value; choose an objective "
                f"with objective={section} (a config group; valid: {valid}) and set its keys as pretrain.objective.KEY=..."
            )
        objective = hydra.utils.instantiate(section)
        if not isinstance(objective, Objective):
            raise ConfigError(
                f"pretrain.objective._target_={section.get('_target_')!r} does not build a daqn.objectives.Objective"
            )
        return objective

    @property
    def is_default(self) -> bool:
        """The paper's plain auto-encoder: method names and labels leave it unsaid."""
        return self.name == "ae"

    def check_settings(self) -> None:
        """Refuse, before any work, settings this objective cannot use, naming the valid ones."""

    def build(self, network: DictConfig, obs_shape: tuple) -> EncoderModel:
        """The model to pretrain: `.preprocess`, `.encoder` (copied at transfer) and the objective's head."""
        raise NotImplementedError

    def step(
        self, model: EncoderModel, optimizer: torch.optim.Optimizer, corpus: torch.Tensor, stride: int | None, forward: Forward
    ) -> Step:
        """One training step on a batch; `corpus` is the whole corpus (uint8 or float, as observed) and
        `stride` how far apart in it two consecutive observations of one rollout are (None: no time order).
        Its forward passes run in `forward` (daqn.precision), its loss and backward in fp32."""
        raise NotImplementedError

    def anchors(self, corpus_size: int, stride: int | None) -> int:
        """How many of the corpus's first observations a batch may draw (a temporal pair needs a successor)."""
        return corpus_size

    def shows(self) -> str:
        """What the pretraining run's picture shows: `reconstructions` or `retrievals`."""
        return "reconstructions"

    def picture(self, model: EncoderModel, shown: torch.Tensor, pool: torch.Tensor) -> list[torch.Tensor]:
        """The rows of the run's picture (preprocessed images): the inputs and their reconstructions by default."""
        return [shown, model(shown)]


def check_level(value: object, key: str, high: float = 1.0) -> None:
    if not (isinstance(value, int | float) and not isinstance(value, bool) and 0 <= value <= high):
        raise ConfigError(f"{key}={value!r}; valid: a number in [0, {high}]")


def noise_like(x: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Standard normal noise of x's shape, drawn on the CPU from `generator` (the same on any device)."""
    return torch.randn(x.shape, generator=generator).to(x.device)


def uniform_like(x: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Uniform [0, 1) draws of x's shape, from `generator` on the CPU."""
    return torch.rand(x.shape, generator=generator).to(x.device)
