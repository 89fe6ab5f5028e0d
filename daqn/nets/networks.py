"""The two networks built from `env.network`: the Q-network (encoder + linear head) and the
auto-encoder (the same encoder + its mirror), and how their weights start (`semantics.init`)."""

from collections.abc import Sequence
from typing import TypeVar

import torch
from omegaconf import DictConfig
from torch import nn

from daqn.errors import ConfigError
from daqn.nets.layers import build_decoder, build_encoder, input_shape

INITS = ("keras", "torch")
M = TypeVar("M", bound=nn.Module)


class Preprocess(nn.Module):
    """Observation -> network input: images (uint8 HWC) become float CHW, then scaled."""

    def __init__(self, obs_shape: Sequence[int], scale: float):
        super().__init__()
        self.image = len(obs_shape) == 3
        self.scale = float(scale)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs.float()
        if self.image:
            x = x.permute(0, 3, 1, 2)
        return x * self.scale if self.scale != 1.0 else x


class EncoderModel(nn.Module):
    """A network around the shared encoder built from `env.network` (its input's preprocessing first):
    the Q-network, and every pretraining model, whose encoder transfer copies."""

    def __init__(self, network: DictConfig, obs_shape: Sequence[int]):
        super().__init__()
        self.preprocess = Preprocess(obs_shape, network.input_scale)
        self.encoder, self.shapes = build_encoder(network.encoder, input_shape(obs_shape), network.get("padding", "valid"))
        if len(self.shapes[-1]) != 1:
            raise ConfigError(f"the encoder must end in a flat layer for the Q head, got shape {self.shapes[-1]}")
        self.code_size = int(self.shapes[-1][0])  # the width of what the encoder hands on


class QNetwork(EncoderModel):
    """Encoder + a randomly initialised linear head with one output per action."""

    def __init__(self, network: DictConfig, obs_shape: Sequence[int], n_actions: int):
        super().__init__(network, obs_shape)
        self.obs_shape = tuple(obs_shape)
        self.head = nn.Linear(self.code_size, n_actions)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.encoder(self.preprocess(obs)))


class AutoEncoder(EncoderModel):
    """The same encoder as the Q-network, with a mirrored decoder that reconstructs its input."""

    def __init__(self, network: DictConfig, obs_shape: Sequence[int]):
        super().__init__(network, obs_shape)
        self.decoder = build_decoder(self.encoder, self.shapes, network.decoder_output, network.get("decoder", "transposed"))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Reconstruction of an already preprocessed input."""
        return self.decoder(self.encoder(x))


def initialise(module: M, scheme: str) -> M:
    """`keras`: Glorot-uniform weights and zero biases, as Keras' Dense, Conv2D and Conv2DTranspose
    start (the paper's networks); `torch`: PyTorch's defaults, left as built. Uses torch's RNG."""
    if scheme not in INITS:
        raise ConfigError(f"semantics.init={scheme!r}; valid: {', '.join(INITS)}")
    if scheme == "keras":
        for layer in module.modules():
            if isinstance(layer, (nn.Linear, nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.xavier_uniform_(layer.weight)  # fans include the kernel area, as Keras counts them
                if layer.bias is not None:
                    nn.init.zeros_(layer.bias)
    return module


# Layers known to compute the same in training and eval mode (by exact type: a subclass may read
# `self.training`); a network of these alone needs no mode switch. Anything else is switched.
