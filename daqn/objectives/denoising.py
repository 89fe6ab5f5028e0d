"""The denoising auto-encoder (Vincent et al. 2008): reconstruct the clean input from a corrupted one."""

from dataclasses import dataclass

import torch
from omegaconf import DictConfig
from torch.nn import functional as F

from daqn import optim
from daqn.errors import ConfigError
from daqn.nets import AutoEncoder, EncoderModel
from daqn.objectives import Objective, Step, check_level, noise_like, uniform_like
from daqn.precision import Forward

NOISES = ("gaussian", "masking")


@dataclass(frozen=True)
class Denoising(Objective):
    noise: str = "gaussian"  # gaussian: x + level * N(0, 1); masking: each input value zeroed with probability level
    level: float = 0.1

    def check_settings(self) -> None:
        if self.noise not in NOISES:
            raise ConfigError(f"pretrain.objective.noise={self.noise!r}; valid: {', '.join(NOISES)}")
        check_level(self.level, "pretrain.objective.level", high=1.0 if self.noise == "masking" else 10.0)

    def build(self, network: DictConfig, obs_shape: tuple) -> EncoderModel:
        return AutoEncoder(network, obs_shape)

    def corrupt(self, x: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        if self.noise == "gaussian":
            return x + self.level * noise_like(x, generator)
        return x * (uniform_like(x, generator) >= self.level)

    def step(
        self, model: EncoderModel, optimizer: torch.optim.Optimizer, corpus: torch.Tensor, stride: int | None, forward: Forward
    ) -> Step:
        def step(x: torch.Tensor, idx: torch.Tensor, generator: torch.Generator) -> dict[str, float]:
            corrupted = self.corrupt(x, generator)
            with forward():
                reconstruction = model(corrupted)
            return {"loss": optim.descend(optimizer, F.mse_loss(reconstruction.float(), x))}

        return step
