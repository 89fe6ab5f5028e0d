"""Names are derived, never typed: the method is one value (`Method`: what it pretrains on, with
which objective, how much of the encoder it takes and whether that keeps training), the variant
adds what a sweep varies besides the method and seed, the run name is `<method>-seed<k>` and the
logged model's `<variant>-seed<k>`."""

import re
from dataclasses import dataclass

from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import DictConfig

# The config keys a method chooses: a variant label leaves them out (its method's name says them),
# and so does the report's command that adds the baseline's runs.
METHOD_KEYS = {"arm", "pretrain", "objective", "transfer", "transfer.depth", "transfer.freeze"}
# The config sections they live in, with the seed: a run's identity holds them, its protocol does not.
METHOD_SECTIONS = ("seed", "pretrain", "transfer", "autoencoder")
# Config sections that say how a run is launched and recorded, not what it computes: no part of its identity
# (daqn.resume). compile_optimizer, like threads, changes no more than the rounding of the same arithmetic; videos watch.
NOT_IDENTITY = (
    "tracking",
    "launch",
    "study",
    "tune",
    "analysis",
    "threads",
    "resume",
    "replay_storage",
    "compile_optimizer",
    "video",
    "log",
)
# ... and the task axis: each game of a multi-game study is its own protocol, where a method is compared with dqn
TASK_KEYS = {"env.game", "task"}
VERDICT_END = "<!-- end of the verdict -->"  # what precedes it in a parent's description is the analysis's verdict
CPU_TAG, ISA_TAG, GPU_TAG = "machine.cpu", "machine.isa", "machine.gpu"  # where a DQN run ran (daqn/machine.py)


def random_metric(metric: str) -> str:
    """The name under which a DQN run logs the random policy's `metric` on its own test episodes (step 0):
    `eval/reward` -> `random/reward`, the floor the analysis normalises by without playing a game."""
    return f"random/{metric.removeprefix('eval/')}"


@dataclass(frozen=True)
class Method:
    """One method of a study: plain DQN (`corpus` None), or an encoder pretrained on `corpus` with
    `objective` (None: the paper's auto-encoder), `depth` of its weighted layers copied ('all' or a
    number), `frozen` or fine-tuned. Built once per job (pipeline.plan); every name and tag of it comes from here."""

    corpus: str | None = None
    objective: str | None = None
    depth: int | str = "all"
    frozen: bool = False

    @staticmethod
    def of(pretrains: bool, corpus: str, objective: str | None, transfer: DictConfig) -> "Method":
        """The method a config chooses; without pretraining, how it would transfer and with what does not matter."""
        if not pretrains:
            return Method()
        return Method(corpus, objective, transfer.depth, bool(transfer.freeze))

    @property
    def pretrains(self) -> bool:
        return self.corpus is not None

    @property
    def name(self) -> str:
        """`dqn`; else by what is copied: `daqn-<corpus>` (all layers), `first-layer-<corpus>` (Sandven's),
        `daqn-<corpus>-depth<n>`; `-frozen` when the copied layers stop training; an objective other
        than the paper's auto-encoder after a `+` (`daqn-all+contrastive`, `first-layer-all-frozen+vae`)."""
        if self.corpus is None:
            return "dqn"
        if self.depth == "all":
            name = f"daqn-{self.corpus}"
        elif self.depth == 1:
            name = f"first-layer-{self.corpus}"
        else:
            name = f"daqn-{self.corpus}-depth{self.depth}"
        return name + ("-frozen" if self.frozen else "") + (f"+{self.objective}" if self.objective else "")

    def tags(self) -> dict[str, str]:
        """What a DQN run carries of its method: its name, the depth copied (`none` for plain DQN), whether frozen."""
        depth = str(self.depth) if self.pretrains else "none"
        return {"method": self.name, "transfer": depth, "frozen": str(self.frozen).lower()}


@dataclass(frozen=True)
class Names:
    """What a DQN run is called beside its method's name: its variant within a sweep and its logged model."""

    variant: str
    model: str
    run: str

    @staticmethod
    def of(
        method: Method, seed: int, swept: list[str], overrides: list[str], trial: int | None = None, game: str | None = None
    ) -> "Names":
        """A tuning trial's job (`trial`: its number) is named by its trial, its settings being the trial's params; a
        run of one game of an env of several (`game`: MinAtar's or ALE's) carries the game in its run's name."""
        variant = variant_name(method.name, swept, overrides)
        played = f"{method.name}-{game}" if game else method.name
        if trial is not None:
            return Names(variant, model_name(f"{played}-trial{trial}", seed), f"{played}-trial{trial}-seed{seed}")
        return Names(variant, model_name(variant, seed), f"{played}-seed{seed}")


def game_of(env: DictConfig) -> str | None:
    """The game of an env of several games (`env.game`: MinAtar, ALE), else None."""
    game = env.get("game")
    return str(game) if game else None


def task_of(env: DictConfig) -> str:
    """What a run plays, in words: `minatar breakout`, `cartpole`."""
    game = game_of(env)
    return f"{env.name} {game}" if game else str(env.name)


def result_line(name: str, seed: int, final: dict[str, float], headline: str, note: str = "") -> str:
    """A job's result as its sweep's line says it (daqn.cli.as_sweep_job): `daqn-all seed 3: eval/reward 231.4`, or
    with a `note` first (`already finished as MLflow run …, not run again (eval/reward 231.4)`)."""
    shown = f"{headline} {final[headline]:.4g}" if headline in final else ", ".join(f"{k} {v:.4g}" for k, v in final.items())
    if not note:
        return f"{name} seed {seed}: {shown}"
    return f"{name} seed {seed}: {note}" + (f" ({shown})" if shown else "")


def model_name(variant: str, seed: int) -> str:
    """The logged model's name: `daqn-all-seed3`; a variant's swept values within MLflow's model-name
    characters (no `.`, `/`, `:`, `%` or quotes): `daqn-all[agent.lr=0.001]` -> `daqn-all_agent_lr_0_001-seed3`."""
    return re.sub(r"[^\w\-]+", "_", variant).strip("_") + f"-seed{seed}"


def variant_name(method: str, swept: list[str], overrides: list[str]) -> str:
    """The method plus the values of what the sweep varies besides it: `daqn-all[pretrain.samples=100]`.

    Ablations of one method (corpus size, AE epochs, semantics) thereby stay apart in
    the analysis; outside a sweep, or when only seeds and methods vary, it is the method.
    """
    varied = set(swept) - METHOD_KEYS - TASK_KEYS - {"seed"}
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
    # the sweep file's params first: a command-line override of the same key wins, as in Hydra's sweeper
    overrides = [f"{k}={v}" for k, v in params.items()] + list(config.hydra.overrides.task)
    parsed = OverridesParser.create().parse_overrides(overrides)
    return {o.key_or_group: str(o.input_line).partition("=")[2] for o in parsed if o.is_sweep_override() or not swept_only}


def machine_label(run_tags: dict[str, str]) -> str | None:
    """`Intel Xeon … (AVX512)`, `… (AVX2), NVIDIA H100`, or None for a run that predates these tags."""
    if CPU_TAG not in run_tags:
        return None
    gpu = f", {run_tags[GPU_TAG]}" if GPU_TAG in run_tags else ""
    return f"{run_tags[CPU_TAG]} ({run_tags.get(ISA_TAG, '?')}){gpu}"
