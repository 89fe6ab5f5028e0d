# @package _global_
# The paper's question across tasks: dqn, daqn-all and first-layer-all on four gymnasium tasks (env=gym) and two MinAtar
# games, 5 seeds each, every task cut to fit a 2-core CPU (conf/task/). 90 DQN jobs and 30 auto-encoders (one per task
# and seed, shared by its two transfers); each task its own protocol, the table across tasks on normalised scores.
# Run: python run.py sweeps=classic_control -m    (about 40 minutes on 2 cores)
threads: 1

launch:
  parallel: 2

tracking:
  experiment: daqn-tasks         # every task's runs in one experiment, under one parent

hydra:
  callbacks:
    sweep_parent_run:
      report: analysis.games.sweep_report   # each task's comparison, then the table across tasks
  sweeper:
    params:
      seed: range(5)           # outermost: a study stopped early still has whole seeds of every task and method
      task: acrobot,mountain_car,cartpole_v1,lunar_lander,minatar_breakout,minatar_asterix
      arm: dqn,daqn_all,first_layer_all
