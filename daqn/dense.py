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
from daqn.nets import AutoEncoder, Preprocess, QNetwork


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
    """A network as its dense layers; callable like the network (no graph is recorded)."""

    def __init__(self, preprocess: Preprocess, layers: list[Layer]):
        self.scale = preprocess.scale
        self.layers = layers
        self.params = [p for layer in layers for p in (layer.weight, layer.bias)]
        # Autograd computes no gradient below the lowest trainable parameter (frozen layers copied from an AE).
        trainable = [i for i, layer in enumerate(layers) if layer.weight.requires_grad]
        self.lowest = min(trainable, default=len(layers))

    @classmethod
    def of(cls, network: nn.Module) -> "DenseChain | None":
        """The chain of a Q-network or auto-encoder of dense layers, or None if it has any other part."""
        if type(network) is QNetwork and not network.preprocess.image:
            layers = _layers([network.encoder, network.head])
        elif type(network) is AutoEncoder and not network.preprocess.image:
            layers = _layers([network.encoder, network.decoder])
        else:
            return None
        return cls(network.preprocess, layers) if layers else None

    def input(self, obs: torch.Tensor) -> torch.Tensor:
        """What `Preprocess` makes of vector observations."""
        x = obs.float()
        return x * self.scale if self.scale != 1.0 else x

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The input and every layer's output (after its activation), the last one the network's.
        Call it, and `gradients`, under no_grad: the parameters require gradients, and no graph is wanted."""
        outputs = [x]
        for layer in self.layers:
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
            if layer.weight.requires_grad:
                # addmm(bias, x, weight.t())'s backward: weight.t() is column-major, so autograd takes grad.t() @ x.
                layer.weight.grad = grad.t().mm(outputs[i])
                layer.bias.grad = grad.sum(0)
            if i > self.lowest:
                grad = grad.mm(layer.weight)


def huber_gradient(q: torch.Tensor, y: torch.Tensor, delta: float) -> torch.Tensor:
    """d mean(Huber_delta(q - y)) / dq; delta = inf is 0.5 * x^2. huber_loss_backward's expression
    (x clipped to +-delta, times 1/N in the tensor's dtype) without an aten call's dispatch."""
    return torch.clamp(q - y, -delta, delta) * (1.0 / q.numel())


def reconstruction_step(chain: DenseChain, optimizer: torch.optim.Optimizer, x: torch.Tensor) -> float:
    """One auto-encoder step on the MSE of reconstructing `x` (already preprocessed); the loss's value.
    mse_loss_backward's expression: (prediction - x) times 2/N in the tensor's dtype."""
    with torch.no_grad():
        outputs = chain.forward(x)
        loss = F.mse_loss(outputs[-1], x)
        chain.gradients(outputs, (outputs[-1] - x) * (2.0 / x.numel()))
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
