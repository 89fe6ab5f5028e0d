"""Metrics as a reader names them: in sentences ("reward") and on axes ("Mean test reward")."""

# metric -> (in a sentence, on an axis)
METRICS = {
    "eval/reward": ("reward", "Mean test reward"),
    "eval/win_ratio": ("win ratio", "Win ratio on held-out hands"),
    "eval/score": ("game score", "Mean test game score"),
}
ENVS = {"cartpole": "CartPole", "atari": "Atari Breakout", "rps": "Rock-paper-scissors"}


def in_sentence(metric: str) -> str:
    return METRICS.get(metric, (metric, metric))[0]


def on_axis(metric: str) -> str:
    return METRICS.get(metric, (metric, metric))[1]


def env_name(env: str | None, game: str | None = None) -> str:
    """`cartpole` -> CartPole; an env of several games names the game: (`minatar`, `space_invaders`) -> MinAtar Space Invaders,
    (`gym`, `Acrobot-v1`) -> Acrobot-v1."""
    if env == "minatar" and game:
        return f"MinAtar {game.replace('_', ' ').title()}"
    if env == "gym" and game:  # any gymnasium env: its id says it
        return game
    return ENVS.get(env or "", env or "several envs")
