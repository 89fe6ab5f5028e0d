"""Numbers the paper reports, for side-by-side tables (metric units as our runs log them)."""

# env -> (metric, DQN step, {method: value})
REPORTED = {
    "cartpole": ("eval/reward", 3_000, {"dqn": 176.8, "daqn-all": 189.6, "first-layer-all": 179.4}),
    "atari": ("eval/reward", 1_250_000, {"dqn": 32.7, "daqn-all": 33.6, "first-layer-all": 33.0}),
    "rps": (
        "eval/win_ratio",
        200_000,
        {"dqn": 0.932, "daqn-all": 0.946, "daqn-background": 0.949, "daqn-mnist": 0.914, "first-layer-background": 0.944},
    ),
}
# RPS pre-experiment, Table I: test accuracy (%) after 80 epochs.
CLASSIFIER_ACCURACY = {"i": 95.7, "ii": 97.2, "iii": 97.8, "iv": 97.6, "v": 97.1}
# env -> (metric, level a policy reaches by chance): RPS's uniform random hand wins a third of the rounds.
CHANCE = {"rps": ("eval/win_ratio", 1 / 3)}
