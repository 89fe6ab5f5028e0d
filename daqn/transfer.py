"""How a pretrained encoder reaches the Q-network: which of its weighted layers are copied, and
whether they keep training. Resolved once per run from `conf/transfer/` (`Transfer.of`); a new
transfer mode is a YAML file there (`depth`, `freeze`)."""

from dataclasses import dataclass

from omegaconf import DictConfig
from torch import nn

from daqn.errors import ConfigError, boolean
from daqn.nets import weighted_layers


@dataclass(frozen=True)
class Transfer:
    depth: int | str  # as configured: 'all' or a number of weighted layers (the method's name reads it)
    layers: tuple[int, ...]  # the encoder indices of the copied layers
    freeze: bool

    @staticmethod
    def of(transfer: DictConfig, encoder: nn.Sequential) -> "Transfer":
        """`transfer.depth` ('all' or 0 … the encoder's weighted layers) resolved against `encoder`."""
        available = weighted_layers(encoder)
        depth = transfer.depth
        if depth != "all" and (not isinstance(depth, int) or isinstance(depth, bool) or not 0 <= depth <= len(available)):
            raise ConfigError(f"transfer.depth={depth!r}; valid: 'all' or an integer 0..{len(available)}")
        boolean(transfer.freeze, "transfer.freeze")
        count = len(available) if depth == "all" else depth
        return Transfer(depth, tuple(available[:count]), bool(transfer.freeze))

    @property
    def names(self) -> list[str]:
        """The copied layers as the lineage tag `transferred_layers` names them."""
        return [f"encoder.{i}" for i in self.layers]

    def copy(self, source: nn.Sequential, target: nn.Sequential) -> list[str]:
        """Copy the layers from `source` (the auto-encoder's encoder) into `target`; return their names.

        Layers past the depth, and anything outside the encoder (the Q head), keep their own
        random initialisation. With `freeze`, the copied layers are not trained further.
        """
        if weighted_layers(target) != weighted_layers(source):
            raise ConfigError("auto-encoder and Q-network encoders differ; both must come from env.network")
        for i in self.layers:
            target[i].load_state_dict(source[i].state_dict())
        self.set_frozen(target, self.freeze)
        return self.names

    def set_frozen(self, encoder: nn.Sequential, freeze: bool) -> None:
        """Whether the copied layers train (a resumed run re-applies what `copy` set)."""
        for i in self.layers:
            for p in encoder[i].parameters():
                p.requires_grad_(not freeze)
