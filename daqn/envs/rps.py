"""The rock-paper-scissors camera game: see the opponent's hand, pick yours.

One step per episode. The observation is a uint8 RGB image of the opponent's hand; the
action is the agent's hand (0 rock, 1 paper, 2 scissors); the reward is +1 for a win, 0 for
a draw, -1 for a loss.
"""

import gymnasium as gym
import numpy as np

ROCK, PAPER, SCISSORS = 0, 1, 2
BEATS = {ROCK: PAPER, PAPER: SCISSORS, SCISSORS: ROCK}  # opponent's hand -> the hand that beats it


def outcome(opponent: np.ndarray, chosen: np.ndarray) -> np.ndarray:
    """+1 win / 0 draw / -1 loss, elementwise (works on scalars and arrays)."""
    opponent, chosen = np.asarray(opponent), np.asarray(chosen)
    wins = chosen == (opponent + 1) % 3
    return np.where(wins, 1, np.where(chosen == opponent, 0, -1))


class RockPaperScissorsEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, images: np.ndarray, labels: np.ndarray, render_mode: str | None = None):
        if len(images) == 0:
            raise ValueError("the game needs at least one hand image")
        if not np.isin(labels, [ROCK, PAPER, SCISSORS]).all():
            raise ValueError("opponent images must be hands (labels 0 rock, 1 paper, 2 scissors); background excluded")
        self.images, self.labels = images, np.asarray(labels)
        self.observation_space = gym.spaces.Box(0, 255, images.shape[1:], np.uint8)
        self.action_space = gym.spaces.Discrete(3)
        self.render_mode = render_mode
        self._current = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._current = int(self.np_random.integers(len(self.images)))
        return np.array(self.images[self._current]), {"opponent": int(self.labels[self._current])}

    def step(self, action):
        opponent = int(self.labels[self._current])
        reward = float(outcome(opponent, int(action)))
        # The round is over; the next observation is the same image (the episode ends here).
        return np.array(self.images[self._current]), reward, True, False, {"opponent": opponent}

    def render(self):
        return np.asarray(self.images[self._current])
