"""The networks: layer specs and the mirrored decoder (layers), the Q-network and auto-encoder and
their initialisation (networks), and the train/eval mode switch (mode). Their public names are here."""

from daqn.nets.layers import build_decoder, build_encoder, input_shape, weighted_layers
from daqn.nets.mode import evaluating
from daqn.nets.networks import AutoEncoder, EncoderModel, Preprocess, QNetwork, initialise

__all__ = [
    "AutoEncoder",
    "EncoderModel",
    "Preprocess",
    "QNetwork",
    "build_decoder",
    "build_encoder",
    "evaluating",
    "initialise",
    "input_shape",
    "weighted_layers",
]
