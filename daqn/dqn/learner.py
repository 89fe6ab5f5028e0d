"""The DQN update, with keras-rl's semantics (rl/agents/dqn.py) as options.

target  y = r + gamma * (1 - terminal) * Q_target(s', a*)
        a* = argmax_a Q_online(s', a)   with Double DQN, else argmax_a Q_target(s', a)
loss    Huber(y - Q(s, a)) with threshold delta_clip; delta_clip = inf gives 0.5 * x^2

Networks of dense layers alone take the same step with backpropagation written out (daqn.dense):
the same numbers in about 60% of autograd's time.
"""

import contextlib
from collections.abc import Callable, Sequence
from typing import Protocol

import torch
from torch import nn

from daqn.dense import DenseChain, gradient, huber_gradient
from daqn.dqn.replay import Batch
from daqn.nets import evaluating
from daqn.nets.stacked import Stacked
from daqn.precision import Forward

Update = Callable[[Batch], dict[str, torch.Tensor]]


class Stepper(Protocol):
    """What `update` asks of its optimiser: a torch one, or a lockstep group's step (daqn.dqn.lockstep)."""

    def zero_grad(self, set_to_none: bool = True) -> None: ...

    def step(self) -> object: ...


@torch.no_grad()
def td_target(batch: Batch, online: Callable, target: Callable, gamma: float, double_dqn: bool) -> torch.Tensor:
    if not batch.bootstraps:  # a batch of terminals (RPS) needs no forward pass
        return batch.reward.clone()
    assert batch.next_obs is not None, "a batch that bootstraps carries its next observations"
    live = batch.terminal == 0
    # Actions on the last axis: a batch [B] or K replicates' batches [K, B] (daqn.nets.stacked).
    # The whole batch through the target (a masked subset costs more in indexing than its rows
    # in compute); the terminal rows' bootstrap is then dropped, not multiplied by zero (inf * 0).
    next_q = target(batch.next_obs)
    if double_dqn:
        bootstrap = next_q.gather(-1, online(batch.next_obs).argmax(dim=-1, keepdim=True)).squeeze(-1)
    else:
        bootstrap = next_q.max(dim=-1).values
    return torch.where(live, batch.reward + gamma * bootstrap, batch.reward)


def update(
    online: nn.Module | Stacked,
    target: nn.Module | Stacked,
    optimizer: Stepper,
    batch: Batch,
    gamma: float,
    double_dqn: bool,
    delta_clip: float,
    grad_clip: float | None,
    forward: Forward = contextlib.nullcontext,
) -> dict[str, torch.Tensor]:
    """One gradient step on a sampled batch; returns the loss and mean Q of the taken actions, as
    tensors on the batch's device (reading them would wait for the device: the loop reads them per log window).

    As in Keras, targets are predicted in inference mode and the loss in training mode (dropout).
    The forward passes run in `forward` (daqn.precision); the loss and backward in fp32.

    K replicates stacked as one (daqn.nets.stacked) take their K steps at once: `batch` is [K, B, ...]
    (stack_batches), and the loss and mean Q are [K]. The loss summed over replicates has, for each
    replicate's parameters, exactly that replicate's gradient: no term of one depends on another's weights.
    """
    with forward():
        with evaluating(online):
            y = td_target(batch, online, target, gamma, double_dqn)
        if not online.training:
            online.train()
        q = online(batch.obs).gather(-1, batch.action.unsqueeze(-1)).squeeze(-1)
    q, y = q.float(), y.float()
    stacked = isinstance(online, Stacked)
    if stacked:  # each replicate's own mean over its batch
        loss = nn.functional.huber_loss(q, y, delta=float(delta_clip), reduction="none").mean(dim=-1)
    else:  # PyTorch's Huber kernel (one op forward and back): the mean over the batch; inf gives 0.5 * x^2
        loss = nn.functional.huber_loss(q, y, delta=float(delta_clip))
    optimizer.zero_grad(set_to_none=True)
    (loss.sum() if stacked else loss).backward()
    if grad_clip is not None:
        if isinstance(online, Stacked):
            clip_each([p.grad for p in online.trainable() if p.grad is not None], grad_clip)
        else:
            nn.utils.clip_grad_norm_(online.parameters(), grad_clip)
    optimizer.step()
    return {"loss": loss.detach(), "mean_q": q.detach().mean(dim=-1)}


def updater(
    online: nn.Module,
    target: nn.Module,
    optimizer: torch.optim.Optimizer,
    gamma: float,
    double_dqn: bool,
    delta_clip: float,
    grad_clip: float | None,
    forward: Forward = contextlib.nullcontext,
) -> Update:
    """The update step for these networks: `update` (its forward passes in `forward`), or where both
    are dense chains the same step kernel for kernel as autograd runs it (daqn.dense; fp32, no dropout)."""
    online_chain, target_chain = DenseChain.of(online), DenseChain.of(target)
    if online_chain is None or target_chain is None:
        return lambda batch: update(online, target, optimizer, batch, gamma, double_dqn, delta_clip, grad_clip, forward)
    chain, delta = online_chain, float(delta_clip)

    def dense_update(batch: Batch) -> dict[str, torch.Tensor]:
        losses = dense_gradients(chain, target_chain, batch, gamma, double_dqn, delta, grad_clip)
        optimizer.step()
        return losses

    return dense_update


