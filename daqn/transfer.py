"""Copy pretrained encoder weights into a Q-network's encoder."""

from torch import nn

from daqn.errors import ConfigError
from daqn.nets import weighted_layers


def resolve_depth(depth: int | str, encoder: nn.Sequential) -> int:
    """`transfer.depth` as a number of weighted layers: 'all' or 0 … len(weighted layers)."""
    available = len(weighted_layers(encoder))
    if depth == "all":
        return available
    if not isinstance(depth, int) or isinstance(depth, bool) or not 0 <= depth <= available:
        raise ConfigError(f"transfer.depth={depth!r}; valid: 'all' or an integer 0..{available}")
    return depth


def copy(source: nn.Sequential, target: nn.Sequential, depth: int | str, freeze: bool = False) -> list[str]:
    """Copy the first `depth` weighted layers of `source` into `target`; return their names.

    Layers past `depth`, and anything outside the encoder (the Q head), keep their own
    random initialisation. With `freeze`, the copied layers are not trained further.
    """
    layers = weighted_layers(source)[: resolve_depth(depth, source)]
    if weighted_layers(target) != weighted_layers(source):
        raise ConfigError("auto-encoder and Q-network encoders differ; both must come from env.network")
    for i in layers:
        target[i].load_state_dict(source[i].state_dict())
    set_frozen(target, depth, freeze)
    return [f"encoder.{i}" for i in layers]


def set_frozen(encoder: nn.Sequential, depth: int | str, freeze: bool) -> None:
    """Whether the first `depth` weighted layers train (a resumed run re-applies what `copy` set)."""
    for i in weighted_layers(encoder)[: resolve_depth(depth, encoder)]:
        for p in encoder[i].parameters():
            p.requires_grad_(not freeze)
