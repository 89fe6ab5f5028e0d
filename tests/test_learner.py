import math

import pytest
import torch
from torch import nn

from daqn import optim
from daqn.dqn import learner
from daqn.dqn.replay import Batch
from daqn.errors import ConfigError


class TableQ(nn.Module):
    """Q(s, ·) = a fixed row per state index: makes targets computable by hand."""

    def __init__(self, table):
        super().__init__()
        self.table = nn.Parameter(torch.tensor(table, dtype=torch.float32))

    def forward(self, obs):
        return self.table[obs.long()]


def batch(terminal):
    return Batch(
        obs=torch.tensor([0, 0]),
        action=torch.tensor([0, 1]),
        reward=torch.tensor([1.0, -1.0]),
        next_obs=torch.tensor([1, 1]),
        terminal=torch.tensor(terminal, dtype=torch.float32),
    )


def test_double_dqn_evaluates_online_argmax_with_target_net():
    online = TableQ([[0.0, 0.0], [5.0, 1.0]])  # online prefers action 0 in state 1
    target = TableQ([[0.0, 0.0], [2.0, 7.0]])  # target prefers action 1 in state 1
    b = batch([0.0, 0.0])
    double = learner.td_target(b, online, target, gamma=0.5, double_dqn=True)
    plain = learner.td_target(b, online, target, gamma=0.5, double_dqn=False)
    torch.testing.assert_close(double, torch.tensor([1.0 + 0.5 * 2.0, -1.0 + 0.5 * 2.0]))
    torch.testing.assert_close(plain, torch.tensor([1.0 + 0.5 * 7.0, -1.0 + 0.5 * 7.0]))


def test_terminal_transitions_do_not_bootstrap():
    online, target = TableQ([[0.0, 0.0], [5.0, 1.0]]), TableQ([[0.0, 0.0], [2.0, 7.0]])
    y = learner.td_target(batch([1.0, 0.0]), online, target, gamma=0.9, double_dqn=True)
    torch.testing.assert_close(y, torch.tensor([1.0, -1.0 + 0.9 * 2.0]))


def test_loss_is_half_square_with_inf_delta_and_linear_beyond_a_finite_one():
    def loss(table, delta):  # TD errors of 3 and -0.5 (rewards 1 and -1, terminal, Q of the taken actions -2 and -0.5)
        online, target = TableQ(table), TableQ([[0.0, 0.0], [0.0, 0.0]])
        opt = torch.optim.SGD(online.parameters(), lr=0.0)
        return learner.update(online, target, opt, batch([1.0, 1.0]), 0.9, False, delta, None)["loss"].item()

    table = [[-2.0, -0.5], [0.0, 0.0]]
    assert loss(table, math.inf) == pytest.approx((0.5 * 3.0**2 + 0.5 * 0.5**2) / 2)
    assert loss(table, 1.0) == pytest.approx(((3.0 - 0.5) + 0.5 * 0.5**2) / 2)


def test_update_moves_q_of_taken_action_towards_target():
    online, target = TableQ([[0.0, 0.0], [0.0, 0.0]]), TableQ([[0.0, 0.0], [0.0, 0.0]])
    opt = torch.optim.SGD(online.parameters(), lr=1.0)
    out = learner.update(online, target, opt, batch([0.0, 0.0]), gamma=0.0, double_dqn=True, delta_clip=math.inf, grad_clip=None)
    assert out["loss"].item() == pytest.approx(0.5 * (1.0 + 1.0) / 2)
    # d/dq mean(0.5 (y - q)^2) = -(y - q) / 2 per sample
    torch.testing.assert_close(online.table.data[0], torch.tensor([0.5, -0.5]))


def test_soft_update_mixes_with_tau_and_hard_update_copies():
    online, target = TableQ([[4.0, 8.0]]), TableQ([[0.0, 0.0]])
    learner.soft_update(list(target.parameters()), list(online.parameters()), 0.25)
    torch.testing.assert_close(target.table.data, torch.tensor([[1.0, 2.0]]))
    learner.soft_update(list(target.parameters()), list(online.parameters()), 0.25)
    torch.testing.assert_close(target.table.data, torch.tensor([[1.75, 3.5]]))
    learner.hard_update(target, online)
    torch.testing.assert_close(target.table.data, online.table.data)


def test_unknown_optimizer_and_bad_learning_rate_are_named():
    with pytest.raises(ConfigError, match="agent.optimizer='adagrad'; valid: adam, sgd, rmsprop"):
        optim.make("adagrad", TableQ([[0.0]]).parameters(), 0.1, where="agent")
    with pytest.raises(ConfigError, match="autoencoder.lr=-1; it must be a positive, finite number"):
        optim.make("adam", TableQ([[0.0]]).parameters(), -1, where="autoencoder")


def test_optimiser_leaves_frozen_parameters_out():
    net = nn.Sequential(nn.Linear(2, 2), nn.Linear(2, 1))
    net[0].requires_grad_(False)
    made = optim.make("sgd", net.parameters(), 0.1)
    assert [p.shape for group in made.param_groups for p in group["params"]] == [(1, 2), (1,)]