GroupUpdate = Callable[[Batch, Sequence[int] | None], dict[str, torch.Tensor]]


def group_updater(
    online: Stacked,
    target: Stacked,
    optimizer: Stepper,
    gamma: float,
    double_dqn: bool,
    delta_clip: float,
    grad_clip: float | None,
    forward: Forward = contextlib.nullcontext,
) -> GroupUpdate:
    """`updater` for replicates stacked as one (a lockstep group, daqn.dqn.lockstep): called with their batches
    [K, B, ...] and the rows that update (None: all K; else only theirs, at their cost, gradients reaching their
    rows alone). Dense chains take their steps written out (daqn.dense), as one seed's do; other networks autograd's."""
    online_chain, target_chain = DenseChain.of_stacked(online), DenseChain.of_stacked(target)
    if online_chain is None or target_chain is None:

        def autograd_update(batch: Batch, rows: Sequence[int] | None) -> dict[str, torch.Tensor]:
            chosen = (online, target) if rows is None else (online.select(rows), target.select(rows))
            return update(*chosen, optimizer, batch, gamma, double_dqn, delta_clip, grad_clip, forward)

        return autograd_update
    chain, targets, delta = online_chain, target_chain, float(delta_clip)

    def dense_update(batch: Batch, rows: Sequence[int] | None) -> dict[str, torch.Tensor]:
        if rows is None:
            losses = dense_gradients(chain, targets, batch, gamma, double_dqn, delta, grad_clip)
        else:
            index = torch.tensor(list(rows))
            chosen = chain.select(index)
            losses = dense_gradients(chosen, targets.select(index), batch, gamma, double_dqn, delta, grad_clip)
            chain.scatter_gradients(index, chosen)
        optimizer.step()
        return losses

    return dense_update


@torch.no_grad()
def dense_gradients(
    chain: DenseChain, target: DenseChain, batch: Batch, gamma: float, double_dqn: bool, delta: float, grad_clip: float | None
) -> dict[str, torch.Tensor]:
    """`update`'s gradients, set on a dense chain's parameters, written out (daqn.dense): one network's with
    autograd's kernels, or stacked replicates' (each its own mean over its batch, its own clipping norm)."""
    y = td_target(batch, chain, target, gamma, double_dqn)
    outputs = chain.forward(chain.input(batch.obs))
    index = batch.action.unsqueeze(-1)
    q = outputs[-1].gather(-1, index).squeeze(-1)
    if chain.stacked:
        loss = nn.functional.huber_loss(q, y, delta=delta, reduction="none").mean(dim=-1)
    else:
        loss = nn.functional.huber_loss(q, y, delta=delta)
    grad_q = huber_gradient(q, y, delta).unsqueeze(-1)
    chain.gradients(outputs, torch.zeros_like(outputs[-1]).scatter_add_(-1, index, grad_q))  # gather's backward first
    if grad_clip is not None:
        if chain.stacked:
            clip_each([gradient(p) for p in chain.learning_params()], grad_clip)
        else:
            nn.utils.clip_grad_norm_(chain.params, grad_clip)
    return {"loss": loss, "mean_q": q.mean(dim=-1)}


def stack_batches(batches: Sequence[Batch]) -> Batch:
    """K replicates' batches (one each, from its own replay) as one [K, B, ...] batch. A replicate whose
    rows are all terminal has no next observations: its own observations stand in, never read (terminal rows
    do not bootstrap)."""
    bootstraps = any(b.bootstraps for b in batches)
    next_obs = torch.stack([b.obs if b.next_obs is None else b.next_obs for b in batches]) if bootstraps else None
    return Batch(
        obs=torch.stack([b.obs for b in batches]),
        action=torch.stack([b.action for b in batches]),
        reward=torch.stack([b.reward for b in batches]),
        next_obs=next_obs,
        terminal=torch.stack([b.terminal for b in batches]),
        bootstraps=bootstraps,
    )


@torch.no_grad()
def clip_each(grads: list[torch.Tensor], max_norm: float) -> None:
    """clip_grad_norm_ for each replicate of stacked gradients [K, ...] on its own: replicate k's norm over
    its slices of every tensor, scaled by PyTorch's factor max_norm / (norm + 1e-6), capped at 1."""
    squares = torch.stack([g.flatten(1).square().sum(dim=1) for g in grads]).sum(dim=0)
    scale = (max_norm / (squares.sqrt() + 1e-6)).clamp(max=1.0)
    for g in grads:
        g.mul_(scale.view(-1, *([1] * (g.dim() - 1))))


@torch.no_grad()
def soft_update(target: list[torch.Tensor], online: list[torch.Tensor], tau: float) -> None:
    """theta_target <- (1 - tau) * theta_target + tau * theta_online over two networks' parameter
    lists (listed once by the caller: walking a module for them costs more than the update)."""
    torch._foreach_lerp_(target, online, tau)


def hard_update(target: nn.Module | Stacked, online: nn.Module | Stacked) -> None:
    target.load_state_dict(online.state_dict())
