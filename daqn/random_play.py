"""The score of a uniformly random policy, measured exactly as a run's evaluation measures its agent.

python -m daqn.random_play [env=... | preset=...] [seed=0,1,2 via -m]
The env's own evaluator (the same episodes, trials and caps as seed k's runs) plays a policy
whose Q values are uniform noise: the floor a trained agent must clear.
"""

import torch
from omegaconf import DictConfig
from torch import nn

from daqn import envs
from daqn.cli import hydra_app


class UniformQ(nn.Module):
    """Q values drawn uniformly at random for every observation: argmax is a uniform random action."""

    def __init__(self, n_actions: int, seed: int):
        super().__init__()
        self.n_actions = n_actions
        self.anchor = nn.Parameter(torch.zeros(0))  # tells evaluators the device
        self.generator = torch.Generator().manual_seed(seed)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.rand(len(obs), self.n_actions, generator=self.generator)


def run(cfg: DictConfig) -> dict[str, float]:
    plugin = envs.plugin(cfg.env)
    plugin.check_evaluation(cfg.eval)
    env = plugin.make()
    evaluator = plugin.evaluator(cfg)
    metrics = evaluator(UniformQ(int(env.action_space.n), cfg.seed))  # type: ignore[attr-defined]
    evaluator.close()
    env.close()
    print(f"random play on {cfg.env.name}, seed {cfg.seed}: " + ", ".join(f"{k}={v:.4g}" for k, v in metrics.items()), flush=True)
    return metrics


main = hydra_app("config", run)

if __name__ == "__main__":
    main()
