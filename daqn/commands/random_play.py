"""The scores of policies that ignore what they see, measured exactly as a run's evaluation measures its agent.

python -m daqn.commands.random_play [env=... | preset=...] [seed=0,1,2 via -m]
The env's own evaluator (the same episodes, trials and caps as seed k's runs) plays a uniformly
random policy and each action held throughout. The best of them is the floor a trained agent must
clear: in Breakout's test games holding LEFT scores about 10 points where random play scores 1,
so a score near 10 says nothing about learning on its own.
"""

if __name__ == "__main__":  # --help answers before the imports below, which load torch (seconds on a busy machine)
    from daqn.cli import answer_help

    answer_help(__doc__)

from omegaconf import DictConfig
from torch import nn

from daqn import envs
from daqn.cli import hydra_app
from daqn.policy.baselines import ConstantQ, UniformQ

RANDOM = "random"


def run(cfg: DictConfig) -> dict[str, dict[str, float]]:
    """The evaluator's metrics for the random policy (key "random") and for each action held (by its name)."""
    plugin = envs.plugin(cfg.env)
    plugin.check_settings(cfg.eval)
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


main = hydra_app("config", run, usage=__doc__)

if __name__ == "__main__":
    main()
