"""The DQN update, with keras-rl's semantics (rl/agents/dqn.py) as options.

target  y = r + gamma * (1 - terminal) * Q_target(s', a*)
        a* = argmax_a Q_online(s', a)   with Double DQN, else argmax_a Q_target(s', a)
loss    Huber(y - Q(s, a)) with threshold delta_clip; delta_clip = inf gives 0.5 * x^2
"""

import math

import torch
from torch import nn

from daqn.dqn.replay import Batch
from daqn.nets import evaluating


def huber(x: torch.Tensor, delta: float) -> torch.Tensor:
    if math.isinf(delta):
        return 0.5 * x.square()
    absolute = x.abs()
    return torch.where(absolute < delta, 0.5 * x.square(), delta * (absolute - 0.5 * delta))


@torch.no_grad()
def td_target(batch: Batch, online: nn.Module, target: nn.Module, gamma: float, double_dqn: bool) -> torch.Tensor:
    y = batch.reward.clone()
    live = batch.terminal == 0  # only these bootstrap; a batch of terminals (RPS) needs no forward pass
    if not live.any():
        return y
    next_obs = batch.next_obs[live]
    next_q = target(next_obs)
    best = (online(next_obs) if double_dqn else next_q).argmax(dim=1, keepdim=True)
    y[live] += gamma * next_q.gather(1, best).squeeze(1)
    return y


def update(
    online: nn.Module,
    target: nn.Module,
    optimizer: torch.optim.Optimizer,
    batch: Batch,
    gamma: float,
    double_dqn: bool,
    delta_clip: float,
    grad_clip: float | None,
) -> dict[str, float]:
    """One gradient step on a sampled batch; returns the loss and mean Q of the taken actions.

    As in Keras, targets are predicted in inference mode and the loss in training mode (dropout).
    """
    with evaluating(online):
        y = td_target(batch, online, target, gamma, double_dqn)
    if not online.training:
        online.train()
    q = online(batch.obs).gather(1, batch.action.unsqueeze(1)).squeeze(1)
    loss = huber(y - q, float(delta_clip)).mean()
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if grad_clip is not None:
        nn.utils.clip_grad_norm_(online.parameters(), grad_clip)
    optimizer.step()
    return {"loss": loss.item(), "mean_q": q.mean().item()}


@torch.no_grad()
def soft_update(target: list[torch.Tensor], online: list[torch.Tensor], tau: float) -> None:
    """theta_target <- (1 - tau) * theta_target + tau * theta_online over two networks' parameter
    lists (listed once by the caller: walking a module for them costs more than the update)."""
    torch._foreach_lerp_(target, online, tau)


def hard_update(target: nn.Module, online: nn.Module) -> None:
    target.load_state_dict(online.state_dict())
