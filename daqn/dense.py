"""Backpropagation written out for networks made only of dense layers (CartPole's).

On a 3x16 network autograd's bookkeeping (graph nodes, hooks, grad accumulation) costs more than
its arithmetic: half of a DQN update's time. A `DenseChain` runs the same kernels autograd would,
in the same order with the same operands: `linear` forward; the expressions of `huber_loss_backward`
and `mse_loss_backward`, `gather`'s scatter-add, `threshold_backward`'s for ReLU, `sigmoid_backward`,
and the two matrix products and the bias sum of `addmm`'s backward. Its gradients are therefore autograd's bit for
bit (tests/test_dense.py checks it), and a step through the optimiser is the one it would take.

A network is a chain when it is `Preprocess` (vector observations) followed by Linear layers
with ReLU, Sigmoid or no activation: `DenseChain.of` returns None for anything else (convolutions,
dropout, ...), which keeps autograd.

K replicates of a chain stacked as one (daqn.nets.stacked, a lockstep group's seeds) are a chain too
(`DenseChain.of_stacked`): weights [K, out, in], inputs [K, B, in], the same steps as batched matrix
products. vmap and autograd's bookkeeping cost a CartPole group more than its arithmetic; this is each
replicate's step within rounding (bmm's kernels are not mm's), checked by tests/test_stacked.py.

The trainers reach it through one seam each, and keep one code path whatever the network:
`forward_of` (acting and evaluation), `reconstruction_step_of` (the auto-encoder) and, for DQN,
daqn.dqn.learner.updater.
"""

from collections.abc import Callable, Iterable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from functools import partial

import torch
from torch import nn
from torch.nn import functional as F

from daqn import optim
from daqn.nets import AutoEncoder, QNetwork
from daqn.nets.stacked import Stacked


@dataclass(frozen=True)
class Layer:
    weight: torch.Tensor  # the module's own parameters: load_state_dict and optimisers update them in place
    bias: torch.Tensor
    activation: str  # "relu", "sigmoid" or "identity"


ACTIVATIONS = {nn.ReLU: "relu", nn.Sigmoid: "sigmoid"}


def _layers(modules: Iterable[nn.Module]) -> list[Layer] | None:
    """Linear layers each followed by at most one activation, as daqn.nets builds them; None otherwise."""
    layers: list[Layer] = []
    for module in modules:
        kind = type(module)
        if isinstance(module, nn.Sequential) and kind is nn.Sequential:
            inner = _layers(module)
            if inner is None:
                return None
            layers += inner
        elif isinstance(module, nn.Linear) and kind is nn.Linear and module.bias is not None:
            layers.append(Layer(module.weight, module.bias, "identity"))
        elif kind in ACTIVATIONS and layers and layers[-1].activation == "identity":
            layers[-1] = Layer(layers[-1].weight, layers[-1].bias, ACTIVATIONS[kind])
        elif kind is not nn.Identity:
            return None
    return layers


