"""The paper's objective: the auto-encoder reconstructs its input with MSE (Kimura 2018, Sec. II)."""

from dataclasses import dataclass

import torch
from omegaconf import DictConfig

from daqn.dense import reconstruction_step_of
from daqn.nets import AutoEncoder, EncoderModel
from daqn.objectives import Objective, Step
from daqn.precision import Forward


@dataclass(frozen=True)
class AutoEncoding(Objective):
    def build(self, network: DictConfig, obs_shape: tuple) -> EncoderModel:
        return AutoEncoder(network, obs_shape)

    def step(
        self, model: EncoderModel, optimizer: torch.optim.Optimizer, corpus: torch.Tensor, stride: int | None, forward: Forward
    ) -> Step:
        assert isinstance(model, AutoEncoder)
        reconstruct = reconstruction_step_of(model, optimizer, forward)  # written out for dense networks, the same numbers
        return lambda x, idx, generator: {"loss": reconstruct(x)}
