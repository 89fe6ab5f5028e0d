"""The variational auto-encoder (Kingma & Welling 2014) and beta-VAE (Higgins et al. 2017).

The latent's mean is the encoder's output, as the Q head will see it (its last layer's ReLU
included); a linear head on the mean gives the log-variance, and the mirrored decoder
reconstructs from a sample. The loss per sample is the squared error summed over the input
plus beta times the KL to N(0, I), both divided by the input's size, so that beta = 0 is the
plain auto-encoder's MSE on a noisy code and the optimiser's step sizes stay those of `ae`.
"""

from dataclasses import dataclass

import torch
from omegaconf import DictConfig
from torch import nn

from daqn import optim
from daqn.errors import ConfigError
from daqn.nets import AutoEncoder, EncoderModel
from daqn.objectives import Objective, Step, noise_like
from daqn.precision import Forward


class GaussianAutoEncoder(AutoEncoder):
    def __init__(self, network: DictConfig, obs_shape: tuple):
        super().__init__(network, obs_shape)
        width = self.code_size
        self.log_variance = nn.Linear(width, width)  # forward stays the auto-encoder's: the mean's reconstruction


@dataclass(frozen=True)
class Variational(Objective):
    beta: float = 1.0  # 1: the VAE; > 1: beta-VAE

    def check_settings(self) -> None:
        if not (isinstance(self.beta, int | float) and not isinstance(self.beta, bool) and self.beta >= 0):
            raise ConfigError(f"pretrain.objective.beta={self.beta!r}; valid: a number >= 0")

    def build(self, network: DictConfig, obs_shape: tuple) -> EncoderModel:
        return GaussianAutoEncoder(network, obs_shape)

    def step(
        self, model: EncoderModel, optimizer: torch.optim.Optimizer, corpus: torch.Tensor, stride: int | None, forward: Forward
    ) -> Step:
        assert isinstance(model, GaussianAutoEncoder)

        def step(x: torch.Tensor, idx: torch.Tensor, generator: torch.Generator) -> dict[str, float]:
            with forward():
                mean = model.encoder(x)
                log_variance = model.log_variance(mean)
            mean, log_variance = mean.float(), log_variance.float()
            code = mean + torch.exp(0.5 * log_variance) * noise_like(mean, generator)
            with forward():
                reconstruction = model.decoder(code)
            size = x[0].numel()
            squared_error = (reconstruction.float() - x).pow(2).flatten(1).sum(1)
            kl = -0.5 * (1 + log_variance - mean.pow(2) - log_variance.exp()).sum(1)
            loss = optim.descend(optimizer, (squared_error + self.beta * kl).mean() / size)
            return {"loss": loss, "reconstruction": squared_error.mean().item() / size, "kl": kl.mean().item()}

        return step
