# @package _global_
# The paper's question on MinAtar's five games (preset minatar_small): dqn, daqn-all and first-layer-all, 5 seeds each.
# 75 DQN jobs and 25 auto-encoders (one per game and seed, shared by its two transfers).
# Run: python run.py sweeps=minatar_small -m    (then: python -m analysis.games --experiment daqn-minatar --parent RUN_ID --out
# reports/minatar)
defaults:
  - override /preset: minatar_small

threads: 1

launch:
  parallel: 2

hydra:
  callbacks:
    sweep_parent_run:
      report: analysis.games.sweep_report   # each game's comparison, then the table across games
  sweeper:
    params:
      seed: range(5)           # outermost: a study stopped early still has whole seeds of every game and method
      env.game: ${daqn_minatar_games:}   # all five (daqn.envs.MINATAR_GAMES, the one list)
      arm: dqn,daqn_all,first_layer_all
