"""K replicates of one network taken as one (issue 38: seeds of one variant trained in lockstep).

Their parameters are stacked along a new first dimension and the K forward passes run as one
batched computation (`torch.func.vmap` over `functional_call`): a small network's time goes to
per-call overhead and to the optimiser's per-tensor work, which K networks then pay once. Each
replicate's numbers stay its own: a replicate's slice of every stacked tensor is exactly its network's
parameters, no operation mixes slices, and an elementwise optimiser (SGD, Adam, RMSprop) over the
stacked tensors takes each replicate's own step.

Measured on a 2-core CPU (`python -m benchmarks.speed --only seeds` and `--only lockstep`,
docs/results/speed-stacked-seeds.md): it
barely pays for MinAtar's network (a loop step 0.91x a single seed's at K = 8), while vmap's batched convolutions cost
more than separate ones for the Breakout and RPS networks. Dense networks (CartPole) skip vmap: their stacked
tensors take the written-out step of daqn.dense (`DenseChain.of_stacked`; a loop step 0.41x at K = 8).
"""

import copy
from collections.abc import Sequence

import torch
from torch import nn
from torch.func import functional_call, stack_module_state, vmap


class Stacked:
    """`networks` (same architecture, any weights) as one: called on observations [K, B, ...], it returns
    [K, B, outputs], row k from network k's weights. The stacked tensors are copies: `unstack` writes
    replicate k back into a network of the same architecture (to evaluate or checkpoint it)."""

    def __init__(self, networks: Sequence[nn.Module]):
        if not networks:
            raise ValueError("Stacked needs at least one network")
        params, buffers = stack_module_state(list(networks))
        trainable = {name: p.requires_grad for name, p in networks[0].named_parameters()}
        # stack_module_state makes every stacked parameter a leaf that requires grad: a frozen
        # (transferred, `transfer=frozen`) layer stays frozen in every replicate.
        self.params = {name: p.detach().requires_grad_(trainable[name]) for name, p in params.items()}
        self.buffers = buffers
        self.size = len(networks)
        self.leaves = self.params  # the tensors an optimiser steps (a `select`ion computes with their rows)
        # The architecture without storage: functional_call runs its forward on the stacked slices.
        self.base = copy.deepcopy(networks[0]).to("meta")
        self._batched = vmap(self._one, randomness="different")

    def _one(self, params: dict, buffers: dict, obs: torch.Tensor) -> torch.Tensor:
        return functional_call(self.base, (params, buffers), (obs,))

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        return self._batched(self.params, self.buffers, obs)

    @property
    def training(self) -> bool:
        return self.base.training

    def train(self, mode: bool = True) -> "Stacked":
        self.base.train(mode)
        return self

    def eval(self) -> "Stacked":
        return self.train(False)

    def modules(self):
        """The architecture's layers (daqn.nets.evaluating reads them to skip a mode switch that changes nothing)."""
        return self.base.modules()

    def parameters(self) -> list[torch.Tensor]:
        return list(self.params.values())

    def trainable(self) -> list[torch.Tensor]:
        return [p for p in self.leaves.values() if p.requires_grad]

    def select(self, rows: Sequence[int]) -> "Stacked":
        """Replicates `rows` alone, computing with these tensors' rows: their gradients reach this Stacked's own
        trainable tensors (zero in the other rows), at the cost of len(rows) networks, not K."""
        index = torch.tensor(list(rows))
        chosen = copy.copy(self)
        chosen.params = {name: p.index_select(0, index) for name, p in self.params.items()}
        chosen.buffers = {name: b.index_select(0, index) for name, b in self.buffers.items()}
        chosen.size = len(index)
        return chosen

    def requires_grad_(self, requires_grad: bool = True) -> "Stacked":
        for p in self.params.values():
            p.requires_grad_(requires_grad)
        return self

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The stacked tensors by the network's own names, [K, ...] each."""
        return self.params | self.buffers

    @torch.no_grad()
    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Every replicate's tensors set from `state` (another Stacked's state_dict: the target's hard copy), in place."""
        for name, tensor in self.state_dict().items():
            tensor.copy_(state[name])

    @torch.no_grad()
    def share(self, networks: Sequence[nn.Module]) -> "Stacked":
        """Network k's parameters and buffers become views of replicate k's slices: it reads what the stacked
        update writes, and what is loaded into it (a resumed checkpoint) is what the replicate computes with."""
        if len(networks) != self.size:
            raise ValueError(f"{len(networks)} networks for {self.size} replicates")
        for k, network in enumerate(networks):
            for name, tensor in [*network.named_parameters(), *network.named_buffers()]:
                tensor.data = self.state_dict()[name].detach()[k]
        return self

    @torch.no_grad()
    def unstack(self, k: int, into: nn.Module) -> nn.Module:
        """Replicate `k`'s weights copied into `into` (a network of the same architecture)."""
        into.load_state_dict({name: tensor[k] for name, tensor in self.state_dict().items()})
        return into
