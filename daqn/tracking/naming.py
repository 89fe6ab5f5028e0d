"""Names are derived, never typed: the method comes from pretrain/transfer, the variant adds what
a sweep varies besides the method and seed, and the run name is `<method>-seed<k>`."""

from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import DictConfig

# Swept keys a variant label leaves out: the seed axis, and what the method name already says.
METHOD_KEYS = {"seed", "arm", "pretrain", "transfer", "transfer.depth"}


def method_name(pretrain: DictConfig, transfer: DictConfig) -> str:
    if pretrain.corpus == "none":
        return "dqn"
    if transfer.depth == "all":
        return f"daqn-{pretrain.corpus}"
    if transfer.depth == 1:
        return f"first-layer-{pretrain.corpus}"
    return f"daqn-{pretrain.corpus}-depth{transfer.depth}"


def variant_name(method: str, swept: list[str], overrides: list[str]) -> str:
    """The method plus the values of what the sweep varies besides it: `daqn-all[pretrain.samples=100]`.

    Ablations of one method (corpus size, AE epochs, freezing, semantics) thereby stay apart in
    the analysis; outside a sweep, or when only seeds and methods vary, it is the method.
    """
    varied = set(swept) - METHOD_KEYS
    values = []
    for override in OverridesParser.create().parse_overrides(overrides):
        if override.key_or_group in varied:
            values.append(f"{override.key_or_group}={str(override.input_line).partition('=')[2]}")
    return f"{method}[{','.join(sorted(values))}]" if values else method


def sweep_overrides(config: DictConfig, swept_only: bool = True) -> dict[str, str]:
    """What a multirun sweeps over (or, with `swept_only=False`, every override it was given),
    key -> values as written: comma lists, ranges and choices, on the command line or in
    `hydra.sweeper.params`."""
    params = config.hydra.sweeper.get("params") or {}
    overrides = list(config.hydra.overrides.task) + [f"{k}={v}" for k, v in params.items()]
    parsed = OverridesParser.create().parse_overrides(overrides)
    return {o.key_or_group: str(o.input_line).partition("=")[2] for o in parsed if o.is_sweep_override() or not swept_only}
