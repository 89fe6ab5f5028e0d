# @package _global_
# MinAtar's full protocol (env=minatar: 5M frames, MinAtar's DQN and loop) on its five games: dqn, daqn-all and
# first-layer-all, 5 seeds: 75 DQN jobs and 25 auto-encoders, about 5.7 h per job on one CPU core (a cluster's or a
# GPU's work). Compare with MinAtar's published DQN: python -m analysis.games --measure training --parent RUN_ID ...
# Run: python run.py sweeps=minatar_paper -m hydra/launcher=submitit_slurm   (or ray; on one GPU node: device=cuda)
defaults:
  - override /env: minatar

threads: 1

launch:
  parallel: 2                  # joblib here; the cluster launchers run the array `parallel` at a time
  cpus: 1
  gpus: 0                      # 1 with device=cuda
  mem_gb: 4                    # the replay holds 100k 10x10xn uint8 transitions: a few MiB; the rest is PyTorch
  timeout_min: 600             # 5.7 h measured on one core; it resumes from its checkpoint when preempted

hydra:
  callbacks:
    sweep_parent_run:
      report: analysis.games.sweep_report   # each game's comparison, then the table across games
  sweeper:
    params:
      seed: range(5)           # outermost: a study stopped early still has whole seeds of every game and method
      env.game: ${daqn_minatar_games:}
      arm: dqn,daqn_all,first_layer_all
