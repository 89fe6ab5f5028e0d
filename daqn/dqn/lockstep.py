"""The learning of K > 1 seeds of one variant trained in one process (`launch.seeds_per_process`, issue 38), batched.

Each seed stays a replicate: its own env and episode seeds, its own exploration draws and replay sampled with its
own generator, its own initial network, evaluations, checkpoints and MLflow run. Only the arithmetic is shared: the
K Q-networks' weights are slices of stacked tensors (daqn.nets.stacked), the seeds whose gradient step is due take it
as one batched forward and backward (dense networks' written out as batched matrix products, daqn.dense; others
vmapped) and one optimiser step over all of them, and a seed whose step is not due (a
keras-rl episode end of another seed, a seed resumed at another step, one that failed) keeps its weights and its
optimiser's state, step count included.

A seed's networks and optimiser are still its own objects (state.TrainState), viewing the group's numbers: acting,
evaluation and checkpoints read them as a single-seed run's, and a seed's checkpoint is the one a single-seed run
of it would write, so either resumes it.
"""

import contextlib
from collections.abc import Callable, Sequence

import numpy as np
import torch
from omegaconf import DictConfig
from torch import nn

from daqn import optim
from daqn.dense import DenseChain
from daqn.dqn import learner as dqn_update
from daqn.dqn.state import Due, Pending, TrainState
from daqn.nets import evaluating
from daqn.nets.stacked import Stacked
from daqn.precision import Forward


class GroupStep:
    """The optimiser step of the seeds that update: the stacked gradients handed to their own parameters (views of
    their slices), then one step of one optimiser over every seed's parameters; a seed whose parameters get no
    gradient is skipped by it, as PyTorch's optimisers skip any parameter without one."""

    def __init__(self, online: Stacked, networks: Sequence[nn.Module], optimizer: torch.optim.Optimizer):
        self.stacked = [(name, tensor) for name, tensor in online.params.items() if tensor.requires_grad]
        self.own = [[dict(network.named_parameters())[name] for name, _ in self.stacked] for network in networks]
        self.optimizer = optimizer
        self.updating: frozenset[int] = frozenset()

    def zero_grad(self, set_to_none: bool = True) -> None:
        for _, tensor in self.stacked:
            tensor.grad = None

    def step(self) -> None:
        grads = [tensor.grad.contiguous() if tensor.grad is not None else None for _, tensor in self.stacked]
        for k, params in enumerate(self.own):
            for param, grad in zip(params, grads, strict=True):
                param.grad = grad[k] if grad is not None and k in self.updating else None
        self.optimizer.step()


class GroupLearner:
    """The learning side of K seeds' steps (loop.Learner's, for a group; loop.Learning): the gradient steps due at the
    seeds' steps in one batched update, then each seed's target sync. Build it after any checkpoint is loaded into the
    seeds' states: it stacks their weights as they are."""

    def __init__(
        self,
        states: Sequence[TrainState],
        agent: DictConfig,
        forward: Forward = contextlib.nullcontext,
        compile_optimizer: bool = False,
    ):
        self.states = list(states)
        networks, targets = [s.qnet for s in states], [s.target for s in states]
        self.online = Stacked(networks).share(networks)
        self.target = Stacked(targets).share(targets)
        self.device = next(states[0].qnet.parameters()).device
        self.due = Due(agent)
        self.batch_size, self.tau = int(agent.batch_size), float(agent.target_update)
        every = [p for network in networks for p in network.parameters()]
        optimizer = optim.make(agent.optimizer, every, agent.lr, "agent", agent.get("optimizer_options"), compile_optimizer)
        for state in states:  # each seed's optimiser holds the same per-parameter state the group's steps
            for param in state.optimizer.param_groups[0]["params"]:
                optimizer.state[param] = state.optimizer.state[param]
        self.step = GroupStep(self.online, networks, optimizer)
        grad_clip = None if agent.grad_clip is None else float(agent.grad_clip)
        self.update = dqn_update.group_updater(
            self.online,
            self.target,
            self.step,
            float(agent.gamma),
            bool(agent.double_dqn),
            float(agent.delta_clip),
            grad_clip,
            forward,
        )
        self.chain = DenseChain.of_stacked(self.online)  # acting: a dense group's Q-values with no vmap
        self.pending = [Pending(state) for state in states]
        self.own_params = [(list(t.parameters()), list(q.parameters())) for t, q in zip(targets, networks, strict=True)]
        self.stacked_params = (list(self.target.params.values()), list(self.online.params.values()))

    def release(self) -> None:
        """Every seed's networks take their own copy of their weights, as a single-seed run's hold them (to save, to log)."""
        for state in self.states:
            for tensor in [*state.qnet.parameters(), *state.qnet.buffers(), *state.target.parameters(), *state.target.buffers()]:
                tensor.data = tensor.data.clone()

    @torch.inference_mode()
    def q_values(self, seeds: Sequence[int], observations: np.ndarray) -> np.ndarray:
        """The seeds' Q-values of their observations ([seeds, n, ...]: n each), one batched forward pass, in eval
        mode: [seeds, n, actions]."""
        every = len(seeds) == len(self.states)
        obs = torch.as_tensor(observations, device=self.device)
        if self.chain is not None:  # a chain has no mode to switch
            chain = self.chain if every else self.chain.select(torch.tensor(list(seeds)))
            return chain(obs).cpu().numpy()
        online = self.online if every else self.online.select(seeds)
        with evaluating(online):
            return online(obs).cpu().numpy()

    def settle(self, k: int) -> Callable[[], None]:
        """Seed k's `settle`: its pending losses read into its log window."""
        return self.pending[k].settle

    def learn(self, due: Sequence[tuple[int, int]]) -> None:
        """For each (seed k, its step): the gradient step if it is due at that step (Due), all of them in one
        update, then the soft target update of those that stepped, or the hard copy of those whose step it is."""
        states = self.states
        updating = [(k, step) for k, step in due if self.due.update(step, states[k])]
        if updating:
            self._update(updating)
        copying = [k for k, step in due if self.due.copy(step)]
        if len(copying) == len(states):
            dqn_update.hard_update(self.target, self.online)
        else:
            for k in copying:
                dqn_update.hard_update(states[k].target, states[k].qnet)

    def _update(self, updating: Sequence[tuple[int, int]]) -> None:
        """One update of the seeds in `updating`: all K stacked, or (a keras-rl episode end, a seed resumed at another
        step) only their rows, computed at their cost, their gradients reaching their rows alone."""
        states, rows = self.states, [k for k, _ in updating]
        batch = dqn_update.stack_batches([states[k].replay.sample(self.batch_size, states[k].rng, self.device) for k in rows])
        every = len(rows) == len(states)
        self.step.updating = frozenset(rows)
        losses = self.update(batch, None if every else rows)
        for row, (k, step) in enumerate(updating):
            states[k].updates += 1
            self.pending[k].add(step, states[k].updates, losses, row)
        if self.due.hard_every:
            return
        if every:
            dqn_update.soft_update(*self.stacked_params, self.tau)
        else:
            stepped = [self.own_params[k] for k in rows]
            dqn_update.soft_update([p for t, _ in stepped for p in t], [p for _, q in stepped for p in q], self.tau)
