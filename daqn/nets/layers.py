"""Layer specs -> modules: the encoder a spec in `env.network` describes, and its mirrored decoder.

A spec is a list of layers: {kind: dense, units}, {kind: conv, filters, kernel, stride, padding (pixels,
`valid` or `same` as Keras; the network's `padding` by default)}, {kind: maxpool, size}, {kind: dropout, p},
{kind: flatten} (added automatically before the first dense layer on image inputs). Every weighted layer
carries a ReLU, as in the paper. The decoder mirrors the encoder (dense -> dense, conv -> transposed conv,
or with `decoder: upsample` nearest up-sampling then a conv, maxpool -> up-sampling, dropout -> nothing),
so an auto-encoder's encoder and a Q-network's encoder have identical layers and their weights can be copied.
"""

from collections.abc import Sequence

import torch
from omegaconf import DictConfig
from torch import nn

from daqn.errors import ConfigError

LAYER_KINDS = ("dense", "conv", "maxpool", "dropout", "flatten")
DECODER_OUTPUTS = ("linear", "sigmoid")
DECODERS = ("transposed", "upsample")
PADDINGS = ("valid", "same")


def input_shape(obs_shape: Sequence[int]) -> tuple[int, ...]:
    """Shape the encoder sees for one observation (channels first for images)."""
    if len(obs_shape) == 3:
        h, w, c = obs_shape
        return (c, h, w)
    return tuple(obs_shape)


