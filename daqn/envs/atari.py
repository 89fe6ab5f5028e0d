"""Atari Breakout as the paper runs it (Kimura 2018, Sec. III-B), preprocessed as Mnih et al. 2015
and keras-rl's examples/dqn_atari.py, with gymnasium's own wrappers.

`gym.make("daqn/Breakout-v0")` is the game the agent sees: BreakoutDeterministic-v4's emulator
settings (every action repeated for 4 frames, no sticky actions, the minimal 4 actions), grey,
resized to 88x88, the last 4 frames stacked on the last axis (zeros before an episode's first),
uint8. The paper changed 84 to 88 for its auto-encoder. Its plug-in pretrains on random-policy
frames, trains on rewards clipped to [-1, 1] and evaluates whole games with unclipped rewards.
"""

import difflib
import functools
from typing import Literal

import gymnasium as gym
import numpy as np
from ale_py.env import AtariEnv
from gymnasium.wrappers import AtariPreprocessing, FrameStackObservation
from omegaconf import DictConfig

from daqn.envs.plugin import EnvPlugin
from daqn.errors import ConfigError, number_in, positive_int, shown
from daqn.evaluate import GreedyEpisodes, episode_seeds


class EpisodicLife(gym.Wrapper):
    """A lost life ends the episode but not the game (Mnih 2015; Baselines' EpisodicLifeEnv): the next
    reset goes on with the same game by one no-op step, and restarts it only after game over, a time
    limit or a seeded reset. gymnasium's `AtariPreprocessing(terminal_on_life_loss=True)` restarts the
    game at every reset instead, so an agent trained on it only ever plays a game's first life: with
    the reduced preset one scored 2-4 in the first life of a test game and nothing in lives 2-5.
    Each step's info says `game_over`: only there does a fresh env's reset continue the run exactly
    (the DQN loop checkpoints at such an episode end).
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._lives, self._game_over = 0, True

    def _ale_lives(self) -> int:
        return self.env.unwrapped.ale.lives()  # type: ignore[attr-defined]

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._game_over = terminated or truncated
        lives = self._ale_lives()
        # lives > 0: some games sit at 0 lives for frames before game over; only that ends them
        terminated = terminated or 0 < lives < self._lives
        self._lives = lives
        return obs, reward, terminated, truncated, info | {"game_over": self._game_over}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if self._game_over or seed is not None:
            obs, info = self.env.reset(seed=seed, options=options)
        else:
            obs, _, terminated, truncated, info = self.env.step(0)  # NOOP: the game goes on
            if terminated or truncated:
                obs, info = self.env.reset(options=options)
        self._lives, self._game_over = self._ale_lives(), False
        return obs, info


class AtariGame(gym.Env):
    """An ALE game (`game`, Breakout by default) with BreakoutDeterministic-v4's settings, preprocessed; observations
    (size, size, stack) uint8.

    `max_episode_steps` caps a game at 4x that many emulator frames (108k: 30 minutes of play, as
    ALE's v5 does); `clip_rewards` clips each reward to [-1, 1] (for training, as Mnih 2015);
    `fire_on_reset` serves the ball at the start of each episode (OpenAI Baselines' FireResetEnv);
    `terminal_on_life_loss` makes each life an episode of a game that goes on (EpisodicLife).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}  # noqa: RUF012  (60 Hz / 4; gymnasium: per instance)

    def __init__(
        self,
        game: str = "breakout",
        screen_size: int = 88,
        frame_stack: int = 4,
        noop_max: int = 30,
        terminal_on_life_loss: bool = False,
        clip_rewards: bool = False,
        fire_on_reset: bool = False,
        max_episode_steps: int = 27_000,
        render_mode: Literal["rgb_array"] | None = None,
    ):
        emulator = AtariEnv(
            game=game,
            frameskip=4,
            repeat_action_probability=0.0,
            full_action_space=False,
            max_num_frames_per_episode=4 * max_episode_steps,
            render_mode=render_mode,
        )
        # frame_skip=1: the emulator already repeats each action for 4 frames (the Deterministic env's way).
        preprocessed: gym.Env = AtariPreprocessing(emulator, noop_max=noop_max, frame_skip=1, screen_size=screen_size)
        if terminal_on_life_loss:
            preprocessed = EpisodicLife(preprocessed)
        # Zeros before an episode's first frame, a continued game's episodes included (as FrameReplay rebuilds them)
        self._game = FrameStackObservation(preprocessed, frame_stack, padding_type="zero")
        # Frames last: DAQN's image observations are (H, W, C); the replay keeps the newest frame of each.
        self.observation_space = gym.spaces.Box(0, 255, (screen_size, screen_size, frame_stack), np.uint8)
        self.action_space = emulator.action_space
        self.clip_rewards, self.render_mode = clip_rewards, render_mode
        meanings = emulator.get_action_meanings()
        if fire_on_reset and "FIRE" not in meanings:
            raise ValueError(f"fire_on_reset: {game} has no FIRE action ({', '.join(meanings)})")
        self._fire = meanings.index("FIRE") if fire_on_reset else None

    def get_action_meanings(self) -> list[str]:
        """ALE's names of the actions (NOOP, FIRE, RIGHT, LEFT), as its own env gives them."""
        return self._game.unwrapped.get_action_meanings()  # type: ignore[attr-defined]

    @property
    def np_random(self) -> np.random.Generator:
        """The emulator env's generator (AtariPreprocessing draws the no-op starts from it): a checkpoint
        that saves and restores `env.unwrapped.np_random` thereby resumes the game's randomness."""
        return self._game.unwrapped.np_random

    @np_random.setter
    def np_random(self, generator: np.random.Generator) -> None:
        self._game.unwrapped.np_random = generator

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        stack, info = self._game.reset(seed=seed, options=options)
        while self._fire is not None:
            # Serving scores nothing (Breakout's FIRE reward is 0); a game that ends on it starts again.
            stack, _, terminated, truncated, info = self._game.step(self._fire)
            if not (terminated or truncated):
                break
            stack, info = self._game.reset(options=options)
        return np.moveaxis(stack, 0, -1), info

    def step(self, action):
        stack, reward, terminated, truncated, info = self._game.step(action)
        reward = min(max(float(reward), -1.0), 1.0) if self.clip_rewards else float(reward)
        return np.moveaxis(stack, 0, -1), reward, terminated, truncated, info

    def render(self):
        return self._game.render()

    def close(self) -> None:
        self._game.close()


class Atari(EnvPlugin):
    lockstep = False  # its convolutions batched by vmap cost more than separate ones (benchmarks.speed --only seeds)

    def own_id(self) -> str:
        from daqn.envs import atari_id  # the package, which registers the ids, imports the plug-ins' module only later

        return atari_id(str(self.env.game))

    def gym_kwargs(self) -> dict:
        """The game as evaluation and data collection see it: whole games, rewards as scored."""
        return {
            "game": self.env.game,
            "screen_size": self.env.screen_size,
            "frame_stack": self.env.frame_stack,
            "noop_max": self.env.noop_max,
            "fire_on_reset": self.env.fire_on_reset,
            "max_episode_steps": self.env.max_episode_steps,
        }

    def make(self) -> gym.Env:
        """The training env: rewards clipped to [-1, 1] (Mnih 2015), a lost life as terminal if configured."""
        return gym.make(
            self.env.id,
            clip_rewards=self.env.clip_rewards,
            terminal_on_life_loss=self.env.terminal_on_life_loss,
            **self.gym_kwargs(),
        )

    def frame_stack(self) -> int:
        return int(self.env.frame_stack)

    def check_settings(self, evaluation: DictConfig) -> None:
        from ale_py.roms import get_all_rom_ids

        games = get_all_rom_ids()
        if self.env.game not in games:
            near = difflib.get_close_matches(str(self.env.game), games, n=3)
            raise ConfigError(
                f"env.game={shown(self.env.game)} is no ALE game"
                + (f"; did you mean {', '.join(near)}?" if near else f"; ale-py has {len(games)}: {', '.join(games[:8])}, …")
            )
        if self.env.fire_on_reset:
            env = gym.make(self.env.id, **(self.gym_kwargs() | {"fire_on_reset": False}))
            meanings = self.action_names(env)
            env.close()
            if "FIRE" not in meanings:
                raise ConfigError(f"env.fire_on_reset=true but {self.env.game} has no FIRE action ({', '.join(meanings)})")
        super().check_settings(evaluation)

    def check_evaluation(self, evaluation: DictConfig) -> None:
        positive_int(evaluation.episodes, "eval.episodes")
        number_in(evaluation.epsilon, "eval.epsilon", 0.0, 1.0)
        if evaluation.get("max_episode_steps") is not None:
            positive_int(evaluation.max_episode_steps, "eval.max_episode_steps")

    def evaluator(self, evaluation: DictConfig, seed: int) -> GreedyEpisodes:
        """Whole games with `eval.epsilon` (0: greedy, as keras-rl's test() from v0.3.0 on; a greedy agent that
        never serves plays to the time limit; 0.05: what v0.2.x's training-policy test amounted to), scored
        as bricks broken (`eval/reward`, the paper's unit) and in game points (`eval/score`)."""
        seeds = episode_seeds(seed, evaluation.episodes, evaluation.seed_offset)
        cap = evaluation.get("max_episode_steps")
        tests = self.make_vec if cap is None else functools.partial(self.make_vec, max_episode_steps=int(cap))
        return GreedyEpisodes(tests, seeds, epsilon=evaluation.epsilon, clipped_reward=True)

    def make_vec(self, num_envs: int, max_episode_steps: int | None = None) -> gym.vector.VectorEnv:
        """The game as `num_envs` envs; `max_episode_steps`: a test episode's own cap (evaluation=mnih)."""
        kwargs = self.gym_kwargs() | ({"max_episode_steps": max_episode_steps} if max_episode_steps else {})
        return gym.make_vec(self.env.id, num_envs=num_envs, vectorization_mode="sync", **kwargs)
