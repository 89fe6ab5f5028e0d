"""The train/eval mode switch, skipped for networks whose layers compute the same in both."""

import weakref
from collections.abc import Iterator
from contextlib import contextmanager

from torch import nn

from daqn.nets.layers import Crop
from daqn.nets.networks import AutoEncoder, Preprocess, QNetwork
from daqn.nets.stacked import Stacked

_OURS = (Preprocess, QNetwork, AutoEncoder, Crop)  # their forward passes never read `self.training`

MODE_FREE = frozenset(
    {
        nn.Linear,
        nn.Conv2d,
        nn.ConvTranspose2d,
        nn.MaxPool2d,
        nn.Upsample,
        nn.ReLU,
        nn.Sigmoid,
        nn.Tanh,
        nn.Identity,
        nn.Flatten,
        nn.Unflatten,
        nn.Sequential,
        nn.ZeroPad2d,
    }
)
_mode_free: "weakref.WeakKeyDictionary[nn.Module | Stacked, bool]" = weakref.WeakKeyDictionary()


@contextmanager
def evaluating(module: nn.Module | Stacked) -> Iterator[nn.Module | Stacked]:
    """`module` (or replicates stacked as one) in eval mode (dropout off) for acting and evaluation, its previous
    mode restored after.

    A network with no mode-dependent layer is left as it is: the switch walks every submodule
    twice, which on a small network costs more than acting itself."""
    if module not in _mode_free:
        _mode_free[module] = all(type(m) in MODE_FREE or type(m) in _OURS for m in module.modules())
    if _mode_free[module]:
        yield module
        return
    was_training = module.training
    module.eval()
    try:
        yield module
    finally:
        module.train(was_training)
