"""Which DQN ran: keras-rl's, as the paper ran it, or the standard one (conf/semantics/).

A preset names a set of options; a run may flip any of them, and its label then says so:
`keras_rl`, `standard`, `keras_rl+init=torch`.
"""

from omegaconf import DictConfig, OmegaConf

from daqn import paths
from daqn.dqn.replay import SAMPLING
from daqn.errors import ConfigError
from daqn.nets.networks import INITS

PRESETS = paths.CONF / "semantics"
OPTIONS = {"episode_end_update": (True, False), "timelimit_terminal": (True, False), "sampling": SAMPLING, "init": INITS}


def presets() -> list[str]:
    return sorted(p.stem for p in PRESETS.glob("*.yaml"))


def check_semantics(semantics: DictConfig) -> None:
    if semantics.name not in presets():
        raise ConfigError(f"semantics.name={semantics.name!r}; valid: {', '.join(presets())}")
    for option, valid in OPTIONS.items():
        if semantics[option] not in valid:
            raise ConfigError(f"semantics.{option}={semantics[option]!r}; valid: {', '.join(map(str, valid))}")


def label(semantics: DictConfig) -> str:
    """The preset's name, plus every option that differs from it."""
    preset = OmegaConf.load(PRESETS / f"{semantics.name}.yaml")
    assert isinstance(preset, DictConfig)
    changed = [f"{option}={semantics[option]}" for option in OPTIONS if semantics[option] != preset[option]]
    return "+".join([semantics.name, *changed])