def _same_padding(size: int, kernel: int, stride: int) -> tuple[int, int]:
    """Keras' `padding="same"`: the output is ceil(size / stride); the padding needed for that is
    split with the odd pixel after (bottom, right). Torch's own "same" allows stride 1 only."""
    total = max((-(-size // stride) - 1) * stride + kernel - size, 0)
    return total // 2, total - total // 2


def _layer(spec: DictConfig, in_shape: tuple[int, ...], default_padding: int | str = "valid") -> nn.Module:
    kind = spec.kind
    if kind == "dense":
        if len(in_shape) != 1:
            raise ConfigError(f"dense layer needs a flat input, got shape {in_shape}; add {{kind: flatten}}")
        return nn.Sequential(nn.Linear(in_shape[0], spec.units), nn.ReLU())
    if kind == "conv":
        if len(in_shape) != 3:
            raise ConfigError(f"conv layer needs an image input (C, H, W), got shape {in_shape}")
        stride = spec.get("stride", 1)
        padding = spec.get("padding", default_padding)
        if padding == "valid":
            padding = 0
        if padding != "same":
            return nn.Sequential(nn.Conv2d(in_shape[0], spec.filters, spec.kernel, stride, padding), nn.ReLU())
        (top, bottom), (left, right) = (_same_padding(n, spec.kernel, stride) for n in in_shape[1:])
        conv = nn.Conv2d(in_shape[0], spec.filters, spec.kernel, stride, (top, left))
        if (top, left) == (bottom, right):
            return nn.Sequential(conv, nn.ReLU())
        # Keras/TF put the odd pixel at the bottom and right; Conv2d's padding is symmetric.
        conv.padding = (0, 0)
        return nn.Sequential(nn.ZeroPad2d((left, right, top, bottom)), conv, nn.ReLU())
    if kind == "maxpool":
        return nn.MaxPool2d(spec.size)
    if kind == "dropout":
        return nn.Dropout(spec.p)
    if kind == "flatten":
        return nn.Flatten()
    raise ConfigError(f"unknown layer kind {kind!r}; valid: {', '.join(LAYER_KINDS)}")


def _out_shape(module: nn.Module, in_shape: tuple[int, ...]) -> tuple[int, ...]:
    with torch.no_grad():
        return tuple(module(torch.zeros(1, *in_shape)).shape[1:])


def build_encoder(
    specs: Sequence[DictConfig], in_shape: tuple[int, ...], padding: int | str = "valid"
) -> tuple[nn.Sequential, list[tuple]]:
    """The encoder and the shape entering each of its layers (plus the output shape last).
    `padding` is the convolutions' default (`valid`, `same` as Keras, or pixels); a layer's own wins."""
    if not (padding in PADDINGS or isinstance(padding, int)):
        raise ConfigError(f"env.network.padding={padding!r}; valid: {', '.join(PADDINGS)} or a number of pixels")
    layers: list[nn.Module] = []
    shapes = [in_shape]
    for spec in specs:
        if spec.kind == "dense" and len(shapes[-1]) > 1:
            layers.append(nn.Flatten())
            shapes.append(_out_shape(layers[-1], shapes[-1]))
        layers.append(_layer(spec, shapes[-1], padding))
        shapes.append(_out_shape(layers[-1], shapes[-1]))
    if not weighted_layers(nn.Sequential(*layers)):
        raise ConfigError("env.network.encoder has no weighted layer (dense or conv)")
    return nn.Sequential(*layers), shapes


def _mirror(layer: nn.Module, in_shape: tuple, out_shape: tuple, last: bool, output: str, decoder: str) -> nn.Module:
    """The decoder layer that maps `out_shape` back to `in_shape`."""
    activation = (nn.Identity() if output == "linear" else nn.Sigmoid()) if last else nn.ReLU()
    if isinstance(layer, nn.Flatten):
        return nn.Unflatten(1, in_shape)
    if isinstance(layer, nn.Dropout):
        return nn.Identity()
    if isinstance(layer, nn.MaxPool2d):
        return nn.Upsample(size=in_shape[1:], mode="nearest")
    inner = next(m for m in layer.children() if isinstance(m, (nn.Linear, nn.Conv2d)))  # (pad,) module, ReLU
    if isinstance(inner, nn.Linear):
        return nn.Sequential(nn.Linear(inner.out_features, inner.in_features), activation)
    assert isinstance(inner, nn.Conv2d), f"no mirror for {inner}"
    if decoder == "upsample":  # Keras' UpSampling2D (nearest) to the layer's input size, then a same-padded conv
        conv_back = nn.Conv2d(inner.out_channels, inner.in_channels, inner.kernel_size, padding="same")  # type: ignore[arg-type]
        return nn.Sequential(nn.Upsample(size=in_shape[1:], mode="nearest"), conv_back, activation)
    # Conv2d stores 2-tuples (and we build no string padding); torch's stubs type them more loosely.
    conv = nn.ConvTranspose2d(inner.out_channels, inner.in_channels, inner.kernel_size, inner.stride, inner.padding)  # type: ignore[arg-type]
    pad = next((m for m in layer.children() if isinstance(m, nn.ZeroPad2d)), None)
    if pad is not None:  # undo the padded input, then cut the padding away
        left, _, top, _ = pad.padding
        padded = _out_shape(pad, in_shape)
        conv.output_padding = _size_gap(padded, _out_shape(conv, out_shape))
        return nn.Sequential(conv, Crop(top, left, in_shape[1:]), activation)
    # Strided convolutions lose rows/columns; output_padding restores the exact input size.
    conv.output_padding = _size_gap(in_shape, _out_shape(conv, out_shape))
    return nn.Sequential(conv, activation)


def _size_gap(wanted: tuple, natural: tuple) -> tuple[int, int]:
    return wanted[1] - natural[1], wanted[2] - natural[2]


class Crop(nn.Module):
    """The window of `size` at (top, left): a transposed convolution's output less its input's padding."""

    def __init__(self, top: int, left: int, size: Sequence[int]):
        super().__init__()
        self.top, self.left, self.size = top, left, tuple(size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x[..., self.top : self.top + self.size[0], self.left : self.left + self.size[1]]


def build_decoder(encoder: nn.Sequential, shapes: list[tuple], output: str, decoder: str = "transposed") -> nn.Sequential:
    """The encoder's mirror. `decoder`: how a convolution is undone, `transposed` (a transposed
    convolution) or `upsample` (nearest up-sampling, then a convolution: the paper's run names'
    reading, Keras' UpSampling2D)."""
    if output not in DECODER_OUTPUTS:
        raise ConfigError(f"env.network.decoder_output={output!r}; valid: {', '.join(DECODER_OUTPUTS)}")
    if decoder not in DECODERS:
        raise ConfigError(f"env.network.decoder={decoder!r}; valid: {', '.join(DECODERS)}")
    layers = list(encoder)
    last_weighted = min(weighted_layers(encoder))
    mirrored = [
        _mirror(layers[i], shapes[i], shapes[i + 1], last=(i == last_weighted), output=output, decoder=decoder)
        for i in reversed(range(len(layers)))
    ]
    return nn.Sequential(*mirrored)


def weighted_layers(encoder: nn.Sequential) -> list[int]:
    """Indices of the encoder layers that carry weights: the units `transfer.depth` counts."""
    return [i for i, layer in enumerate(encoder) if any(True for _ in layer.parameters())]
