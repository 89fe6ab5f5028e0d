"""Every knob checked before any work, against the config the same choices compose to with no
value overrides (the reference): a value keeps its reference's type (a boolean stays a boolean:
`maybe` or `no` is refused; a number stays a number), numbers are finite unless the reference is
infinite, and never negative where the reference is not; a key the reference lacks (`+foo=1`) is
refused. Rules a type cannot say (at least 1, a choice among names) are the stages' own checks.
"""

import difflib
import functools
import math
from typing import Any

from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from daqn import paths
from daqn.errors import ConfigError

NOT_CHECKED = ("hydra",)  # Hydra's own settings


def reference() -> DictConfig | None:
    """The config this Hydra job's group choices compose to with no value overrides (None outside one)."""
    if not HydraConfig.initialized():
        return None
    hydra = HydraConfig.get()
    choices = [f"{group}={option}" for group, option in hydra.runtime.choices.items() if option and not group.startswith("hydra")]
    return _composed(hydra.job.config_name, tuple(choices))


# A sweep that runs its jobs in its own process composes each job's reference; its jobs share a few group choices,
# and each composition reads and parses every config file again (a third to half a second on the 2-core machines
# here). Read-only: check_against_reference() copies it.
@functools.lru_cache(maxsize=16)
def _composed(config_name: str, choices: tuple[str, ...]) -> DictConfig:
    if GlobalHydra.instance().is_initialized():
        return compose(config_name, overrides=list(choices))
    with initialize_config_dir(config_dir=str(paths.CONF), version_base="1.3"):
        return compose(config_name, overrides=list(choices))


def _leaves(node: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(node, dict) and (node or not prefix):  # an empty map is a leaf: a free-form one (env.kwargs) takes keys
        out: dict[str, Any] = {}
        for key, value in node.items():
            out |= _leaves(value, f"{prefix}.{key}" if prefix else str(key))
        return out
    return {prefix: node}


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _refusal(key: str, value: Any, expected: Any) -> str | None:
    """Why `value` cannot stand where the reference holds `expected` (None: it can)."""
    if expected is None or isinstance(expected, list):
        return None  # no type to hold it to; lists (network specs) are checked by the networks
    if isinstance(expected, bool):
        return None if isinstance(value, bool) else "it must be true or false"
    if _is_number(expected):
        if not _is_number(value):
            return "it must be a number"
        if isinstance(expected, int) and not isinstance(value, int):
            return "it must be a whole number"
        if math.isnan(value) or (math.isinf(value) and not math.isinf(expected)):
            return "it must be a finite number"
        if value < 0 <= expected:
            return "it must not be negative"
        return None
    if isinstance(expected, str) and not isinstance(value, str):
        return "it must be a string"
    return None


def check_against_reference(cfg: DictConfig, against: DictConfig | None) -> None:
    """Refuse the first value of `cfg` that `against` (the reference) says cannot be, in one line."""
    if against is None:
        return
    given = _leaves(OmegaConf.to_container(cfg, resolve=True))
    expected = _leaves(OmegaConf.to_container(against, resolve=True))
    for key, value in given.items():
        if key.startswith(NOT_CHECKED):
            continue
        if key not in expected:
            if any(k.startswith(f"{key}.") or key.startswith(f"{k}.") for k in expected):
                continue  # a section set as a whole (e.g. autoencoder.augment=null), or one set where none was
            near = nearest(key, list(expected))
            raise ConfigError(f"{key} is not a setting" + (f"; nearest: {', '.join(near)}" if near else ""))
        reason = _refusal(key, value, expected[key])
        if reason:
            raise ConfigError(f"{key}={value!r}; {reason}")


def nearest(key: str, keys: list[str]) -> list[str]:
    """The settings a mistyped `key` most likely meant: in its own section, the closest spellings of its last part
    (difflib), else the one its words abbreviate or spell out (`agent.learning_rate` -> `agent.lr`); else, for a
    mistyped section, the closest whole keys."""
    section, _, leaf = key.rpartition(".")
    own = {k.rpartition(".")[2]: k for k in keys if k.rpartition(".")[0] == section}
    near = [own[name] for name in difflib.get_close_matches(leaf, list(own), n=3)]
    if not near:
        initials = "".join(word[0] for word in leaf.split("_") if word)
        near = [
            k
            for name, k in own.items()
            if name == initials or (len(name) > 2 and (leaf.startswith(name) or name.startswith(leaf)))
        ]
    return near[:3] or difflib.get_close_matches(key, keys, n=3, cutoff=0.8)