class DenseChain:
    """A network as its dense layers; callable like the network (no graph is recorded). Stacked replicates'
    layers hold [K, ...] tensors; `trainable`: which layers learn (their tensors' own flag where not given)."""

    def __init__(self, scale: float, layers: list[Layer], trainable: list[bool] | None = None):
        self.scale = scale
        self.layers = layers
        self.params = [p for layer in layers for p in (layer.weight, layer.bias)]
        self.trainable = [layer.weight.requires_grad for layer in layers] if trainable is None else trainable
        # Autograd computes no gradient below the lowest trainable parameter (frozen layers copied from an AE).
        self.lowest = min((i for i, learns in enumerate(self.trainable) if learns), default=len(layers))
        self.stacked = bool(layers) and layers[0].weight.dim() == 3

    @classmethod
    def of(cls, network: nn.Module) -> "DenseChain | None":
        """The chain of a Q-network or auto-encoder of dense layers, or None if it has any other part."""
        if type(network) is QNetwork and not network.preprocess.image:
            layers = _layers([network.encoder, network.head])
        elif type(network) is AutoEncoder and not network.preprocess.image:
            layers = _layers([network.encoder, network.decoder])
        else:
            return None
        return cls(network.preprocess.scale, layers) if layers else None

    @classmethod
    def of_stacked(cls, stacked: Stacked) -> "DenseChain | None":
        """The chain of replicates stacked as one, computing with the stacked tensors, or None if their network
        is not a chain."""
        chain = cls.of(stacked.base)
        if chain is None:
            return None
        names = {id(p): name for name, p in stacked.base.named_parameters()}
        params = stacked.params  # each requires grad as the replicates' layer does (a frozen transferred one not)
        layers = [
            Layer(params[names[id(layer.weight)]], params[names[id(layer.bias)]], layer.activation) for layer in chain.layers
        ]
        return cls(chain.scale, layers)

    @torch.no_grad()
    def select(self, rows: torch.Tensor) -> "DenseChain":
        """Stacked replicates `rows` alone, as copies: `gradients` sets theirs, `scatter_gradients` hands them back."""
        layers = [
            Layer(layer.weight.index_select(0, rows), layer.bias.index_select(0, rows), layer.activation) for layer in self.layers
        ]
        return DenseChain(self.scale, layers, self.trainable)

    def scatter_gradients(self, rows: torch.Tensor, selected: "DenseChain") -> None:
        """The gradients of `selected` (this chain's `select(rows)`) as this chain's, zero in the other rows."""
        for mine, theirs in zip(self.learning_params(), selected.learning_params(), strict=True):
            mine.grad = torch.zeros_like(mine).index_copy_(0, rows, gradient(theirs))

    def learning_params(self) -> list[torch.Tensor]:
        """The trainable layers' weights and biases."""
        learning = [layer for layer, learns in zip(self.layers, self.trainable, strict=True) if learns]
        return [p for layer in learning for p in (layer.weight, layer.bias)]

    def input(self, obs: torch.Tensor) -> torch.Tensor:
        """What `Preprocess` makes of vector observations."""
        x = obs.float()
        return x * self.scale if self.scale != 1.0 else x

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The input and every layer's output (after its activation), the last one the network's.
        Call it, and `gradients`, under no_grad: the parameters require gradients, and no graph is wanted."""
        outputs = [x]
        for layer in self.layers:
            if self.stacked:
                z = torch.baddbmm(layer.bias.unsqueeze(1), outputs[-1], layer.weight.transpose(1, 2))
            else:
                z = F.linear(outputs[-1], layer.weight, layer.bias)
            outputs.append(
                torch.relu(z) if layer.activation == "relu" else torch.sigmoid(z) if layer.activation == "sigmoid" else z
            )
        return outputs

    @torch.no_grad()
    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        return self.forward(self.input(obs))[-1]

    def gradients(self, outputs: list[torch.Tensor], grad: torch.Tensor) -> None:
        """Set `.grad` of every trainable parameter, given `grad`, the loss's gradient at the last output."""
        for i in reversed(range(self.lowest, len(self.layers))):
            layer, out = self.layers[i], outputs[i + 1]
            if layer.activation == "relu":
                grad = torch.where(out > 0, grad, 0.0)  # threshold_backward's values, without an aten call's dispatch
            elif layer.activation == "sigmoid":
                grad = torch.ops.aten.sigmoid_backward(grad, out)
            if self.trainable[i]:
                # addmm(bias, x, weight.t())'s backward: weight.t() is column-major, so autograd takes grad.t() @ x.
                layer.weight.grad = grad.transpose(-2, -1).matmul(outputs[i])
                layer.bias.grad = grad.sum(-2)
            if i > self.lowest:
                grad = grad.matmul(layer.weight)


def gradient(param: torch.Tensor) -> torch.Tensor:
    """A parameter's gradient, which `DenseChain.gradients` has set."""
    if param.grad is None:
        raise RuntimeError("DenseChain.gradients has not set this parameter's gradient")
    return param.grad


def huber_gradient(q: torch.Tensor, y: torch.Tensor, delta: float) -> torch.Tensor:
    """d mean(Huber_delta(q - y)) / dq, the mean over the last axis (a batch, or each stacked replicate's batch);
    delta = inf is 0.5 * x^2. huber_loss_backward's expression (x clipped to +-delta, times 1/N in the tensor's dtype)
    without an aten call's dispatch."""
    return torch.clamp(q - y, -delta, delta) * (1.0 / q.shape[-1])


@torch.no_grad()
def reconstruction_gradients(chain: DenseChain, x: torch.Tensor) -> torch.Tensor:
    """The MSE of reconstructing `x` (already preprocessed; stacked replicates': each its own over its batch,
    [K]), its gradients set on the chain's parameters. mse_loss_backward's expression: (prediction - x)
    times 2/N in the tensor's dtype."""
    outputs = chain.forward(x)
    if chain.stacked:
        loss = F.mse_loss(outputs[-1], x, reduction="none").flatten(1).mean(dim=1)
        chain.gradients(outputs, (outputs[-1] - x) * (2.0 / x[0].numel()))
    else:
        loss = F.mse_loss(outputs[-1], x)
        chain.gradients(outputs, (outputs[-1] - x) * (2.0 / x.numel()))
    return loss


def reconstruction_step(chain: DenseChain, optimizer: torch.optim.Optimizer, x: torch.Tensor) -> float:
    """One auto-encoder step on the MSE of reconstructing `x` (already preprocessed); the loss's value."""
    loss = reconstruction_gradients(chain, x)
    optimizer.step()
    return loss.item()


def forward_of(network: nn.Module) -> Callable[[torch.Tensor], torch.Tensor]:
    """The network's forward pass: its dense chain's where it is one (no module calls), else its own."""
    return DenseChain.of(network) or network


def reconstruction_step_of(
    ae: AutoEncoder, optimizer: torch.optim.Optimizer, forward: Callable[[], AbstractContextManager] = nullcontext
) -> Callable[[torch.Tensor], float]:
    """One auto-encoder step on a preprocessed batch (its loss's value): written out for a dense
    chain (fp32), autograd's otherwise, its forward pass in `forward` (daqn.precision); the same
    numbers either way in fp32."""
    chain = DenseChain.of(ae)
    if chain is not None:
        return partial(reconstruction_step, chain, optimizer)

    def step(x: torch.Tensor) -> float:
        with forward():
            reconstruction = ae(x)
        return optim.descend(optimizer, F.mse_loss(reconstruction.float(), x))

    return step
