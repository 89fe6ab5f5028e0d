"""DAQN's environments: their gymnasium ids, and the plug-in through which the pipeline uses each.

`import daqn.envs` (or `gym.register_envs(daqn.envs)`) registers the ids below with gymnasium (the
modules behind them load only when an env is made);
`gym.make("daqn/RockPaperScissors-v0")` then plays the game on the embedded image set.
Adding an environment: a module here subclassing envs.plugin.EnvPlugin, a conf/env/<name>.yaml
naming it (`env.plugin`), and, for a new gymnasium id, one line below.
"""

import difflib
import importlib

import gymnasium as gym
from omegaconf import DictConfig

from daqn.envs.plugin import EnvPlugin
from daqn.errors import ConfigError, shown

# The cap is in the name: CartPole-v1 (the dynamics) stops at 500, the paper's CartPole at 300.
gym.register(
    id="daqn/CartPole300-v1",
    entry_point="daqn.envs.cartpole:PaperCartPole",
    vector_entry_point="daqn.envs.cartpole:PaperCartPoleVector",
    max_episode_steps=300,
)
gym.register(id="daqn/RockPaperScissors-v0", entry_point="daqn.envs.rps:RockPaperScissorsEnv")
gym.register(id="daqn/Breakout-v0", entry_point="daqn.envs.atari:AtariGame")  # the paper's game (the default)
gym.register(id="daqn/Atari-v0", entry_point="daqn.envs.atari:AtariGame")  # any other ALE game: game=... (env.game)
MINATAR_GAMES = ("asterix", "breakout", "freeway", "seaquest", "space_invaders")


def atari_id(game: str) -> str:
    """The id of an ALE game as DAQN preprocesses it: the paper's daqn/Breakout-v0, or daqn/Atari-v0 (any other)."""
    return "daqn/Breakout-v0" if game == "breakout" else "daqn/Atari-v0"


def minatar_id(game: str) -> str:
    """The gymnasium id of a MinAtar game, spelt as MinAtar's own ids (space_invaders: daqn/MinAtar-SpaceInvaders-v0)."""
    return f"daqn/MinAtar-{game.title().replace('_', '')}-v0"


for _game in MINATAR_GAMES:
    gym.register(id=minatar_id(_game), entry_point="daqn.envs.minatar:MinAtarGame", kwargs={"game": _game})


def check_id(env_id: str) -> None:
    """Refuse, before any work, an `env.id` gymnasium has not registered, naming the nearest ids it has. gymnasium's
    `module:EnvId` form imports `module` first (a researcher's own package, which registers its envs)."""
    module, _, name = str(env_id).rpartition(":")
    if module:
        try:
            importlib.import_module(module)
        except Exception as error:  # whatever the module raises as it imports: its last line says why
            last = (str(error).strip().splitlines() or [type(error).__name__])[-1]
            raise ConfigError(
                f"env.id={shown(env_id)}: its module {module} fails to import ({type(error).__name__}: {last[:200]})"
            ) from None
        env_id = name
    try:
        gym.spec(str(env_id))
    except gym.error.Error as error:
        near = difflib.get_close_matches(str(env_id)[:200], list(gym.registry), n=3, cutoff=0.6)
        raise ConfigError(
            f"env.id={shown(env_id)} is not a registered gymnasium id ({type(error).__name__})"
            + (f"; did you mean {', '.join(near)}?" if near else ".")
            + " `python -c 'import gymnasium, daqn.envs; gymnasium.pprint_registry()'` lists the registered ids"
        ) from None


def plugin(env: DictConfig) -> EnvPlugin:
    """The plug-in `env.plugin` (a class's dotted path, as Hydra's `_target_`) names, for this env config."""
    module, _, name = str(env.get("plugin")).rpartition(".")
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError, ValueError) as error:
        raise ConfigError(
            f"env.plugin={env.get('plugin')!r} cannot be loaded ({error}); it names an EnvPlugin class by its dotted path"
        ) from error
    if not (isinstance(cls, type) and issubclass(cls, EnvPlugin)):
        raise ConfigError(f"env.plugin={env.plugin!r} is not an EnvPlugin subclass")
    return cls(env)


def filmable() -> list[str]:
    """The shipped envs (conf/env) whose frames `video.record` can film."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    from daqn.paths import CONF

    found = []
    for path in sorted((CONF / "env").glob("*.yaml")):
        try:
            env = OmegaConf.load(path).env
            if plugin(env).can_film():
                found.append(path.stem)  # what a user types: env=<name>
        except (ConfigError, OmegaConfBaseException, gym.error.Error):  # an env file not readable alone: left out of a hint
            continue
    return found
