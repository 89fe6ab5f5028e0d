"""What DAQN asks of an environment, and the answers that fit most gymnasium envs.

An environment is one module in daqn/envs/ that subclasses EnvPlugin, overriding what differs,
plus conf/env/<name>.yaml, whose `env.plugin` names the class by its dotted path (as Hydra's `_target_`) and which holds
the env's protocol and network. The defaults fit an episodic env whose own pretraining corpus
(`pretrain=all`, daqn.corpora.EnvObservations) is random-policy observations and whose test is greedy episodes.
"""

from pathlib import Path
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np
from omegaconf import DictConfig

from daqn.data.rollouts import random_policy_observations
from daqn.errors import ConfigError, positive_int

if TYPE_CHECKING:  # torch and MLflow: imported where a plug-in tests or records, not by every command's config resolvers
    from daqn.data import datasets
    from daqn.evaluate import Evaluator
    from daqn.video import Film


class EnvPlugin:
    # Whether K seeds of this env's network train faster per seed in lockstep (daqn.dqn.lockstep) than one by one, as
    # `python -m benchmarks.speed --only seeds` measures it on a CPU: the dense and MinAtar networks do.
    lockstep = True
    # The one gymnasium id this plug-in's protocol is for (a shipped env's: its settings are the id's own keyword
    # arguments); None: any id its config names (MinAtar's games, env=gym)
    protocol_id: str | None = None

    def own_id(self) -> str | None:
        """The id this config's protocol is for (`protocol_id`; a family of games derives it from `env.game`)."""
        return self.protocol_id

    def __init__(self, env: DictConfig):
        self.env = env  # the `env` section of the config

    def gym_kwargs(self) -> dict:
        """Keyword arguments of `gym.make(env.id, ...)` that the config chooses."""
        return {}

    def make(self) -> gym.Env:
        return gym.make(self.env.id, **self.gym_kwargs())

    def make_vec(self, num_envs: int) -> gym.vector.VectorEnv:
        return gym.make_vec(self.env.id, num_envs=num_envs, vectorization_mode="sync", **self.gym_kwargs())

    def frame_stack(self) -> int:
        """How many frames an observation stacks on its last axis (0: none): the replay stores frames once."""
        return 0

    def settle(self) -> None:
        """Decide, before the config is checked further or logged, what the env's family leaves to its spaces (the
        generic plug-in's network); the shipped envs' configs say it all."""

    def check_settings(self, evaluation: DictConfig) -> None:
        """Refuse, before any work, what this env cannot run: its own settings and the `eval` section."""
        own = self.own_id()
        if own is not None and self.env.id != own:
            raise ConfigError(
                f"env.id={self.env.id} on env={self.env.name}: that config's protocol and settings belong to {own}; for "
                f"another gymnasium env use env=gym env.id={self.env.id}"
            )
        positive_int(evaluation.every, "eval.every")
        self.check_evaluation(evaluation)

    def check_evaluation(self, evaluation: DictConfig) -> None:
        """The `eval` settings this env's evaluator reads."""
        positive_int(evaluation.episodes, "eval.episodes")
        if evaluation.get("max_episode_steps") is not None:  # evaluation=mnih: ALE's test protocol, read by env=atari
            raise ConfigError(
                f"eval.max_episode_steps={evaluation.max_episode_steps} (evaluation=mnih) is ALE's test "
                f"protocol, read by env=atari only; env={self.env.name} tests on its own episodes"
            )

    def observations(self, corpus: str, samples: int, seed: int) -> np.ndarray:
        """`samples` reward-free observations of the env's own corpus `corpus` (one of `env.corpora`;
        daqn.corpora.EnvObservations): here random-policy steps."""
        vec = self.make_vec(self.env.collect_envs)
        try:
            return random_policy_observations(vec, samples, seed)
        finally:
            vec.close()

    def observations_stride(self, corpus: str) -> int | None:
        """How far apart consecutive observations of one rollout lie in `observations`: the vector envs
        step together, so an env's next observation is `collect_envs` further on. None: no time order."""
        return int(self.env.collect_envs)

    def observations_source(self, corpus: str) -> str:
        """How the env's corpus `corpus` is made (its MLflow data set's source)."""
        return f"random-policy steps of {self.env.id}"

    def env_fingerprint(self) -> dict:
        """What the env itself reads beyond the config (an image set's files or generator version).
        Observations of the env itself need none: its code and config say it all."""
        return {}

    def action_names(self, env: gym.Env) -> list[str]:
        """What each action means (a logged model's metadata), by the env's own names where it has them."""
        meanings = getattr(env.unwrapped, "get_action_meanings", None)
        return list(meanings()) if meanings else [str(a) for a in range(env.action_space.n)]  # type: ignore[attr-defined]

    def data_sets(self) -> "list[datasets.Record]":
        """The env's own data (an image set), recorded as inputs of its DQN runs."""
        return []

    def reconstruction_inputs(self, corpus: np.ndarray) -> np.ndarray | None:
        """Observations whose reconstructions the auto-encoder run shows as an image grid (images only)."""
        return corpus[:8] if corpus.ndim == 4 else None

    def evaluator(self, evaluation: DictConfig, seed: int) -> "Evaluator":
        from daqn.evaluate import GreedyEpisodes, episode_seeds

        seeds = episode_seeds(seed, evaluation.episodes, evaluation.seed_offset)
        return GreedyEpisodes(self.make_test_vec, seeds)

    def make_test_vec(self, num_envs: int) -> gym.vector.VectorEnv:
        """The vector env test episodes are played in: only each env's first episode is read, so an env may start
        its later ones as it likes."""
        return self.make_vec(num_envs)

    def artifacts(self, out: Path) -> list[Path]:
        """Files that show what the agent sees (written to `out`), logged with the DQN run."""
        return []

    def can_film(self) -> bool:
        """Whether `video.record` can film this env: its gymnasium class renders `rgb_array` frames."""
        entry = gym.spec(self.env.id).entry_point
        creator = gym.envs.registration.load_env_creator(entry) if isinstance(entry, str) else entry
        return "rgb_array" in getattr(creator, "metadata", {}).get("render_modes", [])

    def film_env(self) -> gym.Env:
        """An env like the evaluator's that renders its frames (`rgb_array`)."""
        return gym.make(self.env.id, render_mode="rgb_array", **self.gym_kwargs())

    def check_film(self) -> None:
        """Refuse, before any run opens, an env that says it renders frames but whose `render()` fails or gives no
        picture: one frame rendered after a reset (the declared render mode is a promise, not a proof)."""
        try:
            env = self.film_env()
            try:
                env.reset(seed=0)
                frame = np.asarray(env.render())
            finally:
                env.close()
        except Exception as error:  # whatever a third-party env raises: the run would not film
            raise ConfigError(
                f"video.record=true but env {self.env.id} fails to render a frame ({type(error).__name__}: "
                f"{str(error).strip()[:200]}); set video.record=false or fix its render()"
            ) from error
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise ConfigError(
                f"video.record=true but env {self.env.id}'s render() gives {frame.dtype} of shape {frame.shape}, not an "
                "RGB picture (height x width x 3, uint8); set video.record=false or fix its render()"
            )

    def film(self, evaluation: DictConfig, seed: int, video: DictConfig) -> "Film":
        """What `video.record` films at an evaluation: its first test episode (the evaluator's own start
        seed and policy), played again alone in an env like the evaluator's that renders its frames."""
        from daqn.evaluate import episode_seeds
        from daqn.video import Episode

        first = episode_seeds(seed, evaluation.episodes, evaluation.seed_offset)[0]
        return Episode(self.film_env, first, self.action_names, video, float(evaluation.get("epsilon", 0.0)))
