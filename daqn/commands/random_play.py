"""The scores of policies that ignore what they see, measured exactly as a run's evaluation measures its agent.

python -m daqn.commands.random_play [env=... | preset=...] [seed=0,1,2 via -m]
The env's own evaluator (the same episodes, trials and caps as seed k's runs) plays a uniformly
random policy and each action held throughout. The best of them is the floor a trained agent must
clear: in Breakout's test games holding LEFT scores about 10 points where random play scores 1,
so a score near 10 says nothing about learning on its own.
"""

import torch
from omegaconf import DictConfig
from torch import nn

from daqn import envs
from daqn.cli import hydra_app

RANDOM = "random"


class UniformQ(nn.Module):
    """Q values drawn uniformly at random for every observation: argmax is a uniform random action."""

    def __init__(self, n_actions: int, seed: int):
        super().__init__()
        self.n_actions = n_actions
        self.anchor = nn.Parameter(torch.zeros(0))  # tells evaluators the device
        self.generator = torch.Generator().manual_seed(seed)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.rand(len(obs), self.n_actions, generator=self.generator)


class ConstantQ(nn.Module):
    """Q values that put one action first for every observation: the policy that always plays it."""

    def __init__(self, n_actions: int, action: int):
        super().__init__()
        self.q = nn.Parameter(nn.functional.one_hot(torch.tensor(action), n_actions).float(), requires_grad=False)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.q.expand(len(obs), -1)


def run(cfg: DictConfig) -> dict[str, dict[str, float]]:
    """The evaluator's metrics for the random policy (key "random") and for each action held (by its name)."""
    plugin = envs.plugin(cfg.env)
    plugin.check_evaluation(cfg.eval)
    env = plugin.make()
    n_actions = int(env.action_space.n)  # type: ignore[attr-defined]
    policies: dict[str, nn.Module] = {RANDOM: UniformQ(n_actions, cfg.seed)}
    policies |= {name: ConstantQ(n_actions, a) for a, name in enumerate(plugin.action_names(env))}
    env.close()
    evaluator = plugin.evaluator(cfg.eval, cfg.seed)
    scores = {}
    for name, policy in policies.items():
        scores[name] = evaluator(policy)
        shown = ", ".join(f"{k}={v:.4g}" for k, v in scores[name].items())
        print(f"{name} on {cfg.env.name}, seed {cfg.seed}: {shown}", flush=True)
    evaluator.close()
    return scores


main = hydra_app("config", run)

if __name__ == "__main__":
    main()
